"""``ordertrack serve`` on a data dir whose job store cannot be trusted (issue 13 row 8):
one line naming the file and what to do, exit status 2, never a traceback, never a silent
start on an empty store. Real SQLite files, the real command."""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys

import pytest

from tests.server import ROOT, Server, free_port


def _serve(data_dir: str, timeout: float = 60) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ORDERTRACK_")}
    env["PYTHONPATH"] = ROOT
    return subprocess.run([sys.executable, "-m", "service.cli", "serve", "--port", str(free_port()),
                           "--data-dir", data_dir, "--log-level", "warning"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)


def _store_with_jobs(data_dir: str, n: int = 300) -> str:
    from service.store import JobKind, Store

    store = Store(os.path.join(data_dir, "jobs.sqlite3"))
    for i in range(n):
        store.create(JobKind.VIDEO, {"seed": i, "pad": "x" * 200}, input_filename=f"clip{i}.mp4")
    for sub in ("uploads", "jobs"):
        os.makedirs(os.path.join(data_dir, sub), exist_ok=True)
    open(os.path.join(data_dir, "uploads", "a.mp4"), "wb").write(b"\x00\x00\x00\x18ftypmp42")
    conn = store._local.conn
    conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    conn.close()
    store._local.conn = None
    return store.db_path


def _one_line_exit_2(r: subprocess.CompletedProcess, db_path: str, *needles: str) -> str:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    line = lines[0]
    assert line.startswith("ordertrack: error:") and db_path in line, line
    for n in needles:
        assert n in line, line
    return line


@pytest.mark.parametrize("damage", ["truncated", "garbage-header", "not-sqlite"])
def test_damaged_store_is_one_line_and_exit_2(tmp_path, damage):
    data = str(tmp_path / "data")
    db = _store_with_jobs(data)
    size = os.path.getsize(db)
    assert size > 40_000
    if damage == "truncated":
        with open(db, "r+b") as fh:
            fh.truncate(size // 3)
    elif damage == "garbage-header":
        with open(db, "r+b") as fh:
            fh.seek(0)
            fh.write(os.urandom(100))
    else:
        with open(db, "wb") as fh:
            fh.write(b"this is a text file, not a database\n" * 100)
    before = open(db, "rb").read()
    line = _one_line_exit_2(_serve(data), db, "restore it from a backup")
    assert "damaged" in line
    assert open(db, "rb").read() == before  # left as it was, for whoever repairs it


def test_empty_store_with_uploads_refuses_to_start_empty(tmp_path):
    data = str(tmp_path / "data")
    db = _store_with_jobs(data)
    open(db, "wb").close()  # 0 bytes, the uploads still there
    for suffix in ("-wal", "-shm"):
        if os.path.exists(db + suffix):
            os.remove(db + suffix)
    _one_line_exit_2(_serve(data), db, "empty (0 bytes)", "uploads")
    assert os.path.getsize(db) == 0  # not silently made into a new store


def test_empty_store_in_an_empty_data_dir_starts(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "jobs.sqlite3").write_bytes(b"")
    srv = Server(str(data))
    try:
        assert srv.client.get("/readyz").status_code == 200
        assert srv.client.get("/v1/jobs").json()["jobs"] == []
    finally:
        srv.stop()


def test_healthy_store_keeps_its_jobs(tmp_path):
    data = str(tmp_path / "data")
    db = _store_with_jobs(data, n=3)
    with sqlite3.connect(db) as c:  # not runnable: these are only listed
        c.execute("UPDATE jobs SET status = 'cancelled'")
    srv = Server(data)
    try:
        assert len(srv.client.get("/v1/jobs").json()["jobs"]) == 3
    finally:
        srv.stop()
