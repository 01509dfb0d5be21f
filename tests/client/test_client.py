"""The Python client (service/client/_client.py) against a real ``ordertrack serve`` on
a loopback port (API key set, small upload limit), plus a scripted stdlib HTTP
server on loopback for retries, Retry-After and the order-spectra request."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from service import client as oc
from tests.server import ROOT, Server, runup_clip

KEY = "client-test-key"


@pytest.fixture(scope="module")
def small_clip(tmp_path_factory):
    from engine.synth.video import preset, render_video

    path = str(tmp_path_factory.mktemp("client_clips") / "small.mp4")
    render_video(path, preset("phone", width=640, height=360, seconds=2.0, profile="runup", seed=1))
    return path


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("client_svc") / "data"), "--max-upload-mb", "0.5",
                 env={"ORDERTRACK_API_KEY": KEY})
    yield srv
    srv.stop()


@pytest.fixture
def client(api):
    with oc.Client(api.url, api_key=KEY, timeout=30, retries=2, backoff=0.05) as c:
        yield c


def _same_ias(a, b):
    assert len(a.ias.rev_per_s) == len(b.ias.rev_per_s) > 0
    for x, y in zip(a.ias.rev_per_s, b.ias.rev_per_s):
        assert (x is None) == (y is None)
        if x is not None:
            assert abs(x - y) <= 1e-9
    assert a.meta.roi == b.meta.roi


def test_submit_wait_result_matches_engine(client, small_clip, tmp_path):
    from engine.tacho.models import TrackParams, TrackResult
    from engine.tacho.pipeline import track_video

    job = client.submit_video(small_clip, seed=1, stages=3, profile="fast")
    assert job.last_status.status in ("queued", "running") and job.last_status.kind == "video"
    assert job.last_status.input["bytes"] == os.path.getsize(small_clip)
    assert job.last_status.input["filename"] == "small.mp4"
    expected = track_video(small_clip, TrackParams(seed=1, stages=3, profile="fast"), workers=1)

    calls = []
    assert job.wait(timeout=60, on_progress=lambda d, t: calls.append((d, t))) is job
    assert calls, "on_progress was never called"
    assert all(a[0] <= b[0] for a, b in zip(calls, calls[1:]))
    assert calls[-1][0] == calls[-1][1] > 0
    assert job.last_status.succeeded

    result = job.result()
    assert isinstance(result, TrackResult)
    _same_ias(result, expected)

    t, v = oc.ias_arrays(result)
    assert t.dtype == v.dtype == np.float64 and t.shape == v.shape == (len(result.ias.t_s),)
    te, ve = oc.ias_arrays(expected)
    np.testing.assert_allclose(v, ve, atol=1e-9, rtol=0, equal_nan=True)
    arr = oc.track_arrays(result)
    assert arr.frame_t_s.shape == arr.angle_rad.shape == (result.meta.n_frames,)
    assert arr.valid.dtype == bool

    png = job.plot(tmp_path / "ias.png")
    assert open(png, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    table = open(job.speed_csv(tmp_path / "speed.csv")).read().splitlines()
    assert table[0].startswith("t_s,rev_per_s,rpm,valid,") and len(table) == 1 + len(result.ias.t_s)
    assert [r.split(",")[3] for r in table[1:]] == ["1" if ok else "0" for ok in result.ias.valid]
    assert not os.path.exists(str(tmp_path / "ias.png") + ".part")

    again = client.job(job.id)  # a handle by id knows nothing until asked
    _same_ias(again.result(), expected)
    assert again.status().succeeded
    assert job.id in [j.id for j in client.jobs(status="succeeded")]
    assert all(j.last_status.status == "succeeded" for j in client.jobs(status="succeeded", limit=1))


class _ReadRecorder:
    """A binary file object that records every read size."""

    def __init__(self, path):
        self.fh = open(path, "rb")
        self.name = path
        self.reads = []

    def read(self, n=-1):
        self.reads.append(n)
        return self.fh.read(n)

    def tell(self):
        return self.fh.tell()

    def seek(self, *a):
        return self.fh.seek(*a)

    def fileno(self):
        return self.fh.fileno()

    def close(self):
        self.fh.close()


def test_file_object_streamed_and_events(client, small_clip):
    from engine.tacho.models import TrackParams
    from engine.tacho.pipeline import track_video

    rec = _ReadRecorder(small_clip)
    sent = []
    job = client.submit_video(rec, stages=1, seed=4, on_upload=lambda s, t: sent.append((s, t)))
    rec.close()
    assert rec.reads and all(n is not None and 0 < n <= oc.CHUNK for n in rec.reads), rec.reads
    assert sent[-1] == (os.path.getsize(small_clip), os.path.getsize(small_clip))
    calls = []
    job.wait(timeout=60, on_progress=lambda d, t: calls.append((d, t)), events=True)
    assert calls[-1][0] == calls[-1][1] > 0
    _same_ias(job.result(), track_video(small_clip, TrackParams(stages=1, seed=4), workers=1))


def test_upload_from_bytes_custom_name_and_overlay(client, small_clip, tmp_path):
    job = client.submit_video(open(small_clip, "rb").read(), stages=1, filename="../évil name.mp4", overlay=True)
    assert job.last_status.input["filename"] == "évil name.mp4"
    job.wait(timeout=60, poll_interval=0.1)
    path = job.overlay(tmp_path / "overlay.mp4")
    from engine.tacho.video import probe

    assert probe(path).n_frames == job.last_status.total
    with pytest.raises(oc.NotFound):  # not asked for
        client.submit_video(small_clip, stages=1).wait(timeout=60).overlay(tmp_path / "none.mp4")
    assert not os.path.exists(tmp_path / "none.mp4")


def test_unauthorized(api):
    for key in ("", "wrong"):  # "": no key even when $ORDERTRACK_API_KEY is set
        with oc.Client(api.url, api_key=key) as c:
            with pytest.raises(oc.Unauthorized) as ei:
                c.jobs()
            e = ei.value
            assert e.status == 401 and e.title == "Unauthorized" and "Bearer" in e.detail
            assert isinstance(e, oc.ApiError) and isinstance(e, oc.OrdertrackError)
            assert c.health() == {"status": "ok"}  # not under /v1


def test_not_found(client):
    with pytest.raises(oc.NotFound) as ei:
        client.job("00000000-0000-4000-8000-000000000000").status()
    assert ei.value.status == 404 and ei.value.title == "Job not found"
    assert ei.value.instance == "/v1/jobs/00000000-0000-4000-8000-000000000000"
    with pytest.raises(oc.NotFound):
        client.job("not-a-uuid").result()


def test_conflict_cancel_and_queue(client, small_clip):
    slow = client.submit_video(small_clip, profile="paper", seed=5)   # ~10 s on one worker
    queued = client.submit_video(small_clip, stages=1, seed=6)        # waits behind it
    try:
        assert queued.status().status == "queued"
        with pytest.raises(oc.Conflict) as ei:
            queued.result()
        assert ei.value.status == 409 and ei.value.title and ei.value.detail
        with pytest.raises(oc.Conflict) as ei:  # speed from a video job that has not finished
            client.order_spectrum(np.zeros(1000), fs=1000.0, speed=queued)
        assert "not finished" in ei.value.title
        with pytest.raises(oc.WaitTimeout) as wt:
            queued.wait(timeout=0.3)
        assert isinstance(wt.value, TimeoutError) and wt.value.job.status == "queued"
        assert queued.cancel().status == "cancelled"
        with pytest.raises(oc.JobCancelled):
            queued.wait(timeout=10)
        with pytest.raises(oc.Conflict):  # cancelled: no result
            queued.result()
        assert queued.cancel().status == "cancelled"  # a finished job is left alone, not deleted
    finally:
        slow.cancel()
    try:
        slow.wait(timeout=60)
    except oc.JobCancelled as exc:
        assert exc.job.status == "cancelled"
    queued.delete()
    with pytest.raises(oc.NotFound):
        queued.status()


def test_failed_job(client, api, tmp_path):
    import cv2

    path = str(tmp_path / "gray.mp4")
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), 30, (320, 240))
    w.write(np.full((240, 320, 3), 128, np.uint8))  # one frame: no rotation centre can be found
    w.release()
    job = client.submit_video(path)
    with pytest.raises(oc.JobFailed) as ei:
        job.wait(timeout=60)
    e = ei.value
    assert e.job.status == "failed" and e.title == "Input cannot be processed"
    assert e.detail.startswith("gray.mp4: ")  # the client's file name ...
    assert path not in e.detail and api.data_dir not in e.detail  # ... never a path, the client's or the server's
    assert e.detail.endswith("; give center_x and center_y")  # the API's parameters, not the CLI's --center


def test_unusable_video_is_a_succeeded_job_with_its_verdict(client, tmp_path):
    from engine.synth.video import preset, render_video
    from engine.tacho.models import Quality, TrackResult

    path = str(tmp_path / "hub.mp4")  # a round hub: it turns, but there is no hexagonal screw head to track
    render_video(path, preset("phone", width=640, height=360, seconds=2, scene="round_hub"))
    job = client.submit_video(path, method="hex")
    assert job.last_status.quality is None  # not known before the job has run
    assert job.wait(timeout=120) is job  # succeeded: no exception for an unusable video ...
    final = job.last_status
    assert final.succeeded and isinstance(final.quality, Quality)  # ... but the status says so
    assert final.quality.verdict == "unusable" and final.quality.reasons
    st = job.status()
    assert st.quality == final.quality
    assert isinstance(job.result(), TrackResult) and job.result().meta.quality == st.quality
    listed = {j.id: j for j in client.jobs(kind="video")}
    assert listed[job.id].last_status.quality == st.quality
    assert job.wait(events=True).last_status.quality == st.quality  # the SSE final event carries it too


def test_a_rotor_by_polar_states_its_alias_and_a_speed_range_settles_it(client, tmp_path):
    """method/rpm_min/rpm_max as keyword arguments; the ambiguity and the settled speed in the results."""
    from engine.synth.appearance import Appearance
    from engine.synth.video import preset, render_video

    path = str(tmp_path / "rotor4.mp4")  # 4 blades at 60 deg/frame, no hub wobble: nothing settles the alias
    render_video(path, preset("phone", width=1280, height=720, seconds=3.0, profile="steady", max_rev_per_s=5.0,
                              seed=1, scene="round_hub", appearance=Appearance(n_blades=4), wobble_px=0.0))
    free = client.submit_video(path, method="polar").wait(timeout=120)
    res = free.result()
    assert free.last_status.quality.verdict == "degraded" and res.meta.method == "polar"
    assert res.meta.ambiguity["symmetry"] == 4 and not any(res.ias.valid)
    assert min(abs(c - 300.0) for c in res.meta.ambiguity["candidates_rpm"]) < 0.02 * 300.0
    hinted = client.submit_video(path, method="polar", rpm_min=250, rpm_max=350).wait(timeout=120)
    arr = oc.track_arrays(hinted.result())
    assert hinted.result().meta.ambiguity is None and arr.valid.mean() > 0.5
    assert abs(np.median(arr.rpm[arr.valid]) - 300.0) < 0.02 * 300.0


def test_payload_too_large(client, api, tmp_path):
    big = tmp_path / "big.mp4"
    big.write_bytes(b"\x00\x00\x00\x18ftypmp42" + os.urandom(700_000))  # over 0.5 MiB
    before = api.uploads()
    with pytest.raises(oc.PayloadTooLarge) as ei:
        client.submit_video(big)
    assert ei.value.status == 413 and ei.value.title == "Upload too large" and "limit" in ei.value.detail
    assert api.uploads() == before


def test_unsupported_media(client, tmp_path):
    txt = tmp_path / "notes.mp4"
    txt.write_text("not a video\n" * 100)
    with pytest.raises(oc.UnsupportedMediaType) as ei:
        client.submit_video(txt)
    assert ei.value.status == 415 and ei.value.detail


def test_validation(client, small_clip):
    with pytest.raises(oc.ValidationFailed) as ei:
        client.submit_video(small_clip, stages=7)
    e = ei.value
    assert e.status == 422 and e.errors and e.errors[0]["loc"][-1] == "stages"
    with pytest.raises(oc.ValidationFailed) as ei:
        client.submit_video(small_clip, bogus=1)
    assert ei.value.errors[0]["loc"] == ["query", "bogus"]
    with pytest.raises(oc.ValidationFailed):
        client.jobs(status="bogus")


# -- order spectra on the real server --------------------------------------------
def test_order_spectrum_with_profile_and_video_speed(client, tmp_path_factory):
    from engine.orders.models import OrderSpectrumResult

    fs, speed = 4000.0, 10.0  # a constant 10 rev/s shaft, order 3 and order 7.5 components
    t = np.arange(int(4 * fs)) / fs
    x = np.sin(2 * np.pi * 3 * speed * t) + 0.3 * np.sin(2 * np.pi * 7.5 * speed * t)
    job = client.order_spectrum(np.column_stack([x, np.zeros_like(x)]), fs=fs, column=0,
                                speed=([0.0, 4.0], [speed, speed]), max_order=10, window="hann",
                                amplitude="peak")
    assert job.last_status.kind == "orders"
    job.wait(timeout=60, poll_interval=0.2)
    res = job.result()
    assert isinstance(res, OrderSpectrumResult) and res.speed_source == "profile"
    sp = oc.spectrum_arrays(res)
    assert sp.orders.shape == sp.amplitude.shape and sp.map_orders is None
    at = lambda o: sp.amplitude[np.argmin(np.abs(sp.orders - o))]  # noqa: E731
    assert abs(at(3) - 1.0) < 0.05 and abs(at(7.5) - 0.3) < 0.03  # peak amplitudes of the two sines
    far = (np.abs(sp.orders - 3) > 0.3) & (np.abs(sp.orders - 7.5) > 0.3)
    assert sp.amplitude[far].max() < 0.05
    with pytest.raises(oc.ValidationFailed) as ei:  # the signal has 2 columns
        client.order_spectrum(np.column_stack([x, x]), fs=fs, column=5, speed=([0.0, 4.0], [speed, speed]))
    assert ei.value.errors[0]["loc"][-1] == "column"

    # a clip whose speed the engine confirms (a 2.5 s run-up from standstill it cannot confirm to 2 %:
    # the low-pass rounds all of it off)
    from engine.synth.video import preset, render_video

    steady = str(tmp_path_factory.mktemp("steady") / "steady.mp4")
    render_video(steady, preset("phone", width=1280, height=720, seconds=3.0, profile="steady", seed=1))
    video = client.submit_video(steady, seed=1, readout_s=0.02).wait(timeout=120)
    assert video.last_status.quality.verdict != "unusable"
    tv, _ = oc.ias_arrays(video.result())
    acc = np.random.default_rng(0).normal(size=int((tv[-1] + 0.5) * 2000))
    orders = client.order_spectrum(acc, fs=2000.0, speed=video, max_order=5)  # speed = the video's IAS
    orders.wait(timeout=60)
    assert client.job(orders.id).result().speed_source == "ias"
    with pytest.raises(oc.NotFound):
        client.order_spectrum(acc, fs=2000.0, speed="00000000-0000-4000-8000-000000000000")


# -- the async client: the same operations, driven by asyncio ----------------------
def test_async_client(api, small_clip, tmp_path):
    import asyncio

    from engine.tacho.models import TrackResult
    from engine.orders.models import OrderSpectrumResult

    async def main():
        async with oc.AsyncClient(api.url, api_key=KEY, backoff=0.05) as c:
            assert await c.health() == {"status": "ok"} and await c.ready()
            fh = open(small_clip, "rb")
            a, b = await asyncio.gather(c.submit_video(small_clip, stages=1, seed=8),
                                        c.submit_video(fh, stages=1, seed=8))
            fh.close()
            calls = []
            assert await a.wait(timeout=60, on_progress=lambda d, t: calls.append((d, t)), events=True) is a
            await b.wait(timeout=60, poll_interval=0.1)
            ra, rb = await asyncio.gather(a.result(), b.result())
            png = await a.plot(tmp_path / "a.png")
            listed = [j.id for j in await c.jobs(kind="video")]
            with pytest.raises(oc.NotFound):
                await c.job("00000000-0000-4000-8000-000000000000").status()
            with pytest.raises(oc.ValidationFailed):
                await c.submit_video(small_clip, stages=9)
            t = np.arange(8000) / 2000.0
            o = await c.order_spectrum(np.sin(2 * np.pi * 20 * t), fs=2000.0, speed=([0.0, 4.0], [10.0, 10.0]))
            ro = await (await o.wait(timeout=60)).result()
        async with oc.AsyncClient(api.url, api_key="") as anon:
            with pytest.raises(oc.Unauthorized):
                await anon.jobs()
        return ra, rb, calls, png, listed, ro, (a.id, b.id)

    ra, rb, calls, png, listed, ro, ids = asyncio.run(main())
    assert isinstance(ra, TrackResult) and isinstance(ro, OrderSpectrumResult)
    _same_ias(ra, rb)
    assert calls[-1][0] == calls[-1][1] == ra.meta.n_frames
    assert open(png, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    assert set(ids) <= set(listed)
    o, amp = np.asarray(ro.orders), np.asarray(ro.amplitude)
    assert abs(o[np.argmax(amp)] - 2.0) < 0.05  # 20 Hz at 10 rev/s


# -- transport: timeouts, retries, scripted answers ---------------------------
def test_request_timeout_on_silent_server():
    with socket.socket() as s:  # accepts TCP connections (kernel backlog) and never answers
        s.bind(("127.0.0.1", 0))
        s.listen(16)
        url = f"http://127.0.0.1:{s.getsockname()[1]}"
        with oc.Client(url, timeout=0.3, retries=1, backoff=0.01) as c:
            t0 = time.monotonic()
            with pytest.raises(oc.RequestTimeout) as ei:
                c.health()
            assert isinstance(ei.value, TimeoutError)
            assert 0.5 < time.monotonic() - t0 < 5  # two attempts of 0.3 s


def test_connection_refused_after_retries():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens
    sleeps = []
    with oc.Client(f"http://127.0.0.1:{port}", retries=3, backoff=0.01) as c:
        c._sleep = sleeps.append
        with pytest.raises(oc.ConnectionFailed):
            c.jobs()
    assert len(sleeps) == 3 and sleeps[1] > sleeps[0] / 2  # backed off between attempts


class Scripted:
    """A loopback HTTP server answering from a script: {(method, path): [(status, headers, body), ...]}."""

    def __init__(self, script):
        self.script = {k: list(v) for k, v in script.items()}
        self.requests = []
        outer = self

        class H(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def _any(self):
                if self.headers.get("transfer-encoding", "").lower() == "chunked":
                    body = b""
                    while True:
                        size = int(self.rfile.readline().split(b";")[0], 16)
                        body += self.rfile.read(size)
                        self.rfile.readline()
                        if size == 0:
                            break
                else:
                    n = int(self.headers.get("content-length") or 0)
                    body = self.rfile.read(n) if n else b""
                path = self.path.split("?")[0]
                outer.requests.append((self.command, self.path, dict(self.headers), body))
                answers = outer.script.get((self.command, path)) or [(404, {}, {"title": "Not Found",
                                                                                "status": 404, "detail": "x"})]
                status, headers, payload = answers.pop(0) if len(answers) > 1 else answers[0]
                data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
                self.send_response(status)
                ctype = "application/problem+json" if status >= 400 else "application/json"
                self.send_header("Content-Type", headers.pop("Content-Type", ctype))
                for k, v in headers.items():
                    self.send_header(k, v)
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            do_GET = do_POST = do_DELETE = _any

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


def _status(job_id, status, done=0, total=10, error=None):
    return {"id": job_id, "kind": "video", "status": status, "progress": {"done": done, "total": total},
            "created_at": "t", "params": {}, "input": {}, "error": error}


JID = "11111111-1111-4111-8111-111111111111"


def test_retries_follow_retry_after_and_post_is_sent_once():
    busy = {"title": "Service Unavailable", "status": 503, "detail": "busy"}
    full = {"title": "Queue full", "status": 429, "detail": "too many queued jobs"}
    srv = Scripted({
        ("GET", f"/v1/jobs/{JID}"): [(503, {"Retry-After": "0"}, busy), (429, {"Retry-After": "1"}, full),
                                     (200, {}, _status(JID, "running"))],
        ("POST", "/v1/videos"): [(429, {"Retry-After": "7"}, full)],
        ("GET", "/v1/jobs"): [(502, {"Content-Type": "text/html"}, b"<html>bad gateway</html>")],
    })
    try:
        sleeps = []
        with oc.Client(srv.url, retries=3, backoff=0.01) as c:
            c._sleep = sleeps.append
            st = c.job(JID).status()
            assert st.status == "running"
            assert len(sleeps) == 2 and sleeps[1] >= 1.0  # the second wait honoured Retry-After: 1
            with pytest.raises(oc.TooManyRequests) as ei:
                c.submit_video(b"\x00" * 100)
            assert ei.value.retry_after == 7 and ei.value.detail == "too many queued jobs"
            assert [r[0] for r in srv.requests].count("POST") == 1
            with pytest.raises(oc.ServerError) as ei:  # not problem+json: status phrase and body text
                c.jobs()
            assert ei.value.status == 502 and ei.value.title == "Bad Gateway" and "bad gateway" in ei.value.detail
    finally:
        srv.close()


def test_wait_follows_retry_after_and_reports_progress():
    srv = Scripted({("GET", f"/v1/jobs/{JID}"): [
        (200, {"Retry-After": "0.05"}, _status(JID, "queued")),
        (200, {"Retry-After": "0.05"}, _status(JID, "running", 3)),
        (200, {"Retry-After": "0.05"}, _status(JID, "running", 3)),
        (200, {}, _status(JID, "succeeded", 10)),
    ]})
    try:
        calls = []
        with oc.Client(srv.url) as c:
            t0 = time.monotonic()
            c.job(JID).wait(timeout=10, on_progress=lambda d, t: calls.append((d, t)))
            assert time.monotonic() - t0 < 2  # polled at the hint, not at a fixed 1 s
        assert calls == [(0, 10), (3, 10), (10, 10)]
    finally:
        srv.close()


def test_order_spectrum_request(tmp_path):
    """The multipart request of POST /v1/order-spectra: a JSON ``params`` part first, then ``signal``."""
    from engine.orders.models import OrderParams

    accepted = _status(JID, "queued")
    accepted["kind"] = "orders"
    srv = Scripted({("POST", "/v1/order-spectra"): [(202, {"Location": f"/v1/jobs/{JID}"}, accepted)]})
    try:
        csv = tmp_path / "acc.csv"
        csv.write_text("0.1,1\n0.2,0\n0.3,1\n")
        with oc.Client(srv.url) as c:
            video = c.job("22222222-2222-4222-8222-222222222222")
            cases = [
                (dict(signal=str(csv), fs=1000.0, column=0, speed=video, time_offset_s=0.5, max_order=8),
                 {"fs": 1000.0, "column": 0, "max_order": 8,
                  "speed": {"job_id": video.id, "time_offset_s": 0.5}}),
                (dict(signal=np.arange(6.0), fs=50.0, speed=([0, 1], np.array([2.0, 3.0])), map=True),
                 {"fs": 50.0, "map": True, "speed": {"t_s": [0.0, 1.0], "rev_per_s": [2.0, 3.0]}}),
                (dict(signal=open(csv, "rb"), fs=100.0, speed={"tacho_column": 1, "pulses_per_rev": 2}),
                 {"fs": 100.0, "speed": {"tacho_column": 1, "pulses_per_rev": 2}}),
                (dict(signal=str(csv), fs=100.0, speed="33333333-3333-4333-8333-333333333333"),
                 {"fs": 100.0, "speed": {"job_id": "33333333-3333-4333-8333-333333333333"}}),
            ]
            for kwargs, want in cases:
                job = c.order_spectrum(**kwargs)
                assert job.id == JID and job.last_status.kind == "orders"
                _, _, headers, body = srv.requests[-1]
                assert int(headers["Content-Length"]) == len(body)  # lengths known: not chunked
                parts = _multipart(headers["Content-Type"], body)
                assert [p[0] for p in parts] == ["params", "signal"]
                params = json.loads(parts[0][2])
                assert params == want
                OrderParams.model_validate(params)  # what the server validates it with
                if isinstance(kwargs["signal"], np.ndarray):
                    import io

                    assert parts[1][1] == "signal.npy"
                    np.testing.assert_array_equal(np.load(io.BytesIO(parts[1][2])), kwargs["signal"])
                else:
                    assert parts[1][1] == "acc.csv" and parts[1][2] == csv.read_bytes()
        with pytest.raises(ValueError):
            oc.speed_spec(([0, 1, 2], [1, 2]))
    finally:
        srv.close()


def _multipart(ctype: str, body: bytes) -> list[tuple[str, str | None, bytes]]:
    boundary = ctype.split("boundary=")[1].strip('"').encode()
    out = []
    for chunk in body.split(b"--" + boundary)[1:]:
        if chunk.startswith(b"--"):
            break
        head, _, data = chunk[2:].partition(b"\r\n\r\n")
        disp = [h for h in head.decode().split("\r\n") if h.lower().startswith("content-disposition")][0]
        name = disp.split('name="')[1].split('"')[0]
        fn = disp.split('filename="')[1].split('"')[0] if 'filename="' in disp else None
        out.append((name, fn, data[:-2]))
    return out


def test_client_imports_no_server_code():
    code = ("import sys, service.client; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('fastapi', 'starlette', 'uvicorn') "
            "or m in ('service.api.app', 'service.runner', 'service.store', 'service.settings', 'service.api.schemas')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, "PYTHONPATH": ROOT},
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
