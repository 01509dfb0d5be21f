"""SIGTERM / SIGINT of ``ordertrack serve`` in the middle of a job (issue 13 row 3), on a real
server and its real SQLite file: a clean exit (status 0) soon, the running job back in the
queue without having spent an attempt, every pool worker gone, and the job runs to the end
on the next start."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from tests.server import ROOT, Server, free_port, wait_job


@pytest.fixture(scope="module")
def long_clip(tmp_path_factory):
    """Long enough to be mid-job when the signal comes (300 frames), small enough to track in seconds."""
    from engine.synth.video import preset, render_video

    path = str(tmp_path_factory.mktemp("shutdown_clips") / "long.mp4")
    render_video(path, preset("phone", width=640, height=360, seconds=10, profile="runup", seed=2))
    return path


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == pid:
            out.append(int(name))
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            stat = fh.read()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:].split()[0] != "Z"


def _start(data_dir: str, log_path: str, new_session: bool = False) -> tuple[subprocess.Popen, str]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ORDERTRACK_")}
    env["PYTHONPATH"] = ROOT
    log = open(log_path, "w")
    proc = subprocess.Popen([sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--data-dir",
                             data_dir, "--log-level", "warning"], cwd=ROOT, env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=new_session)
    url = f"http://127.0.0.1:{port}"
    import httpx

    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        assert proc.poll() is None, open(log_path).read()
        try:
            if httpx.get(url + "/readyz", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise AssertionError("server did not come up")


def _running_job(url: str, clip: str) -> str:
    import httpx

    with httpx.Client(base_url=url, timeout=30) as c:
        r = c.post("/v1/videos", content=open(clip, "rb").read(), headers={"Content-Type": "video/mp4"})
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            st = c.get(f"/v1/jobs/{job_id}").json()
            if st["status"] == "running" and st["progress"]["done"] > 0:
                return job_id
            assert st["status"] in ("queued", "running"), st
            time.sleep(0.1)
    raise AssertionError("the job did not start")


@pytest.mark.parametrize("how", ["SIGTERM", "SIGINT", "ctrl-c"])
def test_signal_mid_job_requeues_without_spending_an_attempt(tmp_path, long_clip, how):
    data = str(tmp_path / "data")
    proc, url = _start(data, str(tmp_path / "server.log"), new_session=(how == "ctrl-c"))
    try:
        job_id = _running_job(url, long_clip)
        workers = _children(proc.pid)
        assert workers, "no pool worker process"
        t0 = time.monotonic()
        if how == "ctrl-c":  # a terminal's Ctrl-C: SIGINT to the whole process group, workers included
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(getattr(signal, how))
        rc = proc.wait(30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log = open(tmp_path / "server.log").read()
    # uvicorn ends a clean shutdown by re-raising the signal: SIGTERM is the exit status of a
    # SIGTERM (143 in a shell, what systemd and docker expect); SIGINT ends as "interrupted", 130
    assert rc in ((0, -signal.SIGTERM) if how == "SIGTERM" else (0, 130)), (rc, log)
    assert took < 20, took
    assert "Traceback" not in log, log
    deadline = time.monotonic() + 5
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers if _alive(p)], "pool workers outlived the server"

    with sqlite3.connect(os.path.join(data, "jobs.sqlite3")) as c:
        c.row_factory = sqlite3.Row
        row = c.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
    assert row["status"] == "queued" and row["attempts"] == 0, dict(row)
    assert row["lease_owner"] is None and row["started_at"] is None and row["result_path"] is None
    assert not os.path.exists(os.path.join(data, "jobs", job_id, "a1"))  # the abandoned attempt's files

    # the next start runs it to the end, as its first attempt
    srv = Server(data)
    try:
        done = wait_job(srv, job_id, timeout=180)
        assert done["status"] == "succeeded", done
    finally:
        srv.stop()
    with sqlite3.connect(os.path.join(data, "jobs.sqlite3")) as c:
        assert c.execute("SELECT attempts FROM jobs WHERE id = ?", (job_id,)).fetchone()[0] == 1


def test_idle_server_exits_cleanly_on_sigterm(tmp_path):
    data = str(tmp_path / "data")
    proc, url = _start(data, str(tmp_path / "server.log"))
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(20) in (0, -signal.SIGTERM)
    assert "Traceback" not in open(tmp_path / "server.log").read()
    deadline = time.monotonic() + 5
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers if _alive(p)]
