"""Job store and runner without HTTP: leases, attempt fencing, one runner per data dir."""

from __future__ import annotations

import os
import time

import numpy as np

from service.runner import Runner, attempt_dir, run_job
from service.store import JobKind, JobStatus, Store


def _orders_job(store: Store, tmp_path, seconds=2.0, fs=2000.0) -> dict:
    path = str(tmp_path / "sig.npy")
    t = np.arange(int(seconds * fs)) / fs
    np.save(path, np.sin(2 * np.pi * 2.0 * 10.0 * t))
    params = {"fs": fs, "max_order": 5, "resolution": 0.25,
              "speed": {"t_s": [0.0, seconds], "rev_per_s": [10.0, 10.0]}}
    return store.create("orders", params, input_path=path, input_filename="sig.npy", total=3)


def test_stale_attempt_is_fenced_out(tmp_path):
    store = Store(str(tmp_path / "jobs.sqlite3"))
    job = _orders_job(store, tmp_path)
    first = store.claim("server-a")
    assert first["attempts"] == 1 and first["lease_owner"] == "server-a" and first["heartbeat_at"]
    assert store.progress(job["id"], 1, 3, attempt=1) is False

    # server-a dies; the next runner re-queues its orphan and runs it again
    assert store.recover("server-b") == 1
    second = store.claim("server-b")
    assert second["attempts"] == 2 and second["progress_done"] == 0

    # the stale attempt can neither move the progress nor finish the job, and is told to stop
    assert store.progress(job["id"], 3, 3, attempt=1) is True
    assert store.get(job["id"])["progress_done"] == 0
    assert store.finish(job["id"], "succeeded", attempt=1, result_path="/stale.json") is False
    assert store.requeue(job["id"], attempt=1) is False
    assert store.get(job["id"])["status"] == "running"

    # nor can a stale worker, run for real: it stops at its first progress write
    jobs_dir = str(tmp_path / "jobs")
    out = run_job(store.db_path, first, jobs_dir)
    assert out == {"status": "stale"}
    assert not os.path.exists(os.path.join(attempt_dir(jobs_dir, second), "result.json"))
    assert store.get(job["id"])["progress_done"] == 0

    out = run_job(store.db_path, second, jobs_dir)
    assert out["status"] == "succeeded", out
    assert out["result_path"] == os.path.join(jobs_dir, job["id"], "a2", "result.json")
    assert store.finish(job["id"], "succeeded", attempt=2, result_path=out["result_path"]) is True
    row = store.get(job["id"])
    assert row["status"] == "succeeded" and row["result_path"] == out["result_path"] and row["lease_owner"] is None
    assert store.finish(job["id"], "failed", attempt=2) is False  # exactly once


def test_recover_leaves_own_jobs_alone(tmp_path):
    store = Store(str(tmp_path / "jobs.sqlite3"))
    a, b = _orders_job(store, tmp_path), _orders_job(store, tmp_path)
    store.claim("me")
    store.claim("ghost")
    assert store.recover("me") == 1
    assert store.get(a["id"])["status"] == "running"
    assert store.get(b["id"])["status"] == "queued"


def test_heartbeat_renews_the_lease(tmp_path):
    store = Store(str(tmp_path / "jobs.sqlite3"))
    job = _orders_job(store, tmp_path)
    store.claim("me")
    before = store.get(job["id"])["heartbeat_at"]
    time.sleep(0.01)
    store.heartbeat("me")
    assert store.get(job["id"])["heartbeat_at"] > before
    owner, age = store.runner_heartbeat()
    assert owner == "me" and 0 <= age < 5


