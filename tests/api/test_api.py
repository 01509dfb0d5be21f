"""The REST service end to end: a real uvicorn server on a loopback port,
a real SQLite file, real rendered videos."""

from __future__ import annotations

import os
import time

import pytest

from tests.server import Server, assert_problem, runup_clip, runup_expected, wait_job


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return runup_clip(tmp_path_factory)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("svc") / "data"), "--max-upload-mb", "1")
    yield srv
    srv.stop()


def test_round_trip_matches_engine(server, clip, tmp_path_factory):
    from engine.tacho.models import TrackResult

    data = open(clip, "rb").read()
    r = server.client.post("/v1/videos", params={"seed": 1}, content=data,
                           headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/v1/jobs/{job['id']}"
    assert job["status"] in ("queued", "running") and job["kind"] == "video"
    assert job["input"]["bytes"] == len(data)
    import hashlib

    assert job["input"]["sha256"] == hashlib.sha256(data).hexdigest()
    assert job["params"]["seed"] == 1

    early = server.client.get(f"/v1/jobs/{job['id']}/result")
    if early.status_code != 200:  # the job may already be done on a fast machine
        assert_problem(early, 409)

    expected = runup_expected(tmp_path_factory)  # meanwhile, in this process

    done = wait_job(server, job["id"])
    assert done["status"] == "succeeded", done
    assert done["progress"]["done"] == done["progress"]["total"] > 0
    assert done["started_at"] and done["finished_at"]

    r = server.client.get(f"/v1/jobs/{job['id']}/result")
    assert r.status_code == 200 and r.headers["content-type"].startswith("application/json")
    result = TrackResult.model_validate(r.json())
    assert len(result.ias.rev_per_s) == len(expected.ias.rev_per_s)
    for a, b in zip(result.ias.rev_per_s, expected.ias.rev_per_s):
        assert (a is None) == (b is None)
        if a is not None:
            assert abs(a - b) <= 1e-9
    assert result.meta.roi == expected.meta.roi

    # the same samples as a table
    import csv
    import io

    r = server.client.get(f"/v1/jobs/{job['id']}/result.csv")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert rows[0][:4] == ["t_s", "rev_per_s", "rpm", "valid"] and len(rows) == 1 + len(result.ias.t_s)
    for row, t, v, ok in zip(rows[1:], result.ias.t_s, result.ias.rev_per_s, result.ias.valid):
        assert abs(float(row[0]) - t) <= 1e-9 * max(1.0, abs(t)) and row[3] == ("1" if ok else "0")
        assert (row[1] == "") == (v is None) and (v is None or abs(float(row[1]) - v) <= 1e-9 * max(1.0, abs(v)))

    r = server.client.get(f"/v1/jobs/{job['id']}/plot.png")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    assert r.content.startswith(b"\x89PNG\r\n\x1a\n")

    listed = server.client.get("/v1/jobs", params={"status": "succeeded", "kind": "video"}).json()
    assert job["id"] in [j["id"] for j in listed["jobs"]]


def test_multipart_upload_with_path_like_name(server, clip):
    before = server.uploads()
    with open(clip, "rb") as fh:
        r = server.client.post("/v1/videos", params={"stages": 1},
                               files={"file": ("../../etc/passwd.mp4", fh, "video/mp4")})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["input"]["filename"] == "passwd.mp4"
    assert job["input"]["bytes"] == os.path.getsize(clip)
    new = server.uploads() - before
    assert new == {job["id"] + ".mp4"}
    assert not os.path.exists(os.path.join(os.path.dirname(server.data_dir), "etc"))
    assert wait_job(server, job["id"])["status"] == "succeeded"


def _bad_upload(server, content, status, params=None, headers=None):
    before = server.uploads()
    r = server.client.post("/v1/videos", params=params or {}, content=content,
                           headers=headers or {"Content-Type": "application/octet-stream"})
    body = assert_problem(r, status)
    assert server.uploads() == before, "a rejected upload left files behind"
    assert not any(n.endswith(".part") for n in server.uploads())
    return body


def test_zero_byte_body(server):
    _bad_upload(server, b"", 422)


def test_random_bytes_named_mp4(server):
    _bad_upload(server, os.urandom(50_000), 415,
                headers={"Content-Type": "video/mp4", "Content-Disposition": 'attachment; filename="x.mp4"'})


def test_random_bytes_behind_mp4_magic(server):
    # Passes the magic-byte check, fails the decoder probe.
    _bad_upload(server, b"\x00\x00\x00\x18ftypmp42" + os.urandom(50_000), 422)


def test_truncated_mp4(server, clip):
    data = open(clip, "rb").read()
    _bad_upload(server, data[: len(data) // 3], (415, 422))


def test_text_file(server):
    _bad_upload(server, b"hello, this is not a video\n" * 100, 415, headers={"Content-Type": "text/plain"})


def test_png(server):
    import cv2
    import numpy as np

    ok, png = cv2.imencode(".png", np.zeros((64, 64, 3), np.uint8))
    assert ok
    _bad_upload(server, png.tobytes(), 415, headers={"Content-Type": "image/png"})


def test_unknown_query_param(server, clip):
    body = _bad_upload(server, open(clip, "rb").read(), 422, params={"bogus": "1"})
    assert body["errors"][0]["loc"] == ["query", "bogus"]


@pytest.mark.parametrize("params", [{"stages": 7}, {"size": 5}, {"profile": "slow"}, {"seed": -1},
                                    {"center_x": 10}])
def test_out_of_range_params(server, clip, params):
    body = _bad_upload(server, open(clip, "rb").read(), 422, params=params)
    assert body["errors"]


def test_over_limit_upload_without_content_length(server):
    def gen():
        head = b"\x00\x00\x00\x18ftypmp42"
        yield head
        for _ in range(40):
            yield b"\0" * 65536  # 2.5 MiB in all, over the 1 MiB limit

    before = server.uploads()
    r = server.client.post("/v1/videos", content=gen(), headers={"Content-Type": "video/mp4"})
    assert "content-length" not in r.request.headers
    assert_problem(r, 413)
    assert server.uploads() == before


def test_unknown_job(server):
    assert_problem(server.client.get("/v1/jobs/00000000-0000-4000-8000-000000000000"), 404)
    assert_problem(server.client.get("/v1/jobs/not-a-uuid/result"), 404)
    assert_problem(server.client.delete("/v1/jobs/00000000-0000-4000-8000-000000000000"), 404)


def test_framework_errors_are_problems(server):
    assert_problem(server.client.get("/nowhere"), 404)
    r = server.client.put("/healthz")
    assert_problem(r, 405)
    body = assert_problem(server.client.get("/v1/jobs", params={"limit": 0}), 422)
    assert body["errors"]
    assert_problem(server.client.get("/v1/jobs", params={"status": "bogus"}), 422)


def test_health_and_ready(server):
    assert server.client.get("/healthz").json() == {"status": "ok"}
    assert server.client.get("/readyz").status_code == 200


def test_delete_finished_job_removes_files(server, clip):
    r = server.client.post("/v1/videos", params={"stages": 1}, content=open(clip, "rb").read())
    job = r.json()
    assert wait_job(server, job["id"])["status"] == "succeeded"
    assert server.client.delete(f"/v1/jobs/{job['id']}").status_code == 204
    assert_problem(server.client.get(f"/v1/jobs/{job['id']}"), 404)
    assert not any(n.startswith(job["id"]) for n in server.uploads())
    assert not os.path.exists(os.path.join(server.data_dir, "jobs", job["id"]))


@pytest.fixture(scope="module")
def keyed_server(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("svc_key") / "data"), env={"ORDERTRACK_API_KEY": "s3cret"})
    yield srv
    srv.stop()


def test_api_key(keyed_server):
    c = keyed_server.client
    body = assert_problem(c.get("/v1/jobs"), 401)
    assert "bearer" in c.get("/v1/jobs").headers.get("www-authenticate", "").lower()
    assert_problem(c.get("/v1/jobs", headers={"Authorization": "Bearer wrong"}), 401)
    assert_problem(c.get("/v1/jobs", headers={"Authorization": "Basic s3cret"}), 401)
    assert_problem(c.post("/v1/videos", content=b"xx"), 401)
    assert_problem(c.post("/v1/order-spectra", files={"signal": ("a.csv", b"1\n2\n"), "params": (None, "{}")}),
                    401)
    assert_problem(c.get("/v1/jobs/00000000-0000-4000-8000-000000000000/overlay.mp4"), 401)
    assert keyed_server.uploads() == set()
    assert c.get("/v1/jobs", headers={"Authorization": "Bearer s3cret"}).status_code == 200
    assert c.get("/healthz").status_code == 200  # not under /v1
    assert body["status"] == 401


def test_events_stream_progress_and_final_status(server, clip):
    import json

    r = server.client.post("/v1/videos", params={"stages": 1, "seed": 2}, content=open(clip, "rb").read())
    job = r.json()
    events = []
    with server.client.stream("GET", f"/v1/jobs/{job['id']}/events") as resp:
        assert resp.status_code == 200
        assert resp.headers["content-type"].startswith("text/event-stream")
        name = None
        for line in resp.iter_lines():
            if line.startswith("event: "):
                name = line[7:]
            elif line.startswith("data: "):
                events.append((name, json.loads(line[6:])))
    assert events[-1][0] == "status" and events[-1][1]["status"] == "succeeded"
    progress = [d for n, d in events if n == "progress"]
    assert progress and all(a["done"] <= b["done"] for a, b in zip(progress, progress[1:]))
    assert progress[-1]["done"] == progress[-1]["total"] > 0
    assert_problem(server.client.get("/v1/jobs/00000000-0000-4000-8000-000000000000/events"), 404)


def test_cancel_running_job(server, clip):
    r = server.client.post("/v1/videos", params={"seed": 3}, content=open(clip, "rb").read())
    job = r.json()
    deadline = time.monotonic() + 60
    while server.client.get(f"/v1/jobs/{job['id']}").json()["status"] == "queued":
        assert time.monotonic() < deadline
        time.sleep(0.05)
    r = server.client.delete(f"/v1/jobs/{job['id']}")
    assert r.status_code in (200, 202), r.text
    done = wait_job(server, job["id"])
    print("cancel test final status:", done["status"])
    if done["status"] != "succeeded":  # a very fast run may finish before the worker sees the flag
        assert done["status"] == "cancelled"
        assert_problem(server.client.get(f"/v1/jobs/{job['id']}/result"), 409)
