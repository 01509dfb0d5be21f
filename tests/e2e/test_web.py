"""The browser page end to end: real headless Chromium (Debian's ``chromium``
driven by Playwright) against a real ``ordertrack serve`` on loopback.

Flow as a plant engineer would use it: a bad file shows the server's problem
title and detail; a rendered clip is previewed, the screw is clicked, the job
runs with live progress, and the speed plot and the numbers shown match the
API's result; an accelerometer signal for that video job gives the order
spectrum (and the rpm-order map); jobs are deleted from the list; an API key
is asked once. Screenshots of the main states go to ``tests/artifacts/``.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import shutil

import httpx
import numpy as np
import pytest

from tests.server import Server, runup_clip, wait_job

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "artifacts")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1366, "height": 900}  # a laptop screen
FS = 5000.0
ORDERS = {1.0: 1.0, 3.0: 0.5}


def _playwright():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    missing = sync_playwright is None or not os.path.exists(CHROMIUM)
    if missing:
        why = "playwright (pip, the dev extra) and Debian's chromium (.ci/run installs it) are needed"
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    return sync_playwright


@pytest.fixture(scope="module")
def browser():
    sync_playwright = _playwright()
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture(scope="module")
def web(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("web") / "data"), "--max-upload-mb", "64")
    yield srv
    srv.stop()


class Page:
    """A browser tab on the server that only reaches loopback and records console errors."""

    def __init__(self, browser, url: str):
        self.ctx = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
        self.page = self.ctx.new_page()
        self.page.set_default_timeout(20_000)
        self.errors: list[str] = []
        self.outside: list[str] = []
        self.page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))
        self.page.on("console", self._console)

        def guard(route):
            u = route.request.url
            if re.match(r"^(https?|wss?)://(127\.0\.0\.1|localhost)(:\d+)?/", u) or u.startswith(("data:", "blob:")):
                route.continue_()
            else:
                self.outside.append(u)
                route.abort()

        self.page.route("**/*", guard)
        self.page.goto(url + "/")

    def _console(self, msg):
        # a failed fetch/XHR is logged by Chromium as "Failed to load resource"; the page shows those itself
        if msg.type == "error" and "Failed to load resource" not in msg.text:
            self.errors.append(msg.text)

    def shot(self, name: str, full: bool = False) -> str:
        os.makedirs(ARTIFACTS, exist_ok=True)
        path = os.path.join(ARTIFACTS, f"web-{name}.png")
        if full:  # the sticky header would be drawn in the middle of a full-page capture
            self.page.add_style_tag(content=".top { position: static !important; }")
        self.page.screenshot(path=path, full_page=full)
        if full:
            self.page.evaluate("document.querySelectorAll('style').forEach(s => s.textContent.includes('.top {') && s.remove())")
        return path

    def close(self):
        assert not self.errors, self.errors
        assert not self.outside, f"the page reached beyond the server: {self.outside}"
        self.ctx.close()


@pytest.fixture(scope="module")
def tab(browser, web):
    t = Page(browser, web.url)
    yield t
    t.close()


def _ink(page, selector: str, rgb: tuple[int, int, int], tol: int = 60) -> int:
    """Pixels of a canvas within ``tol`` of a colour (so: was that series drawn?)."""
    return page.evaluate(
        """([sel, rgb, tol]) => {
            const c = document.querySelector(sel);
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let n = 0;
            for (let i = 0; i < d.length; i += 4)
                if (Math.abs(d[i] - rgb[0]) + Math.abs(d[i + 1] - rgb[1]) + Math.abs(d[i + 2] - rgb[2]) < tol) n++;
            return n;
        }""", [selector, list(rgb), tol])


def _ink_rows(page, selector: str, rgb: tuple[int, int, int], tol: int = 60) -> tuple[int, int]:
    """First and last canvas row holding a colour."""
    return tuple(page.evaluate(
        """([sel, rgb, tol]) => {
            const c = document.querySelector(sel);
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let first = -1, last = -1;
            for (let i = 0; i < d.length; i += 4)
                if (Math.abs(d[i] - rgb[0]) + Math.abs(d[i + 1] - rgb[1]) + Math.abs(d[i + 2] - rgb[2]) < tol) {
                    const row = Math.floor(i / 4 / c.width);
                    if (first < 0) first = row;
                    last = row;
                }
            return [first, last];
        }""", [selector, list(rgb), tol]))


def _stat(page, key: str, scope: str = "#ias-summary") -> str:
    return page.inner_text(f"{scope} dd[data-stat='{key}']").strip()


def _problem(page, section: str) -> tuple[str, str]:
    box = page.locator(f"{section} .problem")
    box.wait_for(state="visible")
    return box.locator(".problem-title").inner_text().strip(), box.locator(".problem-detail").inner_text().strip()


_CLIP: dict = {}


def runup_clip_path() -> str:
    return _CLIP["path"]


#: the page's clip: a steady 2.5 s 720p render whose speed the engine confirms (a run-up that short
#: from standstill it cannot confirm to 2 %: the low-pass rounds all of it off)
CLIP_CFG = dict(width=1280, height=720, seconds=2.5, profile="steady", seed=1)


@pytest.fixture(scope="module", autouse=True)
def clip(tmp_path_factory):
    from engine.synth.video import preset, render_video

    path = str(tmp_path_factory.mktemp("web_clip") / "steady.mp4")
    render_video(path, preset("phone", **CLIP_CFG))
    _CLIP["path"] = path
    return _CLIP["path"]


# -------------------------------------------------------------------------------------------------
def test_page_is_served_and_self_contained(web, tab):
    r = httpx.get(web.url + "/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    for ref in re.findall(r'(?:src|href)="([^"]+)"', html):
        assert not re.match(r"^(https?:)?//", ref), f"external reference {ref}"
    for asset in ("/static/app.js", "/static/style.css"):
        assert httpx.get(web.url + asset).status_code == 200
    page = tab.page
    page.wait_for_selector("#server-status.ok")
    assert page.inner_text("#server-status") == "server ready"
    # every form control has an accessible name
    unnamed = page.evaluate("""() => Array.from(document.querySelectorAll('input, select, textarea, button'))
        .filter(el => el.type !== 'hidden' && !el.closest('[hidden]') &&
                !(el.labels && el.labels.length) && !el.getAttribute('aria-label') && !el.textContent.trim())
        .map(el => el.id || el.outerHTML.slice(0, 80))""")
    assert unnamed == []
    # the page is not in the API description, its support endpoints are
    spec = httpx.get(web.url + "/openapi.json").json()
    assert "/" not in spec["paths"] and "/v1/videos/preview" in spec["paths"]
    tab.shot("01-start")


def test_bad_file_shows_the_server_problem(web, tab, tmp_path):
    bad = tmp_path / "notes.mp4"
    bad.write_bytes(b"this is a text file, not a video\n" * 10)
    expected = httpx.post(web.url + "/v1/videos/preview", content=bad.read_bytes(),
                          headers={"Content-Type": "application/octet-stream"})
    assert expected.status_code == 415 and expected.headers["content-type"].startswith("application/problem+json")
    page = tab.page
    page.set_input_files("#video-file", str(bad))
    title, detail = _problem(page, "#video-section")
    assert (title, detail) == (expected.json()["title"], expected.json()["detail"])
    assert page.is_disabled("#track-start")
    tab.shot("02-bad-file")
    # a truncated video: the decoder's own words
    trunc = tmp_path / "cut.mp4"
    trunc.write_bytes(open(runup_clip_path(), "rb").read()[:3000])
    expected = httpx.post(web.url + "/v1/videos/preview", content=trunc.read_bytes(),
                          headers={"Content-Disposition": 'attachment; filename="cut.mp4"'}).json()
    assert expected["detail"].startswith("cut.mp4: ")  # the client's name, never the server's path
    page.set_input_files("#video-file", str(trunc))
    page.wait_for_function("""(t) => document.querySelector('#video-section .problem-title')?.textContent === t""",
                           arg=expected["title"])
    assert _problem(page, "#video-section") == (expected["title"], expected["detail"])
    assert os.listdir(os.path.join(web.data_dir, "uploads")) == []  # previews leave nothing behind


def test_video_preview_click_track_and_numbers(web, tab, clip):
    from engine.synth.video import preset, scene_params

    cx, cy = scene_params(preset("phone", **CLIP_CFG)).center_xy
    page = tab.page
    page.set_input_files("#video-file", clip)
    page.wait_for_selector("#preview-figure:not([hidden])")
    assert not page.locator("#video-section .problem").is_visible()
    status = page.inner_text("#preview-status")
    assert "1280×720" in status and "75 frames" in status
    # the automatic ROI is what the server found, drawn as a square
    auto = httpx.post(web.url + "/v1/videos/preview", content=open(clip, "rb").read()).json()["auto_roi"]
    assert float(page.input_value("#roi-x")) == pytest.approx(auto["center_x"], abs=0.06)
    assert float(page.input_value("#roi-y")) == pytest.approx(auto["center_y"], abs=0.06)
    assert int(page.input_value("#roi-size")) == auto["size"]
    assert _ink(page, "#preview-canvas", (255, 212, 0), tol=40) > 200  # the yellow ROI square

    # click the screw head (its true centre in the rendered scene)
    box = page.locator("#preview-canvas").bounding_box()
    page.mouse.click(box["x"] + (cx + 0.5) / 1280 * box["width"], box["y"] + (cy + 0.5) / 720 * box["height"])
    px_per_css = 1280 / box["width"]
    x, y = float(page.input_value("#roi-x")), float(page.input_value("#roi-y"))
    assert abs(x - cx) <= px_per_css and abs(y - cy) <= px_per_css, (x, y, cx, cy)
    assert "clicked" in page.inner_text("#roi-source")
    tab.shot("03-preview")

    page.fill("#opt-seed", "1")
    page.click("#track-start")
    # live progress from SSE while it runs
    page.wait_for_function("() => document.querySelector('#track-text').textContent.includes('running')",
                           timeout=60_000)
    tab.shot("04-tracking")
    page.wait_for_selector("#speed-section:not([hidden])", timeout=120_000)
    job_id = page.get_attribute("#speed-section", "data-job-id")
    job = web.client.get(f"/v1/jobs/{job_id}").json()
    assert job["status"] == "succeeded" and job["params"]["seed"] == 1
    assert job["params"]["center_x"] == pytest.approx(x) and job["params"]["center_y"] == pytest.approx(y)
    assert page.inner_text("#track-text") == f"succeeded: {job['progress']['done']} / {job['progress']['total']} frames"
    assert page.evaluate("document.querySelector('#upload-progress').value") == 1
    result = web.client.get(f"/v1/jobs/{job_id}/result").json()

    # the numbers shown are the API's
    ias, meta = result["ias"], result["meta"]
    good = [v for v, ok in zip(ias["rev_per_s"], ias["valid"]) if ok and v is not None]
    assert len(good) > 30
    mean, lo, hi = np.mean(good), min(good), max(good)
    assert float(_stat(page, "mean")) == pytest.approx(mean * 60, abs=0.051)
    assert float(_stat(page, "min")) == pytest.approx(lo * 60, abs=0.051)
    assert float(_stat(page, "max")) == pytest.approx(hi * 60, abs=0.051)
    assert _stat(page, "valid") == f"{len(good)} / {len(ias['t_s'])}"
    assert _stat(page, "frames") == str(meta["n_frames"])
    assert _stat(page, "roi") == f"{meta['roi']['center_x']:.1f}, {meta['roi']['center_y']:.1f}, {meta['roi']['size']}"
    assert _stat(page, "method") == ias["recommended"]
    assert _stat(page, "tracked_by").startswith(meta["method"])  # auto's choice, and why
    tab.shot("05-speed-rpm", full=True)
    # the speed plot is drawn: the recommended series (dark blue, over the two methods) spans the run-up
    assert _ink(page, "#ias-canvas", (31, 78, 156), tol=50) > 300
    rows = _ink_rows(page, "#ias-canvas", (31, 78, 156), tol=50)
    height = page.evaluate("document.querySelector('#ias-canvas').height")
    assert rows[1] - rows[0] > 0.6 * height, (rows, height)  # from near 0 to the top speed
    legend = page.inner_text("#ias-legend")
    assert "recommended" in legend and "differencing" in legend and "Hilbert" in legend
    # the fitted templates over a decoded frame
    page.wait_for_function("() => document.querySelector('#frame-info').textContent.startsWith('t = ')")
    assert _ink(page, "#frame-canvas", (224, 49, 43), tol=60) > 30  # the red outer hexagon
    page.locator("#frame-slider").fill(str(len(result["frames"]) // 2))
    mid = result["frames"][len(result["frames"]) // 2]
    idx = mid["index"]
    # counted from 1 like the total; the angle within one turn, with its turn
    page.wait_for_function(f"() => document.querySelector('#frame-label').textContent === "
                           f"'frame {idx + 1} of {result['meta']['n_frames']}'")
    page.wait_for_function(f"() => document.querySelector('#frame-info').textContent.includes('t = {mid['t_s']:.3f} s')")
    if mid["angle_rad"] is not None:
        deg = np.degrees(mid["angle_rad"])
        shown = re.search(r"angle ([0-9.]+)° \(turn (-?\d+)\)", page.inner_text("#frame-info"))
        assert shown, page.inner_text("#frame-info")
        assert 0.0 <= float(shown.group(1)) < 360.0
        assert abs((float(shown.group(1)) + 360.0 * int(shown.group(2))) - deg) < 0.06

    # rpm -> rev/s
    page.check("input[name=unit][value=revs]")
    assert float(_stat(page, "mean")) == pytest.approx(mean, abs=0.00051)
    assert "rev/s" in page.inner_text("#ias-summary")
    assert _ink(page, "#ias-canvas", (31, 78, 156), tol=50) > 300
    tab.shot("06-speed-revs")
    page.check("input[name=unit][value=rpm]")

    # downloads: the result JSON is the API's, the CSV has a row per sample
    with page.expect_download() as dl:
        page.click("#dl-ias-json")
    assert json.loads(open(dl.value.path()).read()) == result
    with page.expect_download() as dl:
        page.click("#dl-ias-csv")
    rows = open(dl.value.path()).read().strip().splitlines()
    assert rows[0].startswith("t_s,rev_per_s,rpm,valid") and len(rows) == len(ias["t_s"]) + 1
    with page.expect_download() as dl:
        page.click("#dl-ias-png")
    assert open(dl.value.path(), "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    _CLIP["job"] = job_id


def _accelerometer() -> bytes:
    from engine.synth.video import preset, scene_params

    cfg = preset("phone", **CLIP_CFG)
    theta = scene_params(cfg).profile.angle_rad(np.arange(int(cfg.seconds * FS)) / FS)
    x = sum(a * np.sin(o * theta) for o, a in ORDERS.items())
    x = x + 0.01 * np.random.default_rng(0).standard_normal(theta.size)
    buf = io.BytesIO()
    np.save(buf, x)
    return buf.getvalue()


def test_order_spectrum_of_the_video_job(web, tab, tmp_path):
    video_job = _CLIP.get("job")
    if not video_job:
        pytest.skip("needs the video job of the previous test")
    page = tab.page
    acc = tmp_path / "acc.npy"
    acc.write_bytes(_accelerometer())
    page.locator("#orders-section").scroll_into_view_if_needed()
    assert page.input_value("#speed-job-select") == video_job
    page.set_input_files("#sig-file", str(acc))
    page.fill("#sig-fs", str(FS))
    page.fill("#ord-max", "8")
    page.fill("#ord-res", "0.2")
    page.select_option("#ord-window", "hann")
    page.click("#orders-start")
    page.wait_for_selector("#orders-result:not([hidden])", timeout=60_000)
    job_id = page.get_attribute("#orders-result", "data-job-id")
    job = web.client.get(f"/v1/jobs/{job_id}").json()
    assert job["kind"] == "orders" and job["params"]["speed"]["job_id"] == video_job
    assert job["input"]["filename"] == "acc.npy"
    spec = web.client.get(f"/v1/jobs/{job_id}/result").json()
    assert spec["speed_source"] == "ias"
    orders, amp = np.asarray(spec["orders"]), np.asarray(spec["amplitude"])
    # the largest peaks shown are the API's bins: orders 1 and 3 of the synthetic signal
    res = spec["resolution_orders"]
    assert res == pytest.approx(0.2)
    cells = page.locator("#peaks-table tbody tr")
    shown = [(float(cells.nth(i).locator("td").nth(0).inner_text()), float(cells.nth(i).locator("td").nth(1).inner_text()))
             for i in range(2)]
    for (order, a), true_order in zip(shown, sorted(ORDERS, key=ORDERS.get, reverse=True)):
        k = int(np.argmin(np.abs(orders - order)))
        assert order == pytest.approx(orders[k], abs=0.006) and a == pytest.approx(amp[k], rel=1e-3)
        assert abs(order - true_order) <= res + 1e-9, (shown, true_order)
    assert shown[0][1] == pytest.approx(amp.max(), rel=1e-3)
    assert _stat(page, "resolution", "#orders-summary") == f"{float(f'{res:.4g}'):g}"
    assert _stat(page, "source", "#orders-summary") == "ias"
    assert _ink(page, "#spectrum-canvas", (31, 78, 156), tol=50) > 150
    assert page.is_hidden("#map-block")  # not asked for
    page.locator("#orders-section").scroll_into_view_if_needed()
    tab.shot("07-order-spectrum", full=True)
    with page.expect_download() as dl:
        page.click("#dl-ord-csv")
    rows = open(dl.value.path()).read().strip().splitlines()
    assert rows[0] == f"order,amplitude_{spec['amplitude_kind']}" and len(rows) == len(orders) + 1

    # bad order parameters: the server's validation problem, with its errors[]
    page.fill("#sig-column", "3")
    page.click("#orders-start")
    title, detail = _problem(page, "#orders-section")
    assert title == "Invalid order parameters" and "column" in detail
    page.fill("#sig-column", "0")


def test_order_map_from_a_tacho_column(web, tab, tmp_path):
    from engine.synth.signals import profile, render_tacho, synth_signal

    prof = profile("runup", duration_s=8.0)  # 10 -> 50 rev/s
    fs = 4000.0
    _, x = synth_signal(prof, fs, orders=((1.0, 1.0), (4.0, 0.4)), fixed_hz=None, seed=2)
    tacho, _ = render_tacho(prof, fs, pulses_per_rev=1)
    sig = tmp_path / "bench-run.csv"
    np.savetxt(sig, np.column_stack([x, tacho]), delimiter=",", header="acc,tacho", fmt="%.6g")
    page = tab.page
    page.set_input_files("#sig-file", str(sig))
    page.check("input[name=speed-src][value=tacho]")
    assert page.is_visible("#tacho-column") and page.is_hidden("#speed-job-select")
    page.fill("#tacho-column", "1")
    page.fill("#sig-fs", str(fs))
    page.fill("#ord-res", "")
    page.fill("#ord-max", "6")
    page.check("#ord-map")
    before = page.get_attribute("#orders-result", "data-job-id")
    page.click("#orders-start")
    # a job id that is there and new (run alone, there is none before: undefined !== null would pass at once)
    page.wait_for_function("(b) => { const id = document.querySelector('#orders-result').dataset.jobId; "
                           "return !!id && id !== b; }", arg=before,
                           timeout=60_000)
    job_id = page.get_attribute("#orders-result", "data-job-id")
    assert wait_job(web, job_id, timeout=60)["status"] == "succeeded"
    spec = web.client.get(f"/v1/jobs/{job_id}/result").json()
    assert spec["speed_source"] == "tacho" and "map" in spec
    page.wait_for_selector("#map-block:not([hidden])")
    assert _ink(page, "#map-canvas", (253, 231, 37), tol=60) > 100  # the bright orders of the map
    assert _ink(page, "#map-canvas", (68, 1, 84), tol=30) > 500  # its low end
    first = float(page.locator("#peaks-table tbody tr").first.locator("td").first.inner_text())
    assert abs(first - 1.0) <= 2 * spec["resolution_orders"]
    page.locator("#orders-result").scroll_into_view_if_needed()
    tab.shot("08-order-map", full=True)
    page.check("input[name=speed-src][value=job]")
    _CLIP["orders_job"] = job_id  # the one shown


def test_job_list_open_and_delete(web, tab):
    page = tab.page
    order_job = _CLIP.get("orders_job")
    if not order_job:
        pytest.skip("needs the jobs of the previous tests")
    page.click("#jobs-refresh")
    row = page.locator(f"#jobs-table tr[data-job-id='{order_job}']")
    row.wait_for()
    assert "succeeded" in row.inner_text() and "orders" in row.inner_text()
    page.locator("#jobs-section").scroll_into_view_if_needed()
    tab.shot("09-jobs")
    delete = row.get_by_role("button", name=re.compile("^Delete"))
    delete.click()
    assert delete.inner_text() == "Confirm delete"
    delete.click()
    row.wait_for(state="detached")
    assert web.client.get(f"/v1/jobs/{order_job}").status_code == 404
    assert page.is_hidden("#orders-result")
    # open the video job again from the list
    vrow = page.locator(f"#jobs-table tr[data-job-id='{_CLIP['job']}']")
    vrow.get_by_role("button", name=re.compile("^Open")).click()
    page.wait_for_function(f"() => document.querySelector('#speed-section').dataset.jobId === '{_CLIP['job']}'")


@pytest.mark.parametrize("scene", ["noise", "fan"])
def test_verdict_banner_and_unconfirmed_samples(web, tab, tmp_path, scene):
    """An unusable video (noise) shows an error banner with the reasons, a degraded one a warning;
    the job list marks them; invalid samples are never drawn in the method colours."""
    from engine.synth.video import preset, render_video

    path = str(tmp_path / f"{scene}.mp4")
    if scene == "noise":
        render_video(path, preset("phone", width=640, height=360, seconds=2, scene="noise"))
    else:
        render_video(path, preset("phone", width=1280, height=720, seconds=5))
    r = web.client.post("/v1/videos", content=open(path, "rb").read(), headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    job = wait_job(web, r.json()["id"], timeout=120)
    assert job["status"] == "succeeded"
    q = job["quality"]
    page = tab.page
    page.click("#jobs-refresh")
    row = page.locator(f"#jobs-table tr[data-job-id='{job['id']}']")
    row.wait_for()
    if q["verdict"] != "good":
        assert row.locator(f".badge.{q['verdict']}").inner_text() == q["verdict"]
    row.get_by_role("button", name=re.compile("^Open")).click()
    page.wait_for_function(f"() => document.querySelector('#speed-section').dataset.jobId === '{job['id']}'")
    banner = page.locator("#quality-banner")
    if q["verdict"] == "good":
        assert banner.is_hidden()
        return
    banner.wait_for(state="visible")
    assert banner.get_attribute("data-verdict") == q["verdict"]
    assert banner.get_attribute("role") == ("alert" if q["verdict"] == "unusable" else "status")
    title = banner.locator(".quality-title").inner_text()
    assert ("Unusable" in title) if q["verdict"] == "unusable" else (f"{round(100 * q['valid_fraction'])} %" in title)
    reasons = [t.strip().lower() for t in banner.locator(".quality-reasons li").all_inner_texts()]
    assert reasons == [t.lower() for t in q["reasons"]]
    assert _stat(page, "verdict") == q["verdict"]
    if q["verdict"] == "unusable":  # nothing valid: nothing in the recommended colour, the rest grey
        assert _ink(page, "#ias-canvas", (31, 78, 156), tol=30) == 0
    assert "not confirmed" in page.inner_text("#ias-legend")
    tab.shot(f"10-verdict-{q['verdict']}", full=True)
    page.locator("#video-section").scroll_into_view_if_needed()


def test_cancel_a_running_job(web, tab, clip):
    page = tab.page
    r = web.client.post("/v1/videos", params={"profile": "paper"}, content=open(clip, "rb").read(),
                        headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202
    job_id = r.json()["id"]
    page.click("#jobs-refresh")
    row = page.locator(f"#jobs-table tr[data-job-id='{job_id}']")
    row.get_by_role("button", name=re.compile("^Cancel")).click()
    page.wait_for_function(
        f"""() => document.querySelector("#jobs-table tr[data-job-id='{job_id}'] .badge")?.textContent === 'cancelled'""",
        timeout=30_000)
    assert web.client.get(f"/v1/jobs/{job_id}").json()["status"] == "cancelled"
    # the focus stays with the job (its Cancel button became Delete), not lost to the page
    page.wait_for_function(f"""() => document.activeElement?.closest("tr")?.dataset.jobId === '{job_id}'""")
    assert page.evaluate("document.activeElement.textContent") == "Delete"


def test_api_key_is_asked_once(browser, tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("web_key") / "data"), env={"ORDERTRACK_API_KEY": "s3cret-key"})
    t = Page(browser, srv.url)
    try:
        page = t.page
        page.wait_for_selector("#key-dialog[open]")
        assert "Unauthorized" in page.inner_text("#key-why")
        t.shot("10-api-key")
        page.fill("#key-input", "wrong")
        page.click("#key-dialog button[value=ok]")
        page.wait_for_selector("#key-dialog[open]")  # asked again: that key was refused, and it says so
        page.wait_for_function("() => document.querySelector('#key-why').textContent.includes('not accepted')")
        assert page.locator("#key-input").input_value() == ""
        page.fill("#key-input", "s3cret-key")
        page.click("#key-dialog button[value=ok]")
        page.wait_for_selector("#jobs-empty:not([hidden])")
        assert page.is_hidden("#jobs-section .problem")
        assert page.evaluate("sessionStorage.getItem('ordertrack.apiKey')") == "s3cret-key"
        page.reload()
        page.wait_for_selector("#server-status.ok")
        page.wait_for_selector("#jobs-empty:not([hidden])")
        assert not page.is_visible("#key-dialog")  # kept for the tab: not asked again
        # and the key goes with the uploads too
        page.set_input_files("#video-file", runup_clip_path())
        page.wait_for_selector("#preview-figure:not([hidden])")
    finally:
        t.close()
        srv.stop()


def test_page_support_endpoints(web, clip):
    """POST /v1/videos/preview and GET /v1/jobs/{id}/frames/{index} over plain HTTP."""
    import base64

    import cv2

    data = open(clip, "rb").read()
    r = web.client.post("/v1/videos/preview", content=data, headers={"Content-Type": "video/mp4"})
    assert r.status_code == 200, r.text
    p = r.json()
    assert (p["width"], p["height"], p["n_frames"], p["codec"]) == (1280, 720, 75, "h264")
    assert p["auto_roi"]["size"] == p["default_size"] and p["auto_roi_error"] is None
    img = cv2.imdecode(np.frombuffer(base64.b64decode(p["image"].split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (720, 1280, 3)
    # a leading part of a file whose index is at the end (as here) is a 422 (the page then sends it
    # all); nothing is ever queued or kept
    jobs_before = web.client.get("/v1/jobs").json()["jobs"]
    head = web.client.post("/v1/videos/preview", content=data[: len(data) // 2])
    assert head.status_code == 422 and head.json()["title"] == "Video cannot be decoded"
    assert web.client.get("/v1/jobs").json()["jobs"] == jobs_before
    assert not [n for n in os.listdir(os.path.join(web.data_dir, "uploads")) if n.startswith("preview-")]
    for body, status in ((b"", 422), (b"\x89PNG\r\n\x1a\n" + bytes(200), 415)):
        e = web.client.post("/v1/videos/preview", content=body)
        assert e.status_code == status and e.headers["content-type"].startswith("application/problem+json")

    jobs = web.client.get("/v1/jobs", params={"kind": "video", "status": "succeeded"}).json()["jobs"]
    if not jobs:  # the browser tests that leave one did not run (no chromium here): track the clip now
        r = web.client.post("/v1/videos", params={"stages": 1}, content=data, headers={"Content-Type": "video/mp4"})
        assert r.status_code == 202, r.text
        jobs = [wait_job(web, r.json()["id"], timeout=120)]
        assert jobs[0]["status"] == "succeeded", jobs[0]
    job = jobs[0]
    meta = web.client.get(f"/v1/jobs/{job['id']}/result").json()["meta"]
    roi, n_frames = meta["roi"], meta["n_frames"]  # (the newest video job: another test's clip may be longer)
    f = web.client.get(f"/v1/jobs/{job['id']}/frames/10", params=roi)
    assert f.status_code == 200 and f.headers["content-type"] == "image/jpeg"
    crop = cv2.imdecode(np.frombuffer(f.content, np.uint8), cv2.IMREAD_COLOR)
    assert crop.shape == (roi["size"], roi["size"], 3) and int(f.headers["x-crop-size"]) == roi["size"]
    assert abs(int(f.headers["x-crop-x0"]) + (roi["size"] - 1) / 2 - roi["center_x"]) <= 0.5
    whole = web.client.get(f"/v1/jobs/{job['id']}/frames/0")
    assert cv2.imdecode(np.frombuffer(whole.content, np.uint8), cv2.IMREAD_COLOR).shape == (720, 1280, 3)
    for path, params, status in ((f"/v1/jobs/{job['id']}/frames/{n_frames}", {}, 404),
                                 (f"/v1/jobs/{job['id']}/frames/3", {"center_x": 5}, 422),
                                 ("/v1/jobs/00000000-0000-4000-8000-000000000000/frames/0", {}, 404),
                                 (f"/v1/jobs/{job['id']}/frames/-1", {}, 422)):
        e = web.client.get(path, params=params)
        assert e.status_code == status and e.headers["content-type"].startswith("application/problem+json"), path


def test_a_failed_jobs_problem_is_shown_in_plain_words(web, tab):
    """"Why?" on a failed job shows the problem's title and detail, not "[object Object]"."""
    import io
    import json as _json

    import numpy as np

    buf = io.BytesIO()
    np.save(buf, np.random.default_rng(2).standard_normal(4000))
    # a valid upload whose speed never overlaps the signal: the job fails with a problem
    params = {"fs": 1000, "speed": {"t_s": [100, 101], "rev_per_s": [5, 5]}}
    r = web.client.post("/v1/order-spectra", files={"signal": ("a.npy", buf.getvalue()),
                                                    "params": (None, _json.dumps(params))})
    assert r.status_code == 202, r.text
    job = wait_job(web, r.json()["id"])
    assert job["status"] == "failed" and job["error"]["title"]
    page = tab.page
    page.click("#jobs-refresh")
    row = page.locator(f"#jobs-table tr[data-job-id='{job['id']}']")
    row.wait_for()
    row.get_by_role("button", name=re.compile("^Show the error of")).click()
    title, detail = _problem(page, "#jobs-section")
    assert title == job["error"]["title"] and detail == job["error"]["detail"]
    assert "object Object" not in title + detail
    page.locator("#jobs-section .problem-close").click()