def test_old_database_gets_new_columns(tmp_path):
    import sqlite3

    db = str(tmp_path / "jobs.sqlite3")
    conn = sqlite3.connect(db)
    conn.execute("CREATE TABLE jobs (id TEXT PRIMARY KEY, kind TEXT NOT NULL, status TEXT NOT NULL, "
                 "params TEXT NOT NULL, progress_done INTEGER NOT NULL DEFAULT 0, progress_total INTEGER NOT NULL "
                 "DEFAULT 0, attempts INTEGER NOT NULL DEFAULT 0, error TEXT, input_filename TEXT, input_bytes "
                 "INTEGER, input_sha256 TEXT, input_path TEXT, result_path TEXT, plot_path TEXT, cancel_requested "
                 "INTEGER NOT NULL DEFAULT 0, created_at TEXT NOT NULL, started_at TEXT, finished_at TEXT, "
                 "heartbeat_at TEXT, seq INTEGER)")
    conn.execute("INSERT INTO jobs (id, kind, status, params, created_at, seq) "
                 "VALUES ('x', 'video', 'running', '{}', '2024-01-01T00:00:00.000Z', 1)")
    conn.commit()
    conn.close()
    store = Store(db)
    assert store.recover("me") == 1
    row = store.get("x")
    assert row["status"] == "queued" and row["options"] == {} and row["overlay_path"] is None


def test_one_runner_owns_the_pool_and_a_standby_takes_over(tmp_path):
    store = Store(str(tmp_path / "jobs.sqlite3"))
    jobs_dir = str(tmp_path / "jobs")
    first, second = Runner(store, jobs_dir), Runner(store, jobs_dir)
    first.start()
    try:
        second.start()
        assert first.owner and not second.owner
        assert first.alive() and second.alive()  # the standby sees the owner's heartbeat
        job = _orders_job(store, tmp_path)
        deadline = time.monotonic() + 60
        while store.get(job["id"])["status"] != "succeeded":
            assert time.monotonic() < deadline, store.get(job["id"])
            time.sleep(0.1)
        assert store.get(job["id"])["lease_owner"] is None
    finally:
        first.stop()
    try:
        deadline = time.monotonic() + 10
        while not second.owner:
            assert time.monotonic() < deadline, "the standby runner did not take over"
            time.sleep(0.1)
        assert second.alive()
    finally:
        second.stop()


def test_quality_column_is_added_and_kept(tmp_path):
    import sqlite3

    db = str(tmp_path / "jobs.sqlite3")
    conn = sqlite3.connect(db)  # a store of the release before the verdict: no quality column
    conn.execute("CREATE TABLE jobs (id TEXT PRIMARY KEY, kind TEXT NOT NULL, status TEXT NOT NULL, "
                 "params TEXT NOT NULL, progress_done INTEGER NOT NULL DEFAULT 0, progress_total INTEGER NOT NULL "
                 "DEFAULT 0, attempts INTEGER NOT NULL DEFAULT 0, error TEXT, input_filename TEXT, input_bytes "
                 "INTEGER, input_sha256 TEXT, input_path TEXT, result_path TEXT, plot_path TEXT, cancel_requested "
                 "INTEGER NOT NULL DEFAULT 0, created_at TEXT NOT NULL, started_at TEXT, finished_at TEXT, "
                 "heartbeat_at TEXT, seq INTEGER, options TEXT, overlay_path TEXT, lease_owner TEXT)")
    conn.execute("INSERT INTO jobs (id, kind, status, params, created_at, seq) "
                 "VALUES ('old', 'video', 'succeeded', '{}', '2024-01-01T00:00:00.000Z', 1)")
    conn.commit()
    conn.close()
    store = Store(db)
    assert store.get("old")["quality"] is None  # an old job: no verdict, not an error
    job = store.create(JobKind.VIDEO, {})
    claimed = store.claim("me")
    q = {"verdict": "unusable", "valid_fraction": 0.0, "reasons": ["no hexagonal screw head found"]}
    assert store.finish(job["id"], JobStatus.SUCCEEDED, attempt=claimed["attempts"], quality=q)
    assert Store(db).get(job["id"])["quality"] == q  # persisted, read back by a new connection


def test_requeue_with_refund_gives_the_attempt_back(tmp_path):
    store = Store(str(tmp_path / "jobs.sqlite3"))
    job = store.create(JobKind.VIDEO, {})
    a1 = store.claim("me")
    assert a1["attempts"] == 1
    assert store.requeue(job["id"], a1["attempts"], refund=True)
    row = store.get(job["id"])
    assert row["status"] == "queued" and row["attempts"] == 0 and row["lease_owner"] is None
    a2 = store.claim("me")
    assert a2["attempts"] == 1  # the same attempt number again: only safe once the first worker is dead
    assert store.requeue(job["id"], a2["attempts"])  # without refund the attempt counts
    assert store.get(job["id"])["attempts"] == 1
