"""The job runner: one thread in the server process owning one process pool.

The runner claims queued jobs from the store and runs :func:`run_job` on a
``spawn`` :class:`~concurrent.futures.ProcessPoolExecutor`. The worker writes
its progress straight into SQLite (its own connection) and its result files
into the attempt's folder (the job's module, :data:`service.jobs.JOBS`, does
the work). A dead worker (``BrokenProcessPool``) rebuilds the pool and
re-queues the job; after ``MAX_ATTEMPTS`` the job fails.

With a Dask backend (:mod:`service.executors`, ``ORDERTRACK_EXECUTOR=dask``)
the runner drives each job from a thread of this process instead and the
job's chunk tasks run on the cluster. The runner claims no job while the
scheduler is unreachable (``/readyz`` says why); a job whose scheduler is lost
mid-run goes back to the queue.
"""

from __future__ import annotations

import fcntl
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import threading
import time
import traceback
import uuid
from concurrent.futures import (FIRST_COMPLETED, CancelledError, Executor, Future, ProcessPoolExecutor,
                                ThreadPoolExecutor, wait)
from concurrent.futures.process import BrokenProcessPool

from .store import JobStatus, Store

log = logging.getLogger("ordertrack.runner")

MAX_ATTEMPTS = 2
PROGRESS_INTERVAL_S = 0.25
#: The owning runner renews its lease (its row and its running jobs' ``heartbeat_at``) this often.
HEARTBEAT_S = 2.0
#: A runner heartbeat older than this means its owner is gone.
STALE_S = 15.0

#: :func:`run_job` outcomes besides a finished status: the run was fenced out by a newer
#: attempt (leave the job alone), or the Dask scheduler was lost (back to the queue).
STALE = "stale"
REQUEUE = "requeue"


class Cancelled(Exception):
    pass


def _error(slug: str, title: str, detail: str, status: int = 422) -> dict:
    from .api.problems import problem_body

    return problem_body(status, detail, slug=slug, title=title)


def storage_full_error(exc: BaseException) -> bool:
    """Whether ``exc`` (or what caused it) says the disk is full: ENOSPC / EDQUOT from a
    write (a result file's :class:`~service.jobs.base.CannotWrite` keeps it as its cause),
    or SQLite's "database or disk is full"."""
    import errno
    import sqlite3

    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if isinstance(exc, sqlite3.OperationalError) and "full" in str(exc).lower():
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def attempt_dir(jobs_dir: str, job: dict) -> str:
    """Where one attempt of a job writes its files: ``jobs/<id>/a<attempt>/``.
    A stale worker of an earlier attempt writes only into its own folder."""
    return os.path.join(jobs_dir, job["id"], f"a{int(job.get('attempts') or 0)}")


def public_detail(text: str, job: dict, jobs_dir: str) -> str:
    """A message for whoever submitted the job: the server's paths replaced by
    what the client knows (its file name; paths relative to the data dir)."""
    if job.get("input_path"):
        text = text.replace(job["input_path"], job.get("input_filename") or "the input")
    data_dir = os.path.dirname(os.path.normpath(jobs_dir))
    for prefix in {data_dir, os.path.abspath(data_dir)}:
        if prefix:
            text = text.replace(prefix + os.sep, "")
    return text


class _CancelWatch(Executor):
    """A Dask job's executor: it forwards to the cluster's and keeps the job's chunk futures.

    ``progress`` only runs when a chunk finishes, so a cancel request (or a
    fence-out: the job is no longer at this attempt) would wait for the
    current chunks; this watch polls the store every ``PROGRESS_INTERVAL_S``
    and cancels the chunk futures at once (Dask releases their tasks)."""

    def __init__(self, inner: Executor, store: Store, job: dict):
        self._inner = inner
        self._store = store
        self._job_id = job["id"]
        self._attempt = int(job.get("attempts") or 0)
        self._futures: list[Future] = []
        self._lock = threading.Lock()
        self.fired = threading.Event()
        self._done = threading.Event()
        threading.Thread(target=self._watch, name=f"cancel-watch-{self._job_id}", daemon=True).start()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        fut = self._inner.submit(fn, *args, **kwargs)
        with self._lock:
            self._futures.append(fut)
        if self.fired.is_set():
            fut.cancel()
        return fut

    def _watch(self) -> None:
        while not self._done.wait(PROGRESS_INTERVAL_S):
            try:
                row = self._store.get(self._job_id)
            except Exception:  # a busy store: look again next time
                continue
            if row is None or row.get("cancel_requested") or row["status"] != JobStatus.RUNNING \
                    or int(row.get("attempts") or 0) != self._attempt:
                self.fired.set()
                with self._lock:
                    futs = list(self._futures)
                for fut in futs:
                    fut.cancel()
                return

    def stop(self) -> None:
        self._done.set()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self.stop()


