"""ORDERTRACK_EXECUTOR=dask: a real scheduler and two worker processes on loopback
run the chunk tasks of the service's video jobs; results equal the local pool's."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

distributed = pytest.importorskip("distributed")

from tests.server import ROOT, Server, free_port, wait_job  # noqa: E402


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


@pytest.fixture(scope="module")
def clip16(tmp_path_factory) -> str:
    """A 16 s 360p run-up (480 frames), rendered once for the tests that need a job to be mid-run."""
    return _render(str(tmp_path_factory.mktemp("dask_clips") / "runup16.mp4"), width=640, height=360, seconds=16.0)


def _render(path: str, **kw) -> str:
    from engine.synth.video import preset, render_video

    render_video(path, preset("phone", profile="runup", seed=1, **kw))
    return path


def _submit(srv: Server, path: str) -> str:
    r = srv.client.post("/v1/videos", params={"seed": 1}, content=open(path, "rb").read(),
                        headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _result(srv: Server, job_id: str):
    from engine.tacho.models import TrackResult

    r = srv.client.get(f"/v1/jobs/{job_id}/result")
    assert r.status_code == 200
    return TrackResult.model_validate(r.json())


def _assert_same(a, b) -> None:
    import numpy as np

    assert len(a.frames) == len(b.frames) and a.meta.roi == b.meta.roi
    x = np.array([np.nan if v is None else v for v in a.ias.rev_per_s])
    y = np.array([np.nan if v is None else v for v in b.ias.rev_per_s])
    assert np.array_equal(np.isnan(x), np.isnan(y))
    # 0.05 % of max speed (where the engine marks no sample valid, both are all NaN: equal above)
    assert np.nanmax(np.abs(x - y), initial=0.0) <= 5e-4 * np.nanmax(np.abs(y), initial=0.0)
    ang_a = np.array([np.nan if f.angle_rad is None else f.angle_rad for f in a.frames])
    ang_b = np.array([np.nan if f.angle_rad is None else f.angle_rad for f in b.frames])
    assert np.array_equal(np.isnan(ang_a), np.isnan(ang_b))
    assert np.nanmax(np.abs(np.degrees(ang_a - ang_b)), initial=0.0) <= 0.1


def test_dask_job_matches_local_pool(dask_server, cluster, tmp_path):
    from engine.tacho.models import TrackParams
    from engine.tacho.pipeline import WARMUP_FRAMES, track_video

    _, client = cluster
    clip = _render(str(tmp_path / "runup7.mp4"), width=1280, height=720, seconds=7.0)
    assert dask_server.client.get("/readyz").status_code == 200
    with distributed.get_task_stream(client) as stream:
        job_id = _submit(dask_server, clip)
        local = track_video(clip, TrackParams(seed=1), workers=2)  # the local process pool, meanwhile
        assert len(local.frames) >= 2 * 4 * WARMUP_FRAMES  # long enough to be split into chunks
        done = wait_job(dask_server, job_id, timeout=90)
    assert done["status"] == "succeeded", done
    assert done["progress"]["done"] == done["progress"]["total"] == len(local.frames)
    result = _result(dask_server, job_id)
    _assert_same(result, local)
    # the chunks really ran on the cluster, on both workers
    chunks = [t for t in stream.data if "chunk_task" in t["key"]]
    assert len(chunks) >= 2 and len({t["worker"] for t in chunks}) == 2, chunks


def _busy_workers(client, timeout: float = 60) -> list[str]:
    """The workers with a task in hand, as soon as there is one."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        busy = [w for w, tasks in client.processing().items() if tasks]
        if busy:
            return busy
        time.sleep(0.05)
    raise AssertionError("no chunk started on the cluster")


def test_killed_dask_worker_mid_job(dask_server, cluster, clip16):
    _, client = cluster
    job_id = _submit(dask_server, clip16)
    victim = _busy_workers(client)[0]
    time.sleep(0.3)  # mid-chunk
    pid = client.run(os.getpid, workers=[victim])[victim]
    os.kill(pid, signal.SIGKILL)  # Dask recomputes its chunks on the other worker
    done = wait_job(dask_server, job_id, timeout=90)
    assert done["status"] == "succeeded", done
    result = _result(dask_server, job_id)
    assert done["progress"]["done"] == done["progress"]["total"] == len(result.frames) == 480
    client.wait_for_workers(2, timeout=30)  # the nanny restarts the killed worker for the next tests


def test_scheduler_unreachable_then_back(tmp_path):
    port = free_port()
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
            done = wait_job(srv, job_id, timeout=60)
            assert done["status"] == "succeeded", done
            assert srv.client.get("/readyz").status_code == 200
        finally:
            c.close()
    finally:
        srv.stop()


