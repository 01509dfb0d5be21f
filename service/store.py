"""SQLite job store (WAL, busy timeout, ``BEGIN IMMEDIATE`` claims).

Each thread keeps its own connection (a ``threading.local``), so the store is
safe to use from the thread pool, the runner thread and pool processes, and a
call costs no connect. (A connection per call would also make SQLite
checkpoint and truncate the WAL, with an fsync, every time the last
connection closes: under load that turned every write into a disk flush.)
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
import uuid
from contextlib import contextmanager
from datetime import datetime, timezone
from enum import Enum


class JobStatus(str, Enum):
    """A job's state; the values are what the API and the database say."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    def __str__(self) -> str:  # "queued", not "JobStatus.QUEUED", in messages
        return self.value

    @property
    def finished(self) -> bool:
        return self in FINISHED


class JobKind(str, Enum):
    """What a job does (:data:`service.jobs.JOBS` has the code of each)."""

    VIDEO = "video"  # a video tracked into a TrackResult
    ORDERS = "orders"  # a signal's order spectrum

    def __str__(self) -> str:
        return self.value


#: The states a job ends in (it never leaves them).
FINISHED = (JobStatus.SUCCEEDED, JobStatus.FAILED, JobStatus.CANCELLED)
#: The states of a job that has not ended.
PENDING = (JobStatus.QUEUED, JobStatus.RUNNING)

