"""ORDERTRACK_EXECUTOR=dask: a real scheduler and two worker processes on loopback
run the chunk tasks of the service's video jobs; results equal the local pool's."""

from __future__ import annotations

import os
import signal
import time

import pytest

distributed = pytest.importorskip("distributed")

from tests.test_service import ROOT, Server, _free_port, _wait  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    os.environ["PYTHONPATH"] = ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")  # the workers import engine
    c = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None,
                                 host="127.0.0.1")
    client = distributed.Client(c)
    yield c, client
    client.close()
    c.close()


@pytest.fixture(scope="module")
def dask_server(tmp_path_factory, cluster):
    c, _ = cluster
    srv = Server(str(tmp_path_factory.mktemp("dask") / "data"),
                 env={"ORDERTRACK_EXECUTOR": "dask", "ORDERTRACK_DASK_SCHEDULER": c.scheduler_address})
    yield srv
    srv.stop()


def _render(path: str, **kw) -> str:
    from engine.synth import preset, render_video

    render_video(path, preset("phone", profile="runup", seed=1, **kw))
    return path


def _submit(srv: Server, path: str) -> str:
    r = srv.client.post("/v1/videos", params={"seed": 1}, content=open(path, "rb").read(),
                        headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _result(srv: Server, job_id: str):
    from engine.models import TrackResult

    r = srv.client.get(f"/v1/jobs/{job_id}/result")
    assert r.status_code == 200
    return TrackResult.model_validate(r.json())


def _assert_same(a, b) -> None:
    import numpy as np

    assert len(a.frames) == len(b.frames) and a.meta.roi == b.meta.roi
    x = np.array([np.nan if v is None else v for v in a.ias.rev_per_s])
    y = np.array([np.nan if v is None else v for v in b.ias.rev_per_s])
    assert np.array_equal(np.isnan(x), np.isnan(y))
    assert np.nanmax(np.abs(x - y)) <= 5e-4 * np.nanmax(np.abs(y))  # 0.05 % of max speed
    ang_a = np.array([np.nan if f.angle_rad is None else f.angle_rad for f in a.frames])
    ang_b = np.array([np.nan if f.angle_rad is None else f.angle_rad for f in b.frames])
    assert np.array_equal(np.isnan(ang_a), np.isnan(ang_b))
    assert np.nanmax(np.abs(np.degrees(ang_a - ang_b)), initial=0.0) <= 0.1


def test_dask_job_matches_local_pool(dask_server, cluster, tmp_path):
    from engine.models import TrackParams
    from engine.pipeline import WARMUP_FRAMES, track_video

    _, client = cluster
    clip = _render(str(tmp_path / "runup7.mp4"), width=1280, height=720, seconds=7.0)
    assert dask_server.client.get("/readyz").status_code == 200
    with distributed.get_task_stream(client) as stream:
        job_id = _submit(dask_server, clip)
        local = track_video(clip, TrackParams(seed=1), workers=2)  # the local process pool, meanwhile
        assert len(local.frames) >= 2 * 4 * WARMUP_FRAMES  # long enough to be split into chunks
        done = _wait(dask_server, job_id, timeout=90)
    assert done["status"] == "succeeded", done
    assert done["progress"]["done"] == done["progress"]["total"] == len(local.frames)
    result = _result(dask_server, job_id)
    _assert_same(result, local)
    # the chunks really ran on the cluster, on both workers
    chunks = [t for t in stream.data if "_chunk_task" in t["key"]]
    assert len(chunks) >= 2 and len({t["worker"] for t in chunks}) == 2, chunks


def test_killed_dask_worker_mid_job(dask_server, cluster, tmp_path):
    _, client = cluster
    clip = _render(str(tmp_path / "runup16.mp4"), width=640, height=360, seconds=16.0)
    job_id = _submit(dask_server, clip)
    deadline = time.monotonic() + 60
    victim = None
    while victim is None and time.monotonic() < deadline:
        busy = [w for w, tasks in client.processing().items() if tasks]
        if busy:
            victim = busy[0]
            break
        time.sleep(0.05)
    assert victim, "no chunk started on the cluster"
    time.sleep(0.3)  # mid-chunk
    pid = client.run(os.getpid, workers=[victim])[victim]
    os.kill(pid, signal.SIGKILL)  # Dask recomputes its chunks on the other worker
    done = _wait(dask_server, job_id, timeout=90)
    assert done["status"] == "succeeded", done
    result = _result(dask_server, job_id)
    assert done["progress"]["done"] == done["progress"]["total"] == len(result.frames) == 480
    client.wait_for_workers(2, timeout=30)  # the nanny restarts the killed worker for the next tests


def test_scheduler_unreachable_then_back(tmp_path):
    port = _free_port()
    srv = Server(str(tmp_path / "data"), env={"ORDERTRACK_EXECUTOR": "dask",
                                              "ORDERTRACK_DASK_SCHEDULER": f"tcp://127.0.0.1:{port}"})
    try:
        r = srv.client.get("/readyz")
        assert r.status_code == 503 and "Dask scheduler" in r.json()["detail"], r.text
        clip = _render(str(tmp_path / "short.mp4"), width=640, height=360, seconds=1.0)
        job_id = _submit(srv, clip)
        time.sleep(1.0)
        assert srv.client.get(f"/v1/jobs/{job_id}").json()["status"] == "queued"
        c = distributed.LocalCluster(n_workers=1, processes=True, threads_per_worker=1, dashboard_address=":0",
                                     host="127.0.0.1", scheduler_port=port)
        try:
            done = _wait(srv, job_id, timeout=60)
            assert done["status"] == "succeeded", done
            assert srv.client.get("/readyz").status_code == 200
        finally:
            c.close()
    finally:
        srv.stop()