def run_job(db_path: str, job: dict, jobs_dir: str, backend=None) -> dict:
    """Run one attempt of a job inside a pool process (or, with a Dask
    ``backend``, a thread); returns the finish fields for the store.

    ``{"status": STALE}`` means the run was fenced out (the job is no
    longer at this attempt): the caller must not touch the job.
    ``{"status": REQUEUE}``: the Dask scheduler was lost; the job goes back to the queue.
    """
    store = Store(db_path)
    job_id = job["id"]
    attempt = int(job.get("attempts") or 0)
    out_dir = attempt_dir(jobs_dir, job)
    last = [0.0]

    def progress(done: int, total: int) -> None:
        t = time.monotonic()
        if t - last[0] < PROGRESS_INTERVAL_S and done < total:
            return
        last[0] = t
        if store.progress(job_id, done, total, attempt):
            raise Cancelled()

    def failed(slug: str, title: str, detail: str, status: int = 422) -> dict:
        return {"status": JobStatus.FAILED, "error": _error(slug, title, public_detail(detail, job, jobs_dir), status)}

    from engine.errors import InputError, TrackingError

    from .jobs import JOBS, JobRun

    watch = None
    try:
        os.makedirs(out_dir, exist_ok=True)
        module = JOBS.get(job["kind"])
        if module is None:
            raise InputError(f"unknown job kind {job['kind']!r}")
        executor, workers = None, 1
        if backend is not None and module.CHUNKED:  # the chunks run on the cluster
            watch = executor = _CancelWatch(backend.executor(), store, job)
            workers = backend.parallelism()
        run = JobRun(id=job_id, params=job["params"], input_path=job["input_path"],
                     input_filename=job.get("input_filename"), jobs_dir=jobs_dir, out_dir=out_dir,
                     progress=progress, options=job.get("options") or {}, executor=executor, workers=workers)
        try:
            files = module.run_job(run)
        except CancelledError:
            if watch is not None and watch.fired.is_set():  # our own cancel, not a lost scheduler's
                raise Cancelled() from None
            raise
        finally:
            if watch is not None:
                watch.stop()
    except Cancelled:
        if not store.is_current(job_id, attempt):
            return {"status": STALE}
        return {"status": JobStatus.CANCELLED, "error": None}
    except InputError as exc:
        from .api.problems import input_error_detail

        return failed("input-error", "Input cannot be processed", input_error_detail(exc, job["kind"]))
    except TrackingError as exc:
        return failed("tracking-failed", "Tracking failed", str(exc))
    except (Exception, CancelledError) as exc:
        if storage_full_error(exc):
            # a half-written attempt is no use to anyone and takes the space that is missing
            shutil.rmtree(out_dir, ignore_errors=True)
            log.warning("job %s: the disk is full (%s); its partial files were removed", job_id, exc)
            return failed("storage-full", "Storage full",
                          "the server's disk filled up while the job wrote its results; its partial files were "
                          "removed: submit it again when space has been freed", 507)
        if backend is not None and backend.scheduler_lost(exc):
            log.warning("job %s: the Dask scheduler was lost (%s); re-queued", job_id, type(exc).__name__)
            return {"status": REQUEUE, "error": None}
        if isinstance(exc, CancelledError):
            raise
        if backend is not None and backend.worker_killed(exc):  # Dask gave up on a chunk that killed its workers
            return failed("worker-died", "Worker process died", str(exc), 500)
        # a bug: report it on the job, keep the worker alive
        log.error("job %s crashed:\n%s", job_id, traceback.format_exc())
        return failed("internal-error", "Internal error", f"{type(exc).__name__}: {exc}", 500)
    return {"status": JobStatus.SUCCEEDED, "error": None, **files}


#: A pool worker whose server died exits within this many seconds.
ORPHAN_CHECK_S = 1.0
#: A clean shutdown gives each pool worker this long to exit on SIGTERM before it is killed.
WORKER_STOP_S = 5.0


def _pid_running(pid: int | None) -> bool:
    """Whether a process runs (a zombie, dead but not yet reaped, does not count). Not
    ``Process.is_alive()``: the executor's own thread may reap the worker first, and then
    that says "alive" for ever."""
    if not pid:
        return False
    try:
        with open(f"/proc/{pid}/stat") as fh:
            stat = fh.read()
        return stat[stat.rindex(")") + 2:].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True


def _stop_processes(procs: list, timeout: float) -> bool:
    """SIGTERM, then SIGKILL after ``timeout``, to every process; True when all are gone."""
    pids = [getattr(p, "pid", None) for p in procs]

    def send(sig: int, wait_s: float) -> None:
        for pid in pids:
            if _pid_running(pid):
                try:
                    os.kill(pid, sig)
                except OSError:
                    pass
        deadline = time.monotonic() + wait_s
        while any(_pid_running(pid) for pid in pids) and time.monotonic() < deadline:
            time.sleep(0.05)

    send(signal.SIGTERM, timeout)
    send(signal.SIGKILL, 2.0)
    alive = [pid for pid in pids if _pid_running(pid)]
    if alive:
        log.error("pool worker(s) %s did not exit", alive)
    return not alive


