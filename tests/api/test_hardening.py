"""Issue 13 on a real server (loopback, real SQLite file): bad cursors, non-finite and
out-of-frame parameters, upload bodies refused from their headers or first bytes."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import numpy as np

import pytest

from tests.server import ROOT, Server, assert_problem, runup_clip, wait_job

LIMIT_MB = 4
BUDGET_MB = 64


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return runup_clip(tmp_path_factory)


@pytest.fixture(scope="module")
def hsrv(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("svc_hardening") / "data"), "--max-upload-mb", str(LIMIT_MB),
                 "--max-analysis-mb", str(BUDGET_MB))
    yield srv
    srv.stop()


def _raw(srv, head: bytes, body: bytes = b"", wait_s: float = 10.0) -> tuple[bytes, float]:
    """Send a request head (and the start of a body), then read the answer without sending more;
    (the answer, seconds it took)."""
    with socket.create_connection(("127.0.0.1", srv.port), timeout=wait_s) as s:
        t0 = time.monotonic()
        s.sendall(head + body)
        reply = b""
        try:
            while b"\r\n\r\n" not in reply or not _complete(reply):
                chunk = s.recv(65536)
                if not chunk:
                    break
                reply += chunk
        except socket.timeout:
            pass
        return reply, time.monotonic() - t0


def _complete(reply: bytes) -> bool:
    head, _, body = reply.partition(b"\r\n\r\n")
    for line in head.split(b"\r\n"):
        if line.lower().startswith(b"content-length:"):
            return len(body) >= int(line.split(b":")[1])
    return False


def _status_and_body(reply: bytes) -> tuple[int, dict]:
    head, _, body = reply.partition(b"\r\n\r\n")
    assert b"application/problem+json" in head, head
    return int(head.split(b" ")[1]), json.loads(body)


# -- (4) cursors -------------------------------------------------------------------
@pytest.mark.parametrize("cursor", ["9223372036854775808", "99999999999999999999999999", "9" * 400])
def test_cursor_out_of_range_is_422_naming_cursor(hsrv, cursor):
    body = assert_problem(hsrv.client.get("/v1/jobs", params={"cursor": cursor}), 422)
    assert "cursor" in body["detail"] and body["errors"][0]["loc"] == ["query", "cursor"]


def test_cursor_in_range_still_pages(hsrv):
    r = hsrv.client.get("/v1/jobs", params={"cursor": str(2**63 - 1), "limit": 1})
    assert r.status_code == 200 and isinstance(r.json()["jobs"], list)
    assert_problem(hsrv.client.get("/v1/jobs", params={"cursor": "-1"}), 422)
    assert_problem(hsrv.client.get("/v1/jobs", params={"cursor": "9" * 5000}), 422)


# -- (7) non-finite and out-of-range parameters -------------------------------------
@pytest.mark.parametrize("params, name", [
    ({"fs": 1e308}, "fs"),
    ({"fs": "Infinity"}, "fs"),
    ({"fs": "NaN"}, "fs"),
    ({"fs": 2000, "ratio": 1e300}, "ratio"),
    ({"fs": 2000, "speed": {"t_s": [0, "Infinity"], "rev_per_s": [10, 10]}}, "speed.t_s.1"),
    ({"fs": 2000, "speed": {"t_s": [0, 4], "rev_per_s": [10, 10], "time_offset_s": "-Infinity"}},
     "speed.time_offset_s"),
])
def test_order_params_must_be_finite_and_in_range(hsrv, params, name):
    params = {"max_order": 5, "speed": {"t_s": [0, 4], "rev_per_s": [10, 10]}, **params}
    text = json.dumps(params).replace('"Infinity"', "Infinity").replace('"-Infinity"', "-Infinity")
    text = text.replace('"NaN"', "NaN")
    before = hsrv.uploads()
    r = hsrv.client.post("/v1/order-spectra", files={"signal": ("a.csv", b"1\n2\n3\n" * 100),
                                                     "params": (None, text, "application/json")})
    body = assert_problem(r, 422)
    locs = [".".join(e["loc"][2:]) for e in body["errors"]]
    assert name in locs, body
    assert name.split(".")[0] in body["detail"]
    assert hsrv.uploads() == before


@pytest.mark.parametrize("query, names", [
    ({"center_x": "nan", "center_y": "100"}, ["center_x"]),
    ({"center_x": "inf", "center_y": "-inf"}, ["center_x", "center_y"]),
    ({"center_x": "1e999", "center_y": "10"}, ["center_x"]),
    ({"readout_s": "nan"}, ["readout_s"]),
    ({"center_x": "1280", "center_y": "100"}, ["center_x"]),  # the clip is 1280 x 720: x is 0..1279
    ({"center_x": "640", "center_y": "-0.5"}, ["center_y"]),
    ({"center_x": "-3", "center_y": "5000"}, ["center_x", "center_y"]),
])
def test_video_params_finite_and_centre_in_the_frame(hsrv, clip, query, names):
    before = hsrv.uploads()
    r = hsrv.client.post("/v1/videos", params=query, content=open(clip, "rb").read(),
                         headers={"Content-Type": "video/mp4"})
    body = assert_problem(r, 422)
    assert [e["loc"] for e in body["errors"]] == [["query", n] for n in names]
    for n in names:
        assert n in body["detail"]
    assert hsrv.uploads() == before
    assert not any(n.endswith(".part") for n in hsrv.uploads())


def test_centre_on_the_frame_edge_is_accepted(hsrv, clip):
    r = hsrv.client.post("/v1/videos", params={"center_x": 1279, "center_y": 0, "stages": 1, "size": 48},
                         content=open(clip, "rb").read(), headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    hsrv.client.delete(f"/v1/jobs/{r.json()['id']}")


# -- (9) upload bodies judged by their headers and first bytes -------------------------
def test_declared_length_over_the_limit_is_413_before_the_body(hsrv):
    before = hsrv.uploads()
    big = 10 * 2**30  # 10 GiB declared, 16 bytes sent: the answer cannot wait for the rest
    head = (f"POST /v1/videos HTTP/1.1\r\nHost: x\r\nContent-Type: video/mp4\r\nContent-Length: {big}\r\n\r\n"
            ).encode()
    reply, took = _raw(hsrv, head, b"\x00\x00\x00\x18ftypmp42\x00\x00\x00\x00")
    status, body = _status_and_body(reply)
    assert status == 413 and "upload-too-large" in body["type"], body
    assert took < 5
    assert hsrv.uploads() == before
    # multipart: the same, with room for its boundaries only
    over = LIMIT_MB * 2**20 + 200_000
    head = (f"POST /v1/videos HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=XX\r\n"
            f"Content-Length: {over}\r\n\r\n").encode()
    reply, took = _raw(hsrv, head, b"--XX\r\n")
    assert _status_and_body(reply)[0] == 413 and took < 5
    head = (f"POST /v1/order-spectra HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=XX\r\n"
            f"Content-Length: {big}\r\n\r\n").encode()
    reply, took = _raw(hsrv, head, b"--XX\r\n")
    assert _status_and_body(reply)[0] == 413 and took < 5
    assert hsrv.uploads() == before


def test_non_video_body_is_415_from_its_first_bytes(hsrv):
    before = hsrv.uploads()
    declared = LIMIT_MB * 2**20 - 1000  # under the limit; only the first 64 KiB are sent
    head = (f"POST /v1/videos HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
            f"Content-Length: {declared}\r\n\r\n").encode()
    reply, took = _raw(hsrv, head, b"GIF89a" + os.urandom(65536))
    status, body = _status_and_body(reply)
    assert status == 415 and "unsupported-media" in body["type"], body
    assert took < 5
    assert hsrv.uploads() == before
    # the same inside a multipart body
    part = b'--XX\r\nContent-Disposition: form-data; name="file"; filename="a.mp4"\r\n\r\n' + b"%PDF-1.7" + b"\0" * 60000
    head = (f"POST /v1/videos HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=XX\r\n"
            f"Content-Length: {declared}\r\n\r\n").encode()
    reply, took = _raw(hsrv, head, part)
    assert _status_and_body(reply)[0] == 415 and took < 5
    assert hsrv.uploads() == before


@pytest.mark.parametrize("body", [b"\xff", b"\x00\x00", b"GIF89a" * 2])
@pytest.mark.parametrize("path", ["/v1/videos", "/v1/videos/preview"])
def test_body_shorter_than_a_container_head_is_415(hsrv, body, path):
    before = hsrv.uploads()
    assert_problem(hsrv.client.post(path, content=body, headers={"Content-Type": "application/octet-stream"}), 415)
    assert hsrv.uploads() == before


@pytest.mark.parametrize("ctype", ["text/plain", "text/plain; charset=utf-8", "image/png", "application/json"])
def test_declared_non_video_type_is_415(hsrv, clip, ctype):
    before = hsrv.uploads()
    body = assert_problem(hsrv.client.post("/v1/videos", content=open(clip, "rb").read(),
                                           headers={"Content-Type": ctype}), 415)
    assert ctype.split(";")[0] in body["detail"]
    assert hsrv.uploads() == before


@pytest.mark.parametrize("ctype", ["video/mp4", "application/octet-stream", "video/quicktime", None])
def test_video_types_are_accepted(hsrv, clip, ctype):
    headers = {"Content-Type": ctype} if ctype else {}
    r = hsrv.client.post("/v1/videos", params={"stages": 1}, content=open(clip, "rb").read(), headers=headers)
    if ctype is None:  # httpx sends none for raw bytes
        assert "content-type" not in r.request.headers
    assert r.status_code == 202, r.text
    hsrv.client.delete(f"/v1/jobs/{r.json()['id']}")


def test_multipart_without_its_closing_boundary_is_400(hsrv, clip):
    data = open(clip, "rb").read()
    before = hsrv.uploads()
    body = (b'--XX\r\nContent-Disposition: form-data; name="file"; filename="a.mp4"\r\n'
            b"Content-Type: video/mp4\r\n\r\n" + data)  # no "\r\n--XX--"
    r = hsrv.client.post("/v1/videos", content=body, headers={"Content-Type": "multipart/form-data; boundary=XX"})
    problem = assert_problem(r, 400)
    assert "closing boundary" in problem["detail"]
    assert hsrv.uploads() == before
    # the order route too
    body = (b'--XX\r\nContent-Disposition: form-data; name="params"\r\n\r\n{"fs": 100, "speed": '
            b'{"t_s": [0, 1], "rev_per_s": [1, 1]}}\r\n--XX\r\nContent-Disposition: form-data; name="signal"; '
            b'filename="a.csv"\r\n\r\n1\n2\n3\n')
    r = hsrv.client.post("/v1/order-spectra", content=body,
                         headers={"Content-Type": "multipart/form-data; boundary=XX"})
    assert_problem(r, 400)
    assert hsrv.uploads() == before
    # with it, the same upload is fine
    r = hsrv.client.post("/v1/videos", params={"stages": 1}, content=b'--XX\r\nContent-Disposition: form-data; '
                         b'name="file"; filename="a.mp4"\r\n\r\n' + data + b"\r\n--XX--\r\n",
                         headers={"Content-Type": "multipart/form-data; boundary=XX"})
    assert r.status_code == 202, r.text
    hsrv.client.delete(f"/v1/jobs/{r.json()['id']}")


def test_server_still_serves_after_refused_bodies(hsrv):
    assert hsrv.client.get("/readyz").status_code == 200


# -- (1) the order analysis' memory budget ------------------------------------------------
def _csv(x) -> bytes:
    return "\n".join(";".join(f"{v:.6g}" for v in np.atleast_1d(row)) for row in x).encode()


def _signal(seconds: float = 4.0, fs: float = 2000.0, rev_per_s: float = 10.0, tacho: bool = False) -> bytes:
    t = np.arange(int(seconds * fs)) / fs
    x = np.sin(2 * np.pi * 3 * rev_per_s * t)
    if not tacho:
        return _csv(x)
    pulse = (np.sin(2 * np.pi * rev_per_s * t) > 0.95).astype(float)
    return _csv(np.c_[x, pulse])


def test_memory_estimate_of_the_engine():
    from engine.orders.analysis import analysis_memory, check_analysis_memory, estimate_analysis_bytes
    from engine.errors import BadParameter
    from engine.orders.models import OrderParams

    sizes = {"n_samples": 8000, "fs_hz": 2000.0, "revolutions": 40.0, "max_rev_per_s": 10.0}
    small = estimate_analysis_bytes(OrderParams(), **sizes)
    big = estimate_analysis_bytes(OrderParams(samples_per_rev=100000), **sizes)
    assert 0 < small < 64 * 2**20 < big
    terms = analysis_memory(OrderParams(samples_per_rev=100000), **sizes)
    assert max(terms, key=terms.get) == "samples_per_rev" and sum(terms.values()) == big
    assert check_analysis_memory(OrderParams(), 64 * 2**20, **sizes) == small
    with pytest.raises(BadParameter) as ei:
        check_analysis_memory(OrderParams(samples_per_rev=100000), 64 * 2**20, **sizes)
    assert ei.value.param == "samples_per_rev" and "samples_per_rev" in str(ei.value)
    m = OrderParams(map=True, map_resolution=0.001, map_bins=2000, max_order=100)
    with pytest.raises(BadParameter) as ei:
        check_analysis_memory(m, 64 * 2**20, **{**sizes, "revolutions": 5000.0})
    assert ei.value.param == "map_resolution"
    # twice the revolutions, (about) twice the memory: it scales with what it is made of
    a = analysis_memory(OrderParams(samples_per_rev=4096), **sizes)["samples_per_rev"]
    b = analysis_memory(OrderParams(samples_per_rev=4096), **{**sizes, "revolutions": 80.0})["samples_per_rev"]
    assert 1.8 < b / a < 2.2


def test_over_budget_analysis_is_422_at_submission_naming_the_parameter(hsrv):
    params = {"fs": 2000, "max_order": 5, "samples_per_rev": 100000,
              "speed": {"t_s": [0, 4], "rev_per_s": [10, 10]}}
    before = hsrv.uploads()
    r = hsrv.client.post("/v1/order-spectra", files={"signal": ("a.csv", _signal()),
                                                     "params": (None, json.dumps(params))})
    body = assert_problem(r, 422)
    assert body["errors"][0]["loc"] == ["body", "params", "samples_per_rev"], body
    assert "samples_per_rev" in body["detail"] and f"{BUDGET_MB} MiB" in body["detail"]
    assert hsrv.uploads() == before
    params["samples_per_rev"] = 256  # within the budget: accepted and analysed
    r = hsrv.client.post("/v1/order-spectra", files={"signal": ("a.csv", _signal()),
                                                     "params": (None, json.dumps(params))})
    assert r.status_code == 202, r.text
    assert wait_job(hsrv, r.json()["id"])["status"] == "succeeded"


def test_over_budget_tacho_analysis_fails_the_job_naming_the_parameter(hsrv):
    # a tacho's speed is known only when the job reads the signal: the job checks before it allocates
    params = {"fs": 2000, "max_order": 5, "samples_per_rev": 100000, "speed": {"tacho_column": 1}}
    r = hsrv.client.post("/v1/order-spectra", files={"signal": ("a.csv", _signal(tacho=True)),
                                                     "params": (None, json.dumps(params))})
    assert r.status_code == 202, r.text
    done = wait_job(hsrv, r.json()["id"])
    assert done["status"] == "failed", done
    assert done["error"]["status"] == 422 and "samples_per_rev" in done["error"]["detail"], done["error"]


def test_cli_orders_over_budget_is_one_line_exit_2(tmp_path):
    sig = tmp_path / "a.csv"
    sig.write_bytes(_signal())
    rpm = tmp_path / "rpm.csv"
    rpm.write_text("0,600\n4,600\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("ORDERTRACK_")}
    env.update(PYTHONPATH=ROOT, MPLBACKEND="Agg")
    base = [sys.executable, "-m", "service.cli", "orders", str(sig), "--fs", "2000", "--rpm", str(rpm),
            "--max-order", "5", "--out", str(tmp_path / "s.json")]
    r = subprocess.run(base + ["--samples-per-rev", "100000", "--max-analysis-mb", "16"], capture_output=True,
                       text=True, env=env, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ordertrack: error:") and "samples_per_rev" in lines[0], r.stderr
    assert not (tmp_path / "s.json").exists()
    r = subprocess.run(base + ["--samples-per-rev", "100000"], capture_output=True, text=True, cwd=ROOT, timeout=120,
                       env={**env, "ORDERTRACK_MAX_ANALYSIS_MB": "16"})
    assert r.returncode == 2 and "samples_per_rev" in r.stderr
    r = subprocess.run(base, capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
