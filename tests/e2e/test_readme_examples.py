"""The README's examples work as written: the set-up commands are the two the
project promises, the curl block and the Python example run verbatim against a
live server, the configuration table matches the settings, and ``ordertrack
demo`` through the service gives what the direct run gives."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from tests.server import ROOT, Server

README = os.path.join(ROOT, "README.md")
SETUP = [
    "python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[server]' && ordertrack demo",
    "python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[dev]' && python -m pytest -q",
]


def blocks(lang: str | None = None) -> list[str]:
    text = open(README, encoding="utf-8").read()
    return [body for tag, body in re.findall(r"^```(\w*)\n(.*?)^```", text, re.S | re.M) if lang in (None, tag)]


def section(title: str) -> str:
    text = open(README, encoding="utf-8").read()
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert m, f"README has no section {title!r}"
    return m.group(1)


def one_block(title: str, lang: str, needle: str) -> str:
    found = [b for tag, b in re.findall(r"^```(\w*)\n(.*?)^```", section(title), re.S | re.M)
             if tag == lang and needle in b]
    assert len(found) == 1, (title, needle, len(found))
    return found[0]


def _env(tmp_path, url: str) -> dict:
    """The environment of a user's shell: ``ordertrack`` on PATH (a shim where the
    package is only on PYTHONPATH), the server's URL, no stray settings."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ORDERTRACK_")}
    env["PYTHONPATH"] = ROOT
    env["ORDERTRACK_URL"] = url
    path = [os.path.dirname(sys.executable)]
    if shutil.which("ordertrack", path=os.pathsep.join(path + [env.get("PATH", "")])) is None:
        shim = tmp_path / "bin"
        shim.mkdir(exist_ok=True)
        (shim / "ordertrack").write_text(f'#!/bin/sh\nexec "{sys.executable}" -m service.cli "$@"\n')
        (shim / "ordertrack").chmod(0o755)
        path.insert(0, str(shim))
    env["PATH"] = os.pathsep.join(path + [env.get("PATH", "")])
    return env


def test_setup_commands_are_the_first_two_blocks():
    first = [b.strip() for b in blocks("bash")[:2]]
    assert first == SETUP


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("readme_svc") / "data"))
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, server):
    """The README's preparation block (all but the ``ordertrack serve &`` line: the fixture serves)."""
    work = tmp_path_factory.mktemp("readme_inputs")
    prep = one_block("HTTP API (curl)", "bash", "ordertrack synth fan.mp4")
    lines = [ln for ln in prep.splitlines() if not ln.startswith("ordertrack serve")]
    assert len(lines) == len(prep.splitlines()) - 1
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", "\n".join(lines)], cwd=work,
                       env=_env(work, server.url), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (work / "fan.mp4").exists() and (work / "acc.csv").exists()
    return work


def _fresh(tmp_path, inputs):
    for name in ("fan.mp4", "fan.mp4.truth.csv", "acc.csv"):
        shutil.copy(inputs / name, tmp_path / name)
    return tmp_path


def _check_outputs(work):
    from engine.tacho.models import TrackResult
    from engine.orders.models import OrderSpectrumResult

    result = TrackResult.model_validate_json((work / "result.json").read_text())
    assert result.meta.n_frames == 120
    assert (work / "ias.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    spec = OrderSpectrumResult.model_validate_json((work / "spectrum.json").read_text())
    o, a = np.asarray(spec.orders), np.asarray(spec.amplitude)
    assert abs(a[np.argmin(abs(o - 1))] - 0.5 ** 0.5) < 0.05  # sin(angle): order 1 at 1/sqrt(2) rms
    assert abs(a[np.argmin(abs(o - 6))] - 0.5 * 0.5 ** 0.5) < 0.05


def test_curl_commands(server, inputs, tmp_path):
    work = _fresh(tmp_path, inputs)
    block = one_block("HTTP API (curl)", "bash", "curl ")
    if shutil.which("curl"):
        r = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=work, env=_env(work, server.url),
                           capture_output=True, text=True, timeout=180)
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        assert '"title":"Job not found"' in r.stdout  # the problem+json example at the end
        assert "event: status" in r.stdout
    else:  # the same requests with httpx
        _curl_equivalent(server, work, block)
    _check_outputs(work)


def _curl_equivalent(server, work, block):
    import httpx

    for path in ("/v1/videos?stages=3&profile=fast", "/v1/order-spectra", "/result", "/plot.png", "/events"):
        assert path in block  # what the block does, so this stays its equivalent
    with httpx.Client(base_url=server.url, timeout=60) as c, open(work / "fan.mp4", "rb") as fh:
        job = c.post("/v1/videos?stages=3&profile=fast", content=fh, headers={"Content-Type": "video/mp4"})
        job = job.raise_for_status().json()["id"]
        assert c.get(f"/v1/jobs/{job}").status_code == 200
        with c.stream("GET", f"/v1/jobs/{job}/events") as s:
            assert "event: status" in "".join(s.iter_text())
        (work / "result.json").write_bytes(c.get(f"/v1/jobs/{job}/result").raise_for_status().content)
        (work / "ias.png").write_bytes(c.get(f"/v1/jobs/{job}/plot.png").raise_for_status().content)
        params = json.dumps({"fs": 2000, "max_order": 10, "speed": {"job_id": job}})
        ords = c.post("/v1/order-spectra", files=[("params", (None, params, "application/json")),
                                                  ("signal", ("acc.csv", open(work / "acc.csv", "rb")))])
        ords = ords.raise_for_status().json()["id"]
        with c.stream("GET", f"/v1/jobs/{ords}/events") as s:
            "".join(s.iter_text())
        (work / "spectrum.json").write_bytes(c.get(f"/v1/jobs/{ords}/result").raise_for_status().content)
        assert c.get("/v1/jobs?status=succeeded&limit=10").status_code == 200
        r = c.get("/v1/jobs/00000000-0000-4000-8000-000000000000")
        assert r.status_code == 404 and r.json()["title"] == "Job not found"


