"""Limits on a real server: max queued jobs (429 + Retry-After), a stalled
upload (408) versus a slow one that keeps sending (accepted)."""

from __future__ import annotations

import socket
import time

import pytest

from tests.server import Server, assert_problem, runup_clip, wait_job


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return runup_clip(tmp_path_factory)


@pytest.fixture(scope="module")
def lsrv(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("svc_limits") / "data"), "--max-queued", "1",
                 "--upload-idle-timeout-s", "1")
    yield srv
    srv.stop()


def _cancel(srv, job_id):
    srv.client.delete(f"/v1/jobs/{job_id}")
    wait_job(srv, job_id)


def test_queue_full_is_429_with_retry_after(lsrv, clip):
    data = open(clip, "rb").read()
    running = lsrv.client.post("/v1/videos", params={"seed": 5}, content=data).json()
    deadline = time.monotonic() + 60
    while lsrv.client.get(f"/v1/jobs/{running['id']}").json()["status"] == "queued":
        assert time.monotonic() < deadline
        time.sleep(0.05)
    queued = lsrv.client.post("/v1/videos", params={"seed": 6}, content=data)
    assert queued.status_code == 202, queued.text
    before = lsrv.uploads()
    r = lsrv.client.post("/v1/videos", content=data)
    body = assert_problem(r, 429)
    assert int(r.headers["retry-after"]) > 0 and "queue-full" in body["type"]
    r = lsrv.client.post("/v1/order-spectra", files={"signal": ("a.csv", b"1\n2\n"), "params": (None, "{}")})
    assert_problem(r, 429)
    assert int(r.headers["retry-after"]) > 0
    assert lsrv.uploads() == before
    _cancel(lsrv, queued.json()["id"])
    _cancel(lsrv, running["id"])
    r = lsrv.client.post("/v1/videos", params={"stages": 1}, content=data)  # room again
    assert r.status_code == 202, r.text
    _cancel(lsrv, r.json()["id"])


def test_stalled_upload_is_408_and_leaves_nothing(lsrv):
    before = lsrv.uploads()
    with socket.create_connection(("127.0.0.1", lsrv.port), timeout=10) as s:
        s.sendall(b"POST /v1/videos HTTP/1.1\r\nHost: x\r\nContent-Type: video/mp4\r\n"
                  b"Transfer-Encoding: chunked\r\n\r\n10\r\n\x00\x00\x00\x18ftypmp42\x00\x00\x00\x00\r\n")
        t0 = time.monotonic()
        reply = s.recv(65536)
        waited = time.monotonic() - t0
    assert reply.startswith(b"HTTP/1.1 408"), reply[:200]
    assert b"application/problem+json" in reply
    assert 0.8 < waited < 8
    assert lsrv.uploads() == before


def test_slow_upload_that_keeps_sending_is_not_cut_off(lsrv, clip):
    data = open(clip, "rb").read()
    pieces = 6
    step = -(-len(data) // pieces)

    def trickle():
        for i in range(pieces):
            yield data[i * step:(i + 1) * step]
            time.sleep(0.45)  # each gap under the 1 s idle timeout; the upload lasts ~2.7 s

    t0 = time.monotonic()
    r = lsrv.client.post("/v1/videos", params={"stages": 1}, content=trickle(), headers={"Content-Type": "video/mp4"})
    assert time.monotonic() - t0 > 2.0
    assert r.status_code == 202, r.text
    assert r.json()["input"]["bytes"] == len(data)
    _cancel(lsrv, r.json()["id"])
