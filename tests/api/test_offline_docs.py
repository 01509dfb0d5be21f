"""/docs and /redoc need nothing from another host (a plant network has no internet)."""

import re
from urllib.parse import urljoin, urlparse

import pytest

from tests.server import Server


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    s = Server(str(tmp_path_factory.mktemp("docs") / "data"))
    yield s
    s.stop()


def _refs(html: str) -> list[str]:
    # src/href attributes and the URLs the page's script is told to load
    refs = re.findall(r'(?:src|href)\s*=\s*["\']([^"\']+)["\']', html)
    refs += re.findall(r"(?:url|specUrl)\s*[:=]\s*['\"]([^'\"]+)['\"]", html)
    refs += re.findall(r"https?://[^\s'\"<>)]+", html)
    return refs


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_load_everything_from_the_app(srv, page):
    r = srv.client.get(page)
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    refs = _refs(r.text)
    assert any(ref.endswith(".js") for ref in refs), refs  # the UI's script is there
    for ref in refs:
        url = urljoin(srv.url + page, ref)
        host = urlparse(url).hostname
        if ref.startswith(("http://www.w3.org", "https://www.w3.org")):  # XML namespaces, never fetched
            continue
        assert host == "127.0.0.1", f"{page} refers to another host: {ref}"
        got = srv.client.get(url)
        assert got.status_code == 200, (url, got.status_code)
        if url.endswith(".js"):
            assert len(got.content) > 100_000  # the real bundle, not a stub


def test_the_docs_describe_this_api(srv):
    spec = srv.client.get("/openapi.json").json()
    assert spec["info"]["title"] == "ordertrack"
    assert any(p.startswith("/v1/videos") for p in spec["paths"])