def test_python_example(server, inputs, tmp_path):
    work = _fresh(tmp_path, inputs)
    code = one_block("Python client", "python", "from service.client import")
    (work / "example.py").write_text(code)
    r = subprocess.run([sys.executable, "example.py"], cwd=work, env=_env(work, server.url),
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = r.stdout
    assert "tracking 120/120 frames" in out
    top = float(re.search(r"top speed (\d+) rpm", out).group(1))
    assert 560 < top < 640  # the clip runs up to ~10 rev/s
    amp = {int(k): float(v) for k, v in re.findall(r"order (\d+): ([0-9.]+) rms", out)}
    assert abs(amp[1] - 0.71) < 0.05 and abs(amp[6] - 0.35) < 0.05
    assert (work / "ias.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_configuration_table_matches_the_settings():
    from service.cli.main import build_parser
    from service.settings import ENV_VARS, Settings

    rows = re.findall(r"^\| (`--[\w-]+`|—) \| `(ORDERTRACK_\w+)` \| ([^|]+) \|", section("Configuration"), re.M)
    by_env = {var: name for name, (var, _) in ENV_VARS.items()}
    serve = build_parser()._subparsers._group_actions[0].choices["serve"]
    flags = {opt for a in serve._actions for opt in a.option_strings}
    documented = set()
    for flag, var, default in rows:
        assert var in by_env, f"README documents {var}, which the settings do not know"
        name = by_env[var]
        documented.add(var)
        if flag != "—":
            assert flag.strip("`") in flags, flag
            assert flag.strip("`") == "--" + name.replace("_", "-")
        want = getattr(Settings(), name)
        got = default.strip().strip("`")
        if want is None:
            assert got == "(none)", (var, got)
        elif isinstance(want, (int, float)):
            assert float(got) == want, (var, got, want)
        else:
            assert got == want, (var, got, want)
    core = {"ORDERTRACK_HOST", "ORDERTRACK_PORT", "ORDERTRACK_DATA_DIR", "ORDERTRACK_WORKERS",
            "ORDERTRACK_MAX_UPLOAD_MB", "ORDERTRACK_API_KEY"}
    assert core <= documented


def _demo(tmp_path, *extra):
    out = tmp_path / ("direct" if extra else "served")
    # a steady 2 s clip: a run-up that short from standstill cannot be confirmed to 2 % (all invalid)
    r = subprocess.run([sys.executable, "-m", "service.cli", "demo", "--seconds", "2", "--profile", "steady",
                        "--out-dir", str(out), "--workers", "1", *extra], cwd=tmp_path, env=_env(tmp_path, ""), capture_output=True,
                       text=True, timeout=180)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return out, r.stdout, r.stderr


def test_demo_through_the_service_matches_direct(tmp_path):
    from engine.tacho.models import TrackResult

    served, out_s, err_s = _demo(tmp_path)
    direct, out_d, _ = _demo(tmp_path, "--direct")
    assert re.search(r"submitted fan\.mp4 to the REST service at http://127\.0\.0\.1:\d+ as job [0-9a-f-]{36}", out_s)
    assert "submitted" not in out_d
    assert "tracking [##############################] 60/60 frames" in err_s  # the progress bar reached the end
    for out in (out_s, out_d):  # the demo's output lines
        assert out.startswith("rendering 2 s synthetic phone video 1280x720 -> ")
        assert "measured (rev/s)" in out and re.search(r"IAS error \([0-9.]+ s trimmed at both ends\): rms", out)
        assert re.search(r"tracked 60 frames in [0-9.]+ s", out) and "wrote " in out
    a = TrackResult.model_validate_json((served / "result.json").read_text())
    b = TrackResult.model_validate_json((direct / "result.json").read_text())
    assert len(a.ias.rev_per_s) == len(b.ias.rev_per_s) == 60
    for x, y in zip(a.ias.rev_per_s, b.ias.rev_per_s):
        assert (x is None) == (y is None) and (x is None or abs(x - y) <= 1e-9)
    err = [ln for ln in out_s.splitlines() if ln.startswith("IAS error")]
    assert err == [ln for ln in out_d.splitlines() if ln.startswith("IAS error")]
    for name in ("ias.png", "overlay.png", "fan.mp4"):
        assert (served / name).exists()