def test_start_waits_for_a_centre_when_nothing_is_seen_turning(web, tab, tmp_path):
    """A video in which nothing turns (a black one) has no automatic ROI: Start stays disabled, with a plain explanation, until a
    centre is clicked."""
    from engine.synth.video import preset, render_video

    path = str(tmp_path / "still.mp4")
    render_video(path, preset("phone", width=640, height=360, seconds=2, scene="black"))
    assert httpx.post(web.url + "/v1/videos/preview", content=open(path, "rb").read()).json()["auto_roi"] is None
    page = tab.page
    page.set_input_files("#video-file", path)
    page.wait_for_selector("#preview-figure:not([hidden])")
    assert page.is_disabled("#track-start")
    hint = page.locator("#track-start-hint")
    assert hint.is_visible() and "click the centre" in hint.inner_text()
    canvas = page.locator("#preview-canvas")
    box = canvas.bounding_box()
    canvas.click(position={"x": box["width"] / 2, "y": box["height"] / 2})
    page.wait_for_function("() => !document.querySelector('#track-start').disabled")
    assert hint.is_hidden()
    assert page.input_value("#roi-x") and page.input_value("#roi-y")


def test_a_signal_without_a_sample_rate_is_refused_before_the_upload(web, tab, tmp_path):
    """A CSV has no sample rate: the page says so once, and sends nothing."""
    acc = tmp_path / "acc.csv"
    acc.write_text("\n".join(f"{v:.5f}" for v in np.sin(np.arange(20000) * 0.01)))
    uploads = os.path.join(web.data_dir, "uploads")
    before = sorted(os.listdir(uploads))
    page = tab.page
    page.set_input_files("#sig-file", str(acc))
    page.fill("#sig-fs", "")
    page.click("#orders-start")
    title, detail = _problem(page, "#orders-section")
    assert title == "Sample rate needed" and "acc.csv" in detail and "Sample rate (Hz)" in detail
    assert page.locator("#orders-section .problem").count() == 1
    assert page.evaluate("document.activeElement.id") == "sig-fs"
    # nothing was uploaded (the list is newest first)
    assert not any((j.get("input") or {}).get("filename") == "acc.csv" for j in web.client.get("/v1/jobs").json()["jobs"])
    assert sorted(os.listdir(uploads)) == before
    page.locator("#orders-section .problem-close").click()


