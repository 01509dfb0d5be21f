"""The service survives crashes: server kill -9 mid-job, and a pool worker kill mid-job."""

from __future__ import annotations

import os
import signal
import time

import pytest

from tests.server import Server, runup_clip, runup_expected, wait_job


@pytest.fixture(scope="module")
def clip_and_ias(tmp_path_factory):
    return runup_clip(tmp_path_factory), runup_expected(tmp_path_factory).ias.rev_per_s


def _children(pid: int) -> list[tuple[int, str]]:
    out = []
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{name}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid:
            out.append((int(name), cmd))
    return out


def _pool_workers(pid: int) -> list[int]:
    return [p for p, cmd in _children(pid) if "multiprocessing" in cmd and "resource_tracker" not in cmd]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _wait_tracking(srv: Server, job_id: str, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        body = srv.client.get(f"/v1/jobs/{job_id}").json()
        if body["status"] == "running" and body["progress"]["done"] >= 1:
            return
        assert body["status"] in ("queued", "running"), body
        time.sleep(0.05)
    raise AssertionError("job never started tracking")


def _check_result(srv: Server, job_id: str, expected) -> None:
    got = srv.client.get(f"/v1/jobs/{job_id}/result").json()["ias"]["rev_per_s"]
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        assert (a is None) == (b is None)
        if a is not None:
            assert abs(a - b) <= 1e-9


def test_server_kill9_mid_job_then_restart(tmp_path, clip_and_ias):
    clip, expected = clip_and_ias
    data_dir = str(tmp_path / "data")
    srv = Server(data_dir)
    try:
        job = srv.client.post("/v1/videos", params={"seed": 1}, content=open(clip, "rb").read()).json()
        _wait_tracking(srv, job["id"])
        orphans = _pool_workers(srv.proc.pid)
        srv.proc.send_signal(signal.SIGKILL)
        srv.proc.wait()
    finally:
        srv.client.close()
        srv.log.close()
    assert orphans
    deadline = time.monotonic() + 10
    while any(_alive(pid) for pid in orphans):  # the dead server's pool workers exit by themselves
        if time.monotonic() > deadline:
            for pid in orphans:
                _kill(pid)
            raise AssertionError("pool workers outlived their server")
        time.sleep(0.1)
    srv = Server(data_dir)
    try:
        done = wait_job(srv, job["id"])
        assert done["status"] == "succeeded", done
        _check_result(srv, job["id"], expected)
        jobs = srv.client.get("/v1/jobs").json()["jobs"]
        assert [j["id"] for j in jobs] == [job["id"]]  # exactly one job, finished once
        srv.log.flush()
        assert "re-queued 1 job(s) left running" in open(srv.log.name).read()
    finally:
        srv.stop()


def test_pool_worker_killed_mid_job(tmp_path, clip_and_ias):
    clip, expected = clip_and_ias
    srv = Server(str(tmp_path / "data"))
    try:
        job = srv.client.post("/v1/videos", params={"seed": 1}, content=open(clip, "rb").read()).json()
        _wait_tracking(srv, job["id"])
        workers = _pool_workers(srv.proc.pid)
        assert workers, _children(srv.proc.pid)
        for pid in workers:
            os.kill(pid, signal.SIGKILL)
        done = wait_job(srv, job["id"], timeout=90)
        assert done["status"] == "succeeded", done
        _check_result(srv, job["id"], expected)
        assert srv.client.get("/readyz").status_code == 200
        srv.log.flush()
        assert "worker died running job " + job["id"] in open(srv.log.name).read()
    finally:
        srv.stop()