_QUEUED, _RUNNING = JobStatus.QUEUED.value, JobStatus.RUNNING.value

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    status TEXT NOT NULL,
    params TEXT NOT NULL,
    progress_done INTEGER NOT NULL DEFAULT 0,
    progress_total INTEGER NOT NULL DEFAULT 0,
    attempts INTEGER NOT NULL DEFAULT 0,
    error TEXT,
    input_filename TEXT,
    input_bytes INTEGER,
    input_sha256 TEXT,
    input_path TEXT,
    result_path TEXT,
    plot_path TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    created_at TEXT NOT NULL,
    started_at TEXT,
    finished_at TEXT,
    heartbeat_at TEXT,
    seq INTEGER,
    options TEXT,
    overlay_path TEXT,
    lease_owner TEXT,
    quality TEXT,
    chunks TEXT
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status, seq);
CREATE TABLE IF NOT EXISTS runner (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    owner TEXT NOT NULL,
    heartbeat_at TEXT NOT NULL
);
"""
#: Columns added after the first release: ``ALTER TABLE`` adds them to an older database.
_ADDED_COLUMNS = {"options": "TEXT", "overlay_path": "TEXT", "lease_owner": "TEXT",
                  # the tracking verdict of a succeeded video job (engine.tacho.models.Quality as JSON)
                  "quality": "TEXT",
                  # a video job's chunk tasks on the local pool: [{worker_pid, frames, state}] as JSON
                  "chunks": "TEXT"}


class StoreUnusable(Exception):
    """The job store file cannot be used as it is (damaged, not a database, or emptied while the
    data dir still holds jobs); the message says which file and what to do, in one line."""


def check_store_file(db_path: str, data_dir: str | None = None) -> None:
    """Refuse to start on a job store that would lose jobs silently: raises :class:`StoreUnusable`.

    * a damaged or truncated file, or one that is no SQLite database at all;
    * a 0-byte file while the data dir holds uploads or job results (SQLite would take
      it for a new, empty store and every job would be forgotten).

    A missing file is fine (a new data dir); so is a 0-byte file in an empty data dir.
    """
    data_dir = data_dir or os.path.dirname(os.path.abspath(db_path))
    if not os.path.exists(db_path):
        return
    if os.path.isdir(db_path):
        raise StoreUnusable(f"the job store {db_path} is a directory, not a file: move it away")
    size = os.path.getsize(db_path)
    if size == 0:
        held = [name for name in ("uploads", "jobs")
                if any(True for _ in _entries(os.path.join(data_dir, name)))]
        if held:
            raise StoreUnusable(
                f"the job store {db_path} is empty (0 bytes) but {' and '.join(held)} in {data_dir} still hold "
                f"files: it was emptied (a full disk? a bad copy?), starting on it would forget every job; restore "
                f"it from a backup, or move {' and '.join(held)} away to start with no jobs")
        return
    try:
        conn = sqlite3.connect(f"file:{os.path.abspath(db_path)}?mode=rw", uri=True, timeout=30.0)
    except sqlite3.Error as exc:
        raise StoreUnusable(f"the job store {db_path} cannot be opened ({exc}): check its permissions") from None
    try:
        rows = conn.execute("PRAGMA quick_check").fetchall()
        problems = [r[0] for r in rows if r[0] != "ok"]
        if problems:
            raise sqlite3.DatabaseError(problems[0])
        conn.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
    except sqlite3.DatabaseError as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise StoreUnusable(
            f"the job store {db_path} is damaged ({why}): stop every server on it, then restore it from a backup, "
            f"or move it away (its jobs are then forgotten; the files in uploads and jobs stay)") from None
    finally:
        conn.close()


def _entries(path: str):
    try:
        with os.scandir(path) as it:
            for entry in it:
                if not entry.name.endswith(".part"):
                    yield entry
    except OSError:
        return


def now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def connect(db_path: str) -> sqlite3.Connection:
    conn = sqlite3.connect(db_path, timeout=30.0, isolation_level=None)  # autocommit; explicit BEGIN
    conn.row_factory = sqlite3.Row
    conn.execute("PRAGMA busy_timeout = 30000")
    conn.execute("PRAGMA journal_mode = WAL")
    conn.execute("PRAGMA synchronous = NORMAL")
    return conn


def _row(row: sqlite3.Row | None) -> dict | None:
    if row is None:
        return None
    d = dict(row)
    d["params"] = json.loads(d["params"]) if d["params"] else {}
    d["error"] = json.loads(d["error"]) if d["error"] else None
    d["options"] = json.loads(d["options"]) if d.get("options") else {}
    d["quality"] = json.loads(d["quality"]) if d.get("quality") else None
    d["chunks"] = json.loads(d["chunks"]) if d.get("chunks") else None
    d["status"] = JobStatus(d["status"])
    d["kind"] = JobKind(d["kind"])
    return d


def _age_s(stamp: str | None) -> float | None:
    if not stamp:
        return None
    t = datetime.fromisoformat(stamp.replace("Z", "+00:00"))
    return (datetime.now(timezone.utc) - t).total_seconds()


class Store:
    def __init__(self, db_path: str):
        self.db_path = db_path
        self._local = threading.local()
        os.makedirs(os.path.dirname(os.path.abspath(db_path)), exist_ok=True)
        with self._conn() as c:
            c.executescript(_SCHEMA)
            have = {r["name"] for r in c.execute("PRAGMA table_info(jobs)")}
            for name, kind in _ADDED_COLUMNS.items():
                if name not in have:
                    try:
                        c.execute(f"ALTER TABLE jobs ADD COLUMN {name} {kind}")
                    except sqlite3.OperationalError:
                        if name not in {r["name"] for r in c.execute("PRAGMA table_info(jobs)")}:
                            raise
                        # another process added it meanwhile

    @contextmanager
    def _conn(self):
        local = self._local
        conn = getattr(local, "conn", None)
        if conn is None or getattr(local, "pid", None) != os.getpid():
            conn = local.conn = connect(self.db_path)
            local.pid = os.getpid()
        yield conn

    @contextmanager
    def _tx(self):
        with self._conn() as c:
            c.execute("BEGIN IMMEDIATE")
            try:
                yield c
            except BaseException:
                c.execute("ROLLBACK")
                raise
            c.execute("COMMIT")

    # -- writes -----------------------------------------------------------
    def create(self, kind: JobKind | str, params: dict, *, job_id: str | None = None, input_filename: str | None = None,
               input_bytes: int | None = None, input_sha256: str | None = None, input_path: str | None = None,
               total: int = 0, options: dict | None = None, max_queued: int | None = None) -> dict | None:
        """Queue a new job; None (nothing written) when ``max_queued`` jobs are already queued."""
        job_id = job_id or str(uuid.uuid4())
        kind = JobKind(kind).value
        with self._tx() as c:
            if max_queued is not None:
                n = c.execute("SELECT COUNT(*) FROM jobs WHERE status = ?", (_QUEUED,)).fetchone()[0]
                if n >= max_queued:
                    return None
            seq = c.execute("SELECT COALESCE(MAX(seq), 0) + 1 FROM jobs").fetchone()[0]
            c.execute(
                "INSERT INTO jobs (id, kind, status, params, progress_total, input_filename, input_bytes, "
                "input_sha256, input_path, created_at, seq, options) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (job_id, kind, _QUEUED, json.dumps(params), total, input_filename, input_bytes, input_sha256,
                 input_path, now(), seq, json.dumps(options or {})),
            )
        return self.get(job_id)

    def claim(self, owner: str | None = None) -> dict | None:
        """Atomically move the oldest queued job to ``running``.

        ``attempts`` goes up by one: the returned row's ``attempts`` is this
        run's *fence*. Every later write of the run (:meth:`progress`,
        :meth:`finish`) names it, so a stale worker of an earlier attempt
        (an orphan of a dead server, say) can neither move the progress nor
        overwrite the result of the attempt that replaced it. ``owner`` (the
        runner's id) and ``heartbeat_at`` form the lease.
        """
        with self._tx() as c:
            row = c.execute("SELECT id FROM jobs WHERE status = ? ORDER BY seq LIMIT 1", (_QUEUED,)).fetchone()
            if row is None:
                return None
            t = now()
            c.execute(
                "UPDATE jobs SET status = ?, attempts = attempts + 1, started_at = ?, heartbeat_at = ?, "
                "lease_owner = ?, progress_done = 0, chunks = NULL WHERE id = ?",
                (_RUNNING, t, t, owner, row["id"]),
            )
            return _row(c.execute("SELECT * FROM jobs WHERE id = ?", (row["id"],)).fetchone())

    def progress(self, job_id: str, done: int, total: int, attempt: int | None = None,
                 chunks: list[dict] | None = None) -> bool:
        """Record progress (and renew the lease), and ``chunks`` (the job's chunk tasks so
        far) when given; True when the worker must stop: a cancel was requested, or the
        run is no longer the job's current attempt (fenced out), or the job is gone."""
        fence, args = ("", ()) if attempt is None else (" AND attempts = ?", (int(attempt),))
        more, more_args = ("", ()) if chunks is None else (", chunks = ?", (json.dumps(chunks),))
        with self._conn() as c:
            cur = c.execute(
                "UPDATE jobs SET progress_done = ?, progress_total = ?, heartbeat_at = ?" + more +
                " WHERE id = ? AND status = ?" + fence,
                (int(done), int(total), now(), *more_args, job_id, _RUNNING, *args),
            )
            if cur.rowcount != 1:
                return True
            row = c.execute("SELECT cancel_requested FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return bool(row and row[0])

    def is_current(self, job_id: str, attempt: int) -> bool:
        """Whether ``attempt`` is the job's running attempt."""
        with self._conn() as c:
            row = c.execute("SELECT 1 FROM jobs WHERE id = ? AND status = ? AND attempts = ?",
                            (job_id, _RUNNING, int(attempt))).fetchone()
        return row is not None

    def finish(self, job_id: str, status: JobStatus | str, *, attempt: int | None = None, error: dict | None = None,
               result_path: str | None = None, plot_path: str | None = None,
               overlay_path: str | None = None, quality: dict | None = None) -> bool:
        """Finish a running job exactly once; False if it was not running (or,
        with ``attempt``, not running that attempt). ``quality``: a video
        job's tracking verdict (the result's ``meta.quality``)."""
        status = JobStatus(status)
        assert status.finished, status
        fence, args = ("", ()) if attempt is None else (" AND attempts = ?", (int(attempt),))
        with self._tx() as c:
            cur = c.execute(
                "UPDATE jobs SET status = ?, error = ?, result_path = ?, plot_path = ?, overlay_path = ?, "
                "quality = ?, finished_at = ?, lease_owner = NULL, "
                "progress_done = CASE WHEN ? THEN progress_total ELSE progress_done END "
                "WHERE id = ? AND status = ?" + fence,
                (status.value, json.dumps(error) if error else None, result_path, plot_path, overlay_path,
                 json.dumps(quality) if quality else None, now(),
                 status is JobStatus.SUCCEEDED, job_id, _RUNNING, *args),
            )
            return cur.rowcount == 1

    def requeue(self, job_id: str, attempt: int | None = None, *, refund: bool = False) -> bool:
        """A running job back to the queue. ``refund``: the attempt does not count (a clean
        shutdown stopped it, not the job's fault); only when the attempt's worker is known
        to be gone, since the next claim reuses the attempt number as its fence."""
        fence, args = ("", ()) if attempt is None else (" AND attempts = ?", (int(attempt),))
        back = ", attempts = MAX(attempts - 1, 0)" if refund else ""
        with self._tx() as c:
            return c.execute(
                "UPDATE jobs SET status = ?, started_at = NULL, lease_owner = NULL, progress_done = 0, "
                "chunks = NULL" + back +
                " WHERE id = ? AND status = ?" + fence, (_QUEUED, job_id, _RUNNING, *args)).rowcount == 1

    def recover(self, owner: str | None = None) -> int:
        """Orphans go back to the queue: jobs left ``running`` under another
        owner's lease (a dead server's; the caller holds the runner lock, so
        no other runner is alive)."""
        with self._tx() as c:
            return c.execute(
                "UPDATE jobs SET status = ?, started_at = NULL, lease_owner = NULL "
                "WHERE status = ? AND (lease_owner IS NULL OR lease_owner != ?)", (_QUEUED, _RUNNING, owner or "")
            ).rowcount

    def heartbeat(self, owner: str) -> None:
        """The runner is alive: renew its lease on its running jobs and its own row."""
        t = now()
        with self._tx() as c:
            c.execute("UPDATE jobs SET heartbeat_at = ? WHERE status = ? AND lease_owner = ?", (t, _RUNNING, owner))
            c.execute("INSERT INTO runner (id, owner, heartbeat_at) VALUES (1, ?, ?) "
                      "ON CONFLICT(id) DO UPDATE SET owner = excluded.owner, heartbeat_at = excluded.heartbeat_at",
                      (owner, t))

    def runner_heartbeat(self) -> tuple[str | None, float | None]:
        """(owner, seconds since its last heartbeat) of the runner that owns the pool."""
        with self._conn() as c:
            row = c.execute("SELECT owner, heartbeat_at FROM runner WHERE id = 1").fetchone()
        return (None, None) if row is None else (row["owner"], _age_s(row["heartbeat_at"]))

    def cancel(self, job_id: str) -> dict | None:
        """Cancel a queued job now; flag a running one for its worker."""
        with self._tx() as c:
            c.execute(
                "UPDATE jobs SET status = ?, finished_at = ?, cancel_requested = 1 WHERE id = ? AND status = ?",
                (JobStatus.CANCELLED.value, now(), job_id, _QUEUED),
            )
            c.execute("UPDATE jobs SET cancel_requested = 1 WHERE id = ? AND status = ?", (job_id, _RUNNING))
        return self.get(job_id)

    def delete(self, job_id: str) -> bool:
        with self._tx() as c:
            return c.execute("DELETE FROM jobs WHERE id = ?", (job_id,)).rowcount == 1

    # -- reads ------------------------------------------------------------
    def get(self, job_id: str) -> dict | None:
        with self._conn() as c:
            return _row(c.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone())

    def list(self, status: JobStatus | str | None = None, kind: JobKind | str | None = None, limit: int = 50,
             before_seq: int | None = None) -> list[dict]:
        q, args = "SELECT * FROM jobs WHERE 1 = 1", []
        if status:
            q += " AND status = ?"
            args.append(JobStatus(status).value)
        if kind:
            q += " AND kind = ?"
            args.append(JobKind(kind).value)
        if before_seq is not None:
            q += " AND seq < ?"
            args.append(before_seq)
        q += " ORDER BY seq DESC LIMIT ?"
        args.append(int(limit))
        with self._conn() as c:
            return [_row(r) for r in c.execute(q, args).fetchall()]

    def count(self, status: JobStatus | str) -> int:
        with self._conn() as c:
            return c.execute("SELECT COUNT(*) FROM jobs WHERE status = ?", (JobStatus(status).value,)).fetchone()[0]

    def writable(self) -> bool:
        try:
            with self._tx() as c:
                c.execute("SELECT 1")
            return True
        except sqlite3.Error:
            return False