def _exit_when_orphaned(parent: int) -> None:
    while True:
        time.sleep(ORPHAN_CHECK_S)
        if os.getppid() != parent:
            os._exit(3)


def _worker_init(nice: int) -> None:
    """Pool worker start-up.

    * The worker exits when its server process dies (``kill -9`` included):
      a pool worker would otherwise outlive it, idle forever on its queue
      (attempt fencing already stops the job it was running as soon as the
      restarted server re-claims it).
    * ``nice`` > 0 lets tracking take only the CPU that the HTTP side leaves
      (``--worker-nice``; on a machine shared with other work it also yields
      to that).
    """
    threading.Thread(target=_exit_when_orphaned, args=(os.getppid(),), name="orphan-watch", daemon=True).start()
    # Ctrl-C in a terminal reaches the whole process group: the server stops its workers
    # itself (and re-queues their jobs), a worker must not die of it mid-job first
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if nice:
        try:
            os.nice(int(nice))
        except OSError:
            pass


def _warm() -> None:
    """Import what jobs need (numpy, OpenCV, SciPy, matplotlib) before the first job arrives."""
    import engine.orders.analysis  # noqa: F401
    import engine.tacho.pipeline  # noqa: F401
    import engine.plots.tacho  # noqa: F401
    import engine.plots.orders  # noqa: F401
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401


