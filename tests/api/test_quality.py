"""The tracking verdict through the service: a real server on loopback, real rendered videos.

A video whose speed cannot be trusted still makes a *succeeded* job; its
status says so (``quality``, the engine's Quality model) without the result
being downloaded: in ``GET /v1/jobs/{id}``, the job list and the final SSE
event, persisted in the SQLite store.
"""

from __future__ import annotations

import json
import sqlite3

import pytest

from tests.server import Server, wait_job


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    from engine.synth.video import preset, render_video

    d = tmp_path_factory.mktemp("quality_clips")
    noise, normal = str(d / "noise.mp4"), str(d / "normal.mp4")
    render_video(noise, preset("phone", width=640, height=360, seconds=2, scene="noise"))
    # 5 s, not 3: a 3 s run-up is nearly all filter ends and fast change, and whether any of it can be
    # confirmed was marginal (0 % valid on one machine, some on another); 5 s is about half valid
    render_video(normal, preset("phone", width=1280, height=720, seconds=5))
    return {"noise": noise, "normal": normal}


@pytest.fixture(scope="module")
def qsrv(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("svc_quality") / "data"), "--max-upload-mb", "64")
    yield srv
    srv.stop()


def _submit(srv, path: str) -> dict:
    with open(path, "rb") as fh:
        r = srv.client.post("/v1/videos", content=fh.read(), headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["quality"] is None  # not known before the job has run
    return job


def _final_event(srv, job_id: str) -> dict:
    with srv.client.stream("GET", f"/v1/jobs/{job_id}/events") as r:
        name = None
        for line in r.iter_lines():
            if line.startswith("event:"):
                name = line[6:].strip()
            elif line.startswith("data:") and name == "status":
                return json.loads(line[5:])
    raise AssertionError("no final status event")


def test_noise_video_succeeds_as_unusable(qsrv, clips):
    from engine.tacho.models import Quality, TrackResult

    job = _submit(qsrv, clips["noise"])
    done = wait_job(qsrv, job["id"])
    assert done["status"] == "succeeded", done
    q = Quality.model_validate(done["quality"])
    assert q.verdict == "unusable" and q.valid_fraction == 0.0
    assert q.reasons and all(isinstance(r, str) and r for r in q.reasons)

    result = TrackResult.model_validate(qsrv.client.get(f"/v1/jobs/{job['id']}/result").json())
    assert result.meta.quality == q  # the status says what the result says

    listed = {j["id"]: j for j in qsrv.client.get("/v1/jobs", params={"kind": "video"}).json()["jobs"]}
    assert listed[job["id"]]["quality"] == done["quality"]
    assert _final_event(qsrv, job["id"])["quality"] == done["quality"]

    # persisted in the store's own column, not recomputed from the result file
    with sqlite3.connect(f"{qsrv.data_dir}/jobs.sqlite3") as c:
        (stored,) = c.execute("SELECT quality FROM jobs WHERE id = ?", (job["id"],)).fetchone()
    assert json.loads(stored) == done["quality"]


def test_normal_video_is_good_or_degraded(qsrv, clips):
    from engine.tacho.models import TrackResult

    job = _submit(qsrv, clips["normal"])
    done = wait_job(qsrv, job["id"], timeout=120)
    assert done["status"] == "succeeded", done
    q = done["quality"]
    assert q["verdict"] in ("good", "degraded") and q["valid_fraction"] > 0
    assert (q["verdict"] == "good") or q["reasons"]
    result = TrackResult.model_validate(qsrv.client.get(f"/v1/jobs/{job['id']}/result").json())
    assert result.meta.quality.model_dump() == q
    valid = sum(result.ias.valid) / len(result.ias.valid)
    assert abs(valid - q["valid_fraction"]) < 1e-3  # rounded to 4 decimals


def test_order_jobs_and_unfinished_jobs_have_no_verdict(qsrv):
    import numpy as np

    t = np.arange(0, 4, 1 / 2000)
    csv = "\n".join(f"{v:.6f}" for v in np.sin(2 * np.pi * 10 * t)).encode()
    params = {"fs": 2000, "max_order": 5, "speed": {"t_s": [0, 4], "rev_per_s": [10, 10]}}
    r = qsrv.client.post("/v1/order-spectra", files={"signal": ("a.csv", csv), "params": (None, json.dumps(params))})
    assert r.status_code == 202, r.text
    done = wait_job(qsrv, r.json()["id"])
    assert done["status"] == "succeeded" and done["quality"] is None