def test_cancel_running_dask_job(dask_server, cluster, clip16):
    """DELETE on a running job: it ends cancelled within seconds and its chunk tasks leave the cluster."""
    _, client = cluster
    client.wait_for_workers(2, timeout=30)
    job_id = _submit(dask_server, clip16)
    _busy_workers(client)
    time.sleep(0.3)  # mid-chunk
    assert dask_server.client.get(f"/v1/jobs/{job_id}").json()["status"] == "running"
    t0 = time.monotonic()
    r = dask_server.client.delete(f"/v1/jobs/{job_id}")
    assert r.status_code in (200, 202), r.text
    done = wait_job(dask_server, job_id, timeout=10)
    assert done["status"] == "cancelled", done
    assert time.monotonic() - t0 < 1.5, time.monotonic() - t0  # not when the current chunks end (~2 s here)
    assert done["progress"]["done"] < done["progress"]["total"]
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:  # the scheduler forgets the cancelled chunks
        if not any(client.processing().values()) and not client.who_has():
            break
        time.sleep(0.1)
    assert not any(client.processing().values()), client.processing()
    assert not client.who_has(), client.who_has()
    time.sleep(1.0)
    assert dask_server.client.get(f"/v1/jobs/{job_id}").json()["status"] == "cancelled"  # and stays so


# -- the scheduler lost mid-job: dask scheduler / dask worker processes on a fixed port ------------------

def _spawn(args: list[str], log_path: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": ROOT}  # the workers import engine
    log = open(log_path, "ab")
    try:  # own session: the whole process group can be killed at once
        return subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=env, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
    finally:
        log.close()


def _kill(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for p in procs:
        p.wait(10)


def _start_dask(port: int, log_dir: str, n_workers: int = 1) -> list[subprocess.Popen]:
    """A ``dask scheduler`` on 127.0.0.1:port and ``n_workers`` ``dask worker`` processes; waits until all are up."""
    procs = [_spawn(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(port),
                     "--no-dashboard", "--no-show"], os.path.join(log_dir, "scheduler.log"))]
    try:
        deadline = time.monotonic() + 30
        while True:  # the port answers
            assert procs[0].poll() is None, "the scheduler exited"
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "the scheduler did not come up"
                time.sleep(0.1)
        for i in range(n_workers):
            procs.append(_spawn(["distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1",
                                 "--no-nanny", "--no-dashboard", "--host", "127.0.0.1"],
                                os.path.join(log_dir, f"worker{i}.log")))
        with distributed.Client(f"tcp://127.0.0.1:{port}", timeout=10, set_as_default=False) as c:
            c.wait_for_workers(n_workers, timeout=30)
    except BaseException:
        _kill(procs)
        raise
    return procs


def test_scheduler_lost_mid_job(tmp_path, clip16):
    """The scheduler (and its worker) killed mid-job: the job goes back to the queue, not failed, and
    /readyz says 503; a new scheduler and worker on the same port run it to success exactly once,
    with the IAS of the local pool."""
    from engine.tacho.models import TrackParams
    from engine.tacho.pipeline import track_video
    from service.store import Store

    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = _start_dask(port, str(tmp_path))
    srv = None
    try:
        srv = Server(str(tmp_path / "data"), env={"ORDERTRACK_EXECUTOR": "dask", "ORDERTRACK_DASK_SCHEDULER": address})
        deadline = time.monotonic() + 20
        while srv.client.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, srv.client.get("/readyz").text
            time.sleep(0.2)
        job_id = _submit(srv, clip16)
        with distributed.Client(address, timeout=10, set_as_default=False) as watcher:
            _busy_workers(watcher)
            time.sleep(1.0)  # mid-chunk (the first of two, one worker thread)
            assert srv.client.get(f"/v1/jobs/{job_id}").json()["status"] == "running"
            _kill(procs)
        # back to the queue (running → queued), never failed
        deadline = time.monotonic() + 20
        statuses = []
        while True:
            statuses.append(srv.client.get(f"/v1/jobs/{job_id}").json()["status"])
            if statuses[-1] == "queued":
                break
            assert statuses[-1] == "running", statuses
            assert time.monotonic() < deadline, statuses
            time.sleep(0.1)
        r = srv.client.get("/readyz")
        assert r.status_code == 503 and "Dask scheduler" in r.json()["detail"], r.text
        # the local pool's answer on the same file (2 chunks, as the 1-thread cluster splits it), meanwhile
        local = track_video(clip16, TrackParams(seed=1), workers=2)
        assert srv.client.get(f"/v1/jobs/{job_id}").json()["status"] == "queued"  # nothing runs without a scheduler
        procs = _start_dask(port, str(tmp_path))
        done = wait_job(srv, job_id, timeout=60)
        assert done["status"] == "succeeded", done
        assert done["progress"]["done"] == done["progress"]["total"] == len(local.frames) == 480
        _assert_same(_result(srv, job_id), local)
        assert srv.client.get("/readyz").status_code == 200
        # exactly once: the second attempt finished it, the first one's files are gone
        row = Store(os.path.join(srv.data_dir, "jobs.sqlite3")).get(job_id)
        assert row["attempts"] == 2 and row["status"] == "succeeded", row
        assert os.listdir(os.path.join(srv.data_dir, "jobs", job_id)) == ["a2"]
        time.sleep(1.0)
        assert srv.client.get(f"/v1/jobs/{job_id}").json()["status"] == "succeeded"
    finally:
        if srv is not None:
            srv.stop()
        _kill(procs)