class Runner:
    """Owns the process pool. Exactly one runner per data dir runs jobs: it
    holds an exclusive ``flock`` on ``lock_path`` (released by the kernel when
    its process dies). Another server process on the same data dir (e.g.
    ``uvicorn --workers 2``) keeps a standby runner that takes over the pool
    when the owner's lock goes away. On taking ownership the runner re-queues
    orphans: jobs left ``running`` under another owner's lease."""

    def __init__(self, store: Store, jobs_dir: str, workers: int = 1, poll_s: float = 0.2,
                 lock_path: str | None = None, worker_nice: int = 0, backend=None):
        self.store = store
        #: None: jobs run on a local process pool; a :class:`service.executors.DaskBackend`: on a Dask cluster
        self.backend = backend
        self.worker_nice = int(worker_nice)
        self.jobs_dir = jobs_dir
        self.workers = max(1, int(workers))
        self.poll_s = poll_s
        self.lock_path = lock_path or os.path.join(os.path.dirname(os.path.abspath(store.db_path)), "runner.lock")
        self.owner_id = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._pool: ProcessPoolExecutor | ThreadPoolExecutor | None = None
        self._lock_fd: int | None = None
        self._running: dict[Future, dict] = {}
        self._last_beat = 0.0
        self.pool_rebuilds = 0

    # -- lifecycle --------------------------------------------------------
    def start(self) -> None:
        os.makedirs(self.jobs_dir, exist_ok=True)
        if not self._try_own():
            log.warning("another server owns the job runner of this data dir; standing by")
        self._thread = threading.Thread(target=self._loop, name="ordertrack-runner", daemon=True)
        self._thread.start()

    @property
    def owner(self) -> bool:
        return self._lock_fd is not None

    def _try_own(self) -> bool:
        if self._lock_fd is not None:
            return True
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            return False
        try:
            n = self.store.recover(self.owner_id)
            if n:
                log.warning("re-queued %d job(s) left running by a previous server", n)
            self._pool = self._new_pool()
            self._beat(force=True)
        except BaseException:
            os.close(fd)  # releases the flock for another try
            raise
        # publish ownership last: ``owner`` must never be seen without a pool
        self._lock_fd = fd
        return True

    def stop(self, timeout: float = 10.0) -> None:
        """Clean shutdown (SIGTERM / SIGINT of the server): claim nothing more, stop the
        pool's worker processes (a running job is abandoned, not waited for) and put
        the running jobs back in the queue. Their attempt is refunded (it was not the
        job's fault) once their worker is known to be dead; with a Dask backend, whose
        chunks may still run, the attempt counts."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        pool = self._pool
        procs = list((getattr(pool, "_processes", None) or {}).values()) if isinstance(pool, ProcessPoolExecutor) \
            else []
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        workers_gone = self.backend is None and _stop_processes(procs, WORKER_STOP_S)
        if self.backend is not None:
            self.backend.close()
        # Jobs still running go back to the queue for the next start.
        for job in self._running.values():
            if self.store.requeue(job["id"], job["attempts"], refund=workers_gone) and workers_gone:
                shutil.rmtree(attempt_dir(self.jobs_dir, job), ignore_errors=True)  # its number is reused
            log.warning("job %s went back to the queue (server shutdown)", job["id"])
        self._running.clear()
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    def wake(self) -> None:
        self._wake.set()

    def alive(self) -> bool:
        if self._thread is None or not self._thread.is_alive():
            return False
        if self.owner:
            return self._pool is not None
        _, age = self.store.runner_heartbeat()  # standby: is the owner alive?
        return age is not None and age < STALE_S

    def not_ready_reason(self) -> str | None:
        """Why jobs cannot run now although the runner is alive (the Dask scheduler is unreachable), or None."""
        if self.backend is None or not self.owner:
            return None
        return self.backend.not_ready_reason()

    def _new_pool(self) -> ProcessPoolExecutor | ThreadPoolExecutor:
        if self.backend is not None:  # jobs are driven from threads here; their chunks run on the cluster
            pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="ordertrack-job")
            pool.submit(_warm)
            return pool
        pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_init, initargs=(self.worker_nice,))
        for _ in range(self.workers):  # start the workers now, not on the first job
            try:
                pool.submit(_warm)
            except BrokenProcessPool:
                break
        return pool

    def _beat(self, force: bool = False) -> None:
        t = time.monotonic()
        if force or t - self._last_beat >= HEARTBEAT_S:
            self._last_beat = t
            self.store.heartbeat(self.owner_id)

    # -- loop -------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                if not self._try_own():
                    self._stop.wait(1.0)
                    continue
                self._beat()
                self._step()
            except Exception:  # never let the runner thread die
                log.error("runner step failed:\n%s", traceback.format_exc())
                time.sleep(1.0)

    def _step(self) -> None:
        # With a Dask backend, no job is claimed while the scheduler is unreachable: they wait queued.
        can_claim = self.backend is None or self.backend.connect()
        while can_claim and len(self._running) < self.workers and not self._stop.is_set():
            job = self.store.claim(self.owner_id)
            if job is None:
                break
            try:
                extra = () if self.backend is None else (self.backend,)
                fut = self._pool.submit(run_job, self.store.db_path, job, self.jobs_dir, *extra)
            except BrokenProcessPool:
                self.store.requeue(job["id"], job["attempts"])
                self._rebuild()
                return
            self._running[fut] = job
        if not self._running:
            self._wake.wait(self.poll_s)
            self._wake.clear()
            return
        done, _ = wait(list(self._running), timeout=self.poll_s, return_when=FIRST_COMPLETED)
        broken = False
        for fut in done:
            job = self._running.pop(fut)
            try:
                out = fut.result()
            except BrokenProcessPool:
                broken = True
                self._worker_died(job)
                continue
            except Exception as exc:
                out = {"status": JobStatus.FAILED, "error": _error("internal-error", "Internal error",
                                                                  f"{type(exc).__name__}: {exc}", 500)}
            if out["status"] == STALE:
                log.warning("job %s attempt %d was fenced out by a newer attempt", job["id"], job["attempts"])
                continue
            if out["status"] == REQUEUE:
                self.store.requeue(job["id"], job["attempts"])
                continue
            ok = self.store.finish(job["id"], out["status"], attempt=job["attempts"], error=out.get("error"),
                                   result_path=out.get("result_path"), plot_path=out.get("plot_path"),
                                   overlay_path=out.get("overlay_path"), quality=out.get("quality"))
            if ok and out["status"] == JobStatus.SUCCEEDED:
                self._drop_other_attempts(job)
        if broken:
            # Every other in-flight job on the broken pool died with it.
            for fut, job in list(self._running.items()):
                self._running.pop(fut)
                self._worker_died(job)
            self._rebuild()

    def _drop_other_attempts(self, job: dict) -> None:
        keep = os.path.basename(attempt_dir(self.jobs_dir, job))
        base = os.path.join(self.jobs_dir, job["id"])
        try:
            names = os.listdir(base)
        except OSError:
            return
        for name in names:
            if name != keep and name.startswith("a") and name[1:].isdigit():
                shutil.rmtree(os.path.join(base, name), ignore_errors=True)

    def _worker_died(self, job: dict) -> None:
        if job["attempts"] >= MAX_ATTEMPTS:
            self.store.finish(job["id"], JobStatus.FAILED, attempt=job["attempts"], error=_error(
                "worker-died", "Worker process died",
                f"the worker process died {job['attempts']} times while running this job", 500))
        else:
            log.warning("worker died running job %s (attempt %d); re-queued", job["id"], job["attempts"])
            self.store.requeue(job["id"], job["attempts"])

    def _rebuild(self) -> None:
        try:
            self._pool.shutdown(wait=False, cancel_futures=True)
        except Exception:
            pass
        self._pool = self._new_pool()
        self.pool_rebuilds += 1
