"""One video job on the server's pool uses every worker, and several jobs share it (issue 13).

A real ``ordertrack serve --workers 2`` on loopback with its real SQLite file: the chunks of
one upload run in both pool worker processes (the job's ``chunks`` say which) and give the
CLI's result; two jobs progress together, the second one's chunks between the first one's;
a cancel stops the running chunks at their next frame. And the pool's rule itself, on a real
one-worker pool: the next free worker goes to the job holding the fewest.
"""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import time

import pytest

from tests.server import ROOT, Server, wait_job


def _render(path: str, seconds: float) -> str:
    from engine.synth.video import preset, render_video

    render_video(path, preset("phone", width=640, height=360, seconds=seconds, profile="runup", seed=1))
    return path


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("pool_clips")
    # 240 frames: two chunks; 1200 frames: four, more than the workers
    return {"short": _render(str(d / "short.mp4"), 8.0), "long": _render(str(d / "long.mp4"), 40.0)}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    srv = Server(str(tmp_path_factory.mktemp("pool") / "data"), "--workers", "2")
    yield srv
    srv.stop()


def _submit(srv: Server, path: str, seed: int = 1, **params) -> str:
    r = srv.client.post("/v1/videos", params={"seed": seed, **params}, content=open(path, "rb").read(),
                        headers={"Content-Type": "video/mp4"})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def _parent(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as fh:
        return int(fh.read().rsplit(")", 1)[1].split()[1])


def test_one_job_uses_both_workers_and_gives_the_cli_result(server, clips, tmp_path):
    job_id = _submit(server, clips["short"])
    done = wait_job(server, job_id, timeout=180)
    assert done["status"] == "succeeded", done
    chunks = done["chunks"]
    assert [c["state"] for c in chunks] == ["done", "done"], chunks
    assert sum(c["frames"] for c in chunks) == done["progress"]["total"] == 240
    pids = {c["worker_pid"] for c in chunks}
    assert len(pids) == 2, chunks  # the two chunks ran at once, one per worker
    assert all(_parent(pid) == server.proc.pid for pid in pids)  # the server's own pool workers
    got = server.client.get(f"/v1/jobs/{job_id}/result").json()

    out = str(tmp_path / "cli.json")
    subprocess.run([sys.executable, "-m", "service.cli", "track", clips["short"], "--seed", "1", "--workers", "1",
                    "--out", out, "--quiet"], cwd=ROOT, env={**os.environ, "PYTHONPATH": ROOT}, check=True,
                   capture_output=True, timeout=300)
    cli = json.load(open(out))
    assert got["ias"]["rev_per_s"] == cli["ias"]["rev_per_s"]
    for r in (got, cli):
        del r["meta"]["elapsed_s"], r["meta"]["video"]
    assert got == cli  # bit for bit: the same chunks


def test_two_jobs_progress_together_and_interleave(server, clips):
    # no calibration (a given search image): the second job has its chunks queued well before
    # the first job's first two chunks end, whatever the machine's speed
    params = {"method": "hex", "threshold": "adaptive"}
    first = _submit(server, clips["long"], seed=1, **params)
    deadline = time.monotonic() + 120
    while not server.client.get(f"/v1/jobs/{first}").json().get("chunks"):  # its chunks run
        assert time.monotonic() < deadline, "the first job's chunks never started"
        time.sleep(0.05)
    second = _submit(server, clips["long"], seed=2, **params)
    polls = []
    deadline = time.monotonic() + 300
    while True:
        a, b = (server.client.get(f"/v1/jobs/{j}").json() for j in (first, second))
        polls.append((a, b))
        if a["status"] in ("succeeded", "failed", "cancelled") and b["status"] in ("succeeded", "failed", "cancelled"):
            break
        assert time.monotonic() < deadline, "the jobs did not finish"
        time.sleep(0.05)
    assert a["status"] == b["status"] == "succeeded", (a, b)
    assert len(a["chunks"]) == len(b["chunks"]) == 4
    # both progressed at once: neither waited for the other to finish
    assert any(x["status"] == y["status"] == "running" and x["progress"]["done"] > 0 and y["progress"]["done"] > 0
               for x, y in polls)
    # the second job's first chunk started while the first job still had chunks waiting (in order
    # of arrival, it would have waited for all four of them to start)
    when = next(k for k, (_, y) in enumerate(polls) if y.get("chunks"))
    assert len(polls[when][0]["chunks"] or []) < 4, polls[when]


def test_a_cancel_stops_the_running_chunks(server, clips):
    job_id = _submit(server, clips["long"])
    deadline = time.monotonic() + 120
    while True:
        body = server.client.get(f"/v1/jobs/{job_id}").json()
        if any(c["frames"] > 0 for c in body.get("chunks") or []):
            break
        assert body["status"] in ("queued", "running") and time.monotonic() < deadline, body
        time.sleep(0.05)
    assert server.client.delete(f"/v1/jobs/{job_id}").status_code in (200, 202)
    done = wait_job(server, job_id, timeout=60)
    assert done["status"] == "cancelled", done
    chunks = done["chunks"]
    # the chunks that had started stopped part-way (300 frames each), the others never started
    assert chunks and len(chunks) <= 2, chunks
    assert all(c["state"] == "stopped" and c["frames"] < 300 for c in chunks), chunks
    assert done["progress"]["done"] < done["progress"]["total"]
    # the workers are free again: the next job runs to the end on both
    again = wait_job(server, _submit(server, clips["short"]), timeout=180)
    assert again["status"] == "succeeded" and len({c["worker_pid"] for c in again["chunks"]}) == 2, again


def test_a_worker_killed_under_a_chunk_reruns_the_job_once(server, clips):
    import signal

    job_id = _submit(server, clips["short"])
    deadline = time.monotonic() + 120
    while True:
        body = server.client.get(f"/v1/jobs/{job_id}").json()
        running = [c for c in body.get("chunks") or [] if c["state"] == "running" and c["frames"] > 0]
        if running:
            break
        assert body["status"] in ("queued", "running") and time.monotonic() < deadline, body
        time.sleep(0.05)
    os.kill(running[0]["worker_pid"], signal.SIGKILL)
    done = wait_job(server, job_id, timeout=180)
    assert done["status"] == "succeeded", done
    assert all(c["worker_pid"] != running[0]["worker_pid"] for c in done["chunks"])  # new workers
    assert len({c["worker_pid"] for c in done["chunks"]}) == 2
    server.log.flush()
    assert f"worker died running job {job_id} (attempt 1); re-queued" in open(server.log.name).read()
    with sqlite3.connect(os.path.join(server.data_dir, "jobs.sqlite3")) as c:
        assert c.execute("SELECT attempts FROM jobs WHERE id = ?", (job_id,)).fetchone()[0] == 2
    # the second attempt's result is the one the first would have given
    other = wait_job(server, _submit(server, clips["short"]), timeout=180)
    a = server.client.get(f"/v1/jobs/{job_id}/result").json()
    b = server.client.get(f"/v1/jobs/{other['id']}/result").json()
    assert a["ias"] == b["ias"] and a["frames"] == b["frames"]


def _gated(gate: str, log: str, name: str) -> str:
    """A task for the pool test: waits for the ``gate`` file, then notes its name in ``log``."""
    while not os.path.exists(gate):
        time.sleep(0.01)
    with open(log, "a") as fh:
        fh.write(name + "\n")
    return name


def test_the_next_free_worker_goes_to_the_job_holding_fewest(tmp_path):
    from service.pool import LocalPool

    gate, log = str(tmp_path / "gate"), str(tmp_path / "order.log")
    pool = LocalPool(1)
    try:
        a, b = pool.executor("a"), pool.executor("b")
        # job a queues four tasks, then job b two, while a's first holds the only worker
        futs = [a.submit(_gated, gate, log, f"a{k}") for k in range(1, 5)]
        futs += [b.submit(_gated, gate, log, f"b{k}") for k in range(1, 3)]
        open(gate, "w").close()
        assert [f.result(timeout=120) for f in futs] == ["a1", "a2", "a3", "a4", "b1", "b2"]
    finally:
        pool.close(5.0)
    # b's tasks ran between a's instead of after them
    assert open(log).read().split() == ["a1", "b1", "a2", "b2", "a3", "a4"]