def test_a_phone_screen_needs_no_sideways_scrolling(browser, web, clip):
    """390 px wide (a phone): the page, with a tracked result on it, fits the screen."""
    ctx = browser.new_context(viewport={"width": 390, "height": 844})
    try:
        page = ctx.new_page()
        page.set_default_timeout(20_000)
        page.goto(web.url + "/")
        page.wait_for_load_state("networkidle")
        page.set_input_files("#video-file", clip)
        page.wait_for_selector("#preview-figure:not([hidden])")
        wide = page.evaluate(
            """() => [...document.querySelectorAll('body *')]
                 .filter(e => !e.closest('.table-wrap') && e.getClientRects().length
                              && e.getBoundingClientRect().right > window.innerWidth + 0.5)
                 .map(e => e.tagName + '#' + e.id + '.' + e.className)""")
        assert wide == [], wide
        assert page.evaluate("document.documentElement.scrollWidth") <= 390
    finally:
        ctx.close()


def test_an_overlay_is_offered_with_its_job_after_a_reload(web, browser, clip):
    """The overlay MP4 belongs to the job: a new tab opening the job from the list offers it."""
    r = web.client.post("/v1/videos", params={"overlay": "true"}, content=open(clip, "rb").read(),
                        headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202 and r.json()["overlay"] is True
    job = wait_job(web, r.json()["id"], timeout=120)
    assert job["status"] == "succeeded" and job["overlay"] is True
    assert web.client.get(f"/v1/jobs/{job['id']}/overlay.mp4").status_code == 200
    t = Page(browser, web.url)  # a fresh tab: it did not submit the job
    try:
        page = t.page
        page.click("#jobs-refresh")
        row = page.locator(f"#jobs-table tr[data-job-id='{job['id']}']")
        row.get_by_role("button", name=re.compile("^Open")).click()
        page.wait_for_function(f"() => document.querySelector('#speed-section').dataset.jobId === '{job['id']}'")
        assert page.is_visible("#dl-overlay")
        # a job without one does not offer it
        plain = [j for j in web.client.get("/v1/jobs").json()["jobs"]
                 if j["kind"] == "video" and j["status"] == "succeeded" and not j["overlay"]]
        if plain:
            page.locator(f"#jobs-table tr[data-job-id='{plain[0]['id']}']").get_by_role(
                "button", name=re.compile("^Open")).click()
            page.wait_for_function(
                f"() => document.querySelector('#speed-section').dataset.jobId === '{plain[0]['id']}'")
            assert page.is_hidden("#dl-overlay")
    finally:
        t.close()


def test_a_bladed_rotor_by_polar_shows_its_candidates_and_a_range_settles_it(web, tab, tmp_path):
    """The method selector sends method/rpm_min/rpm_max; an ambiguous rotor's banner lists the
    candidate speeds, and the range taken from them gives a confirmed speed near the truth."""
    from engine.synth.appearance import Appearance
    from engine.synth.video import preset, render_video

    path = str(tmp_path / "rotor4.mp4")
    # 4 blades at 5 rev/s and 30 fps: 60 deg/frame, past the 45 deg/frame limit; no hub wobble (a
    # once-per-revolution feature of the renderer's own)
    render_video(path, preset("phone", width=1280, height=720, seconds=3.0, profile="steady", max_rev_per_s=5.0,
                              seed=1, scene="round_hub", appearance=Appearance(n_blades=4), wobble_px=0.0))
    page = tab.page
    page.set_input_files("#video-file", path)
    page.wait_for_selector("#preview-figure:not([hidden])")
    assert page.input_value("#opt-method") == "auto"
    page.select_option("#opt-method", "polar")

    def run() -> dict:
        before = page.get_attribute("#speed-section", "data-job-id")
        page.wait_for_function("() => !document.querySelector('#track-start').disabled")
        page.click("#track-start")
        page.wait_for_function(f"() => document.querySelector('#speed-section').dataset.jobId !== '{before}' && "
                               "!document.querySelector('#speed-section').hidden && "
                               "document.querySelector('#track-text').textContent.startsWith('succeeded')",
                               timeout=120_000)
        job_id = page.get_attribute("#speed-section", "data-job-id")
        return web.client.get(f"/v1/jobs/{job_id}").json()

    job = run()
    assert job["params"]["method"] == "polar" and job["quality"]["verdict"] == "degraded"
    cand = page.locator("#quality-banner .quality-candidates")
    cand.wait_for(state="visible")
    text = cand.inner_text()
    assert "4-fold" in text and "speed range" in text, text
    span = web.client.get(f"/v1/jobs/{job['id']}/result").json()["meta"]["ambiguity"]["candidates_t_s"]
    assert f"from {span[0]:.1f} s to {span[1]:.1f} s" in text, (text, span)  # the stretch they describe
    shown = [float(x) for x in re.findall(r"[+-]\d+", text.split("one of", 1)[1].split("rpm", 1)[0])]
    result = web.client.get(f"/v1/jobs/{job['id']}/result").json()
    # (halves away from zero, as the CLI and the reason round them: 748.5 shows as 749, -247.5 as -248)
    assert shown == [math.copysign(math.floor(abs(c) + 0.5), c)
                     for c in result["meta"]["ambiguity"]["candidates_rpm"][:8]]
    assert min(abs(c - 300.0) for c in shown) < 0.02 * 300.0  # the true 300 rpm is among them
    assert "blade alias" in page.inner_text("#quality-banner .quality-title")
    tab.shot("12-rotor-ambiguous", full=True)
    # settle it with a range around the candidate that is right
    page.fill("#opt-rpm-min", "250")
    page.fill("#opt-rpm-max", "350")
    job = run()
    assert job["params"]["rpm_min"] == 250 and job["params"]["rpm_max"] == 350
    assert job["quality"]["verdict"] in ("good", "degraded") and job["quality"]["valid_fraction"] > 0.5
    assert page.locator("#quality-banner .quality-candidates").is_hidden()
    result = web.client.get(f"/v1/jobs/{job['id']}/result").json()
    rpm = [v for v, ok in zip(result["ias"]["rpm"], result["ias"]["valid"]) if ok]
    assert abs(np.median(rpm) - 300.0) < 0.02 * 300.0


def test_speed_plot_methods_switch_and_a_click_shows_that_frame(web, tab, clip):
    """The legend switches each curve (the recommended one off shows the method under it); a click on the curve
    shows the frame nearest that time; "Next flagged frame" walks the frames the tracker flagged."""
    r = web.client.post("/v1/videos", content=open(clip, "rb").read(), headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    job = wait_job(web, r.json()["id"], timeout=120)
    assert job["status"] == "succeeded"
    result = web.client.get(f"/v1/jobs/{job['id']}/result").json()
    page = tab.page
    page.click("#jobs-refresh")
    row = page.locator(f"#jobs-table tr[data-job-id='{job['id']}']")
    row.get_by_role("button", name=re.compile("^Open")).click()
    page.wait_for_function(f"() => document.querySelector('#speed-section').dataset.jobId === '{job['id']}'")
    # COLORS.rec in video.js, and COLORS.diff drawn at alpha 0.85 over white
    blue, orange = (31, 78, 156), tuple(round(0.85 * c + 0.15 * 255) for c in (224, 123, 0))
    rec = page.locator("#ias-legend input[data-series='recommended']")
    dif = page.locator("#ias-legend input[data-series='differencing']")
    assert rec.is_checked() and dif.is_checked()
    blue_on, orange_on = _ink(page, "#ias-canvas", blue, tol=30), _ink(page, "#ias-canvas", orange, tol=40)
    assert blue_on > 50
    # the recommended curve lies over the differencing one it is built on: off, that one shows
    rec.uncheck()
    page.wait_for_function("() => window.ordertrack.hiddenSeries.has('recommended')")
    assert _ink(page, "#ias-canvas", blue, tol=30) < 0.05 * blue_on
    orange_alone = _ink(page, "#ias-canvas", orange, tol=40)
    assert orange_alone > max(50, orange_on)
    page.locator("#ias-legend").scroll_into_view_if_needed()
    tab.shot("13-speed-methods-switched")
    dif.uncheck()
    page.wait_for_function("() => window.ordertrack.hiddenSeries.has('differencing')")
    assert _ink(page, "#ias-canvas", orange, tol=40) < 0.05 * orange_alone
    rec.check()
    dif.check()
    page.wait_for_function("() => window.ordertrack.hiddenSeries.size === 0")
    assert _ink(page, "#ias-canvas", blue, tol=30) > 0.9 * blue_on
    # a click at 3/4 of the plot's width: the frame nearest that time
    plot = page.evaluate("() => { const p = document.querySelector('#ias-canvas')._plot; "
                         "return {l: p.m.l, pw: p.pw, x0: p.x0, x1: p.x1}; }")
    canvas = page.locator("#ias-canvas")
    h = canvas.bounding_box()["height"]
    # a click on sample 70 % of the way (on its time: half a sample, ~15 px, either side is still it)
    want = int(0.7 * len(result["ias"]["t_s"]))
    t_want = result["ias"]["t_s"][want]
    canvas.click(position={"x": plot["l"] + (t_want - plot["x0"]) / (plot["x1"] - plot["x0"]) * plot["pw"], "y": h / 2})
    n = result["meta"]["n_frames"]
    page.wait_for_function(f"() => document.querySelector('#frame-label').textContent === "
                           f"'frame {result['frames'][want]['index'] + 1} of {n}'")
    assert int(page.input_value("#frame-slider")) == want
    flagged = [i for i, f in enumerate(result["frames"]) if f["flags"]]
    button = page.locator("#frame-flagged")
    if not flagged:
        assert button.is_disabled()
        return
    button.click()
    nxt = next((i for i in flagged if i > want), flagged[0])
    page.wait_for_function(f"() => +document.querySelector('#frame-slider').value === {nxt}")
