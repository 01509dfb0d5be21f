"""The job runner: one thread in the server process owning one process pool.

The runner claims queued jobs from the store (as many at once as the pool has
workers) and runs :func:`run_job` for each; the job's module
(:data:`service.jobs.JOBS`) does the work, writes its result files into the
attempt's folder and its progress into SQLite.

* A job that splits into several tasks (a video of several chunks) is driven
  from a thread of this process: its chunk tasks (and calibration's fits, the
  writing of its plot; the polar method's one task if ``auto`` picks it) go
  to the :class:`~service.pool.LocalPool`, which shares its ``spawn`` workers
  out among the running jobs chunk by chunk. One job alone uses every worker,
  as ``ordertrack track --workers N`` does, and gives the same result.
* Any other job (a video of one chunk, the polar method, an order analysis)
  runs on the pool in one piece, as one task.

A worker that dies (``BrokenProcessPool``) re-queues the job whose task it
ran (and any other job with a task on the pool at that moment: they all fail
with it); after ``MAX_ATTEMPTS`` the job fails. The pool starts new workers.

With a Dask backend (:mod:`service.executors`, ``ORDERTRACK_EXECUTOR=dask``)
every job is driven from a thread of this process and the chunk tasks run on
the cluster. The runner claims no job while the scheduler is unreachable
(``/readyz`` says why); a job whose scheduler is lost mid-run goes back to the
queue.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import socket
import threading
import time
import traceback
import uuid
from concurrent.futures import FIRST_COMPLETED, CancelledError, Executor, Future, ThreadPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from .pool import ChunkStopped, LocalPool, PoolClosed, warm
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
    write (a result file's :class:`~service.jobs.base.CannotWrite` keeps it as its cause, and
    its errno: written on a pool worker, it comes back without its cause), or SQLite's
    "database or disk is full"."""
    import errno
    import sqlite3

    from .jobs.base import CannotWrite

    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, (OSError, CannotWrite)) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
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


class _JobWatch(Executor):
    """A chunked job's executor: it forwards to the local pool's or the Dask cluster's and keeps
    the job's task futures.

    The engine reports progress only when a chunk finishes, so a cancel request (or a
    fence-out: the job is no longer at this attempt) would wait for the running chunks.
    This watch looks every ``PROGRESS_INTERVAL_S`` instead. On the local pool it writes
    the frames the running chunks have tracked so far (their lanes, see
    :mod:`service.pool`) with the job's chunks, and the store's answer says whether to
    stop; with Dask it reads the job's row. To stop, it cancels the job's task futures
    (Dask releases their tasks; the local pool drops the queued ones and stops the
    running ones at their next frame)."""

    def __init__(self, inner: Executor, store: Store, job: dict, report=None):
        self._inner = inner
        self._store = store
        self._job_id = job["id"]
        self._attempt = int(job.get("attempts") or 0)
        #: ``report(done, chunks) -> stop?`` (the local pool's lanes), else None
        self._report = report if hasattr(inner, "frames_done") else None
        self._futures: list[Future] = []
        self._lock = threading.Lock()
        self.fired = threading.Event()
        self._done = threading.Event()
        threading.Thread(target=self._watch, name=f"job-watch-{self._job_id}", daemon=True).start()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        fut = self._inner.submit(fn, *args, **kwargs)
        with self._lock:
            self._futures.append(fut)
        if self.fired.is_set():
            fut.cancel()
        return fut

    def _must_stop(self) -> bool:
        if self._report is not None:
            return self._report(self._inner.frames_done(), self._inner.chunks())
        row = self._store.get(self._job_id)
        return row is None or bool(row.get("cancel_requested")) or row["status"] != JobStatus.RUNNING \
            or int(row.get("attempts") or 0) != self._attempt

    def _watch(self) -> None:
        while not self._done.wait(PROGRESS_INTERVAL_S):
            try:
                stop = self._must_stop()
            except Exception:  # a busy store: look again next time
                continue
            if stop:
                self.fired.set()
                self.cancel_all()
                return

    def cancel_all(self) -> None:
        with self._lock:
            futs = list(self._futures)
        for fut in futs:
            fut.cancel()
        if hasattr(self._inner, "stop"):  # the local pool: its running tasks too
            self._inner.stop()

    def stop(self) -> None:
        self._done.set()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self.stop()


#: The qualified names of the engine's tasks that track frames (what a job's ``chunks`` lists).
CHUNK_TASKS = ("engine.tacho.chunks.chunk_task", "engine.tacho.pipeline.polar_task")


def run_job(db_path: str, job: dict, jobs_dir: str, backend=None, pool: LocalPool | None = None) -> dict:
    """Run one attempt of a job inside a pool process, or from a thread of the server with
    a Dask ``backend`` or (a chunked job) the local ``pool`` for its chunk tasks; returns
    the finish fields for the store.

    ``{"status": STALE}`` means the run was fenced out (the job is no
    longer at this attempt): the caller must not touch the job.
    ``{"status": REQUEUE}``: the Dask scheduler was lost; the job goes back to the queue.
    ``BrokenProcessPool`` is raised: a pool worker died under one of the job's tasks.
    """
    store = Store(db_path)
    job_id = job["id"]
    attempt = int(job.get("attempts") or 0)
    out_dir = attempt_dir(jobs_dir, job)
    last = [0.0]
    # the engine (a chunk done) and the watch (frames of the running chunks) both report:
    # the store gets the larger count, so that progress never goes back
    seen = {"done": 0, "total": int(job.get("progress_total") or 0)}
    seen_lock = threading.Lock()

    def report(done: int, total: int | None = None, chunks: list | None = None) -> bool:
        with seen_lock:
            seen["done"] = done = max(int(done), seen["done"])
            if total is not None and total > 0:
                seen["total"] = int(total)
            total = max(seen["total"], done)
        return store.progress(job_id, done, total, attempt, chunks=chunks)

    def progress(done: int, total: int) -> None:
        t = time.monotonic()
        if t - last[0] < PROGRESS_INTERVAL_S and done < total:
            return
        last[0] = t
        if report(done, total):
            raise Cancelled()

    def failed(slug: str, title: str, detail: str, status: int = 422) -> dict:
        return {"status": JobStatus.FAILED, "error": _error(slug, title, public_detail(detail, job, jobs_dir), status)}

    from engine.errors import InputError, TrackingError

    from .jobs import JOBS, JobRun

    watch = local = None
    try:
        os.makedirs(out_dir, exist_ok=True)
        module = JOBS.get(job["kind"])
        if module is None:
            raise InputError(f"unknown job kind {job['kind']!r}")
        executor, local_ex, workers = None, None, 1
        if backend is not None and module.CHUNKED:  # the chunks run on the cluster
            watch = executor = _JobWatch(backend.executor(), store, job)
            workers = backend.parallelism()
        elif pool is not None and module.CHUNKED:  # the chunks run on the local pool, shared with other jobs
            local = pool.executor(f"{job_id}/a{attempt}", CHUNK_TASKS)
            watch = executor = _JobWatch(local, store, job, report=lambda done, chunks: report(done, chunks=chunks))
            # calibration's fits carry ROI frames and the outputs are files here: fine on this machine's
            # pool, not on a cluster
            local_ex, workers = watch, pool.workers
        run = JobRun(id=job_id, params=job["params"], input_path=job["input_path"],
                     input_filename=job.get("input_filename"), jobs_dir=jobs_dir, out_dir=out_dir,
                     progress=progress, options=job.get("options") or {}, executor=executor, workers=workers,
                     local_executor=local_ex)
        try:
            files = module.run_job(run)
        except (CancelledError, ChunkStopped):
            if watch is not None and watch.fired.is_set():  # our own cancel, not a lost scheduler's
                raise Cancelled() from None
            raise
        finally:
            if watch is not None:
                watch.stop()
            if local is not None:
                # nothing of the job may run on after it (an error, a cancel): then its chunks as they ended
                local.stop()
                local.wait_stopped(WORKER_STOP_S)
                local.close()
                try:
                    report(local.frames_done(), chunks=local.chunks())
                except Exception:  # the finish below says how the job ended; this is detail
                    pass
    except Cancelled:
        if not store.is_current(job_id, attempt):
            return {"status": STALE}
        return {"status": JobStatus.CANCELLED, "error": None}
    except InputError as exc:
        from .api.problems import input_error_detail

        return failed("input-error", "Input cannot be processed", input_error_detail(exc, job["kind"]))
    except TrackingError as exc:
        return failed("tracking-failed", "Tracking failed", str(exc))
    except BrokenProcessPool:
        raise  # a worker died under one of its tasks: the runner re-queues the job
    except PoolClosed:
        return {"status": REQUEUE, "error": None}  # the server stops: the job goes back to the queue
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


#: A clean shutdown gives each pool worker this long to exit on SIGTERM before it is killed.
WORKER_STOP_S = 5.0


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
        #: the local executor's process pool (None with a Dask backend, and until this runner owns the data dir)
        self._pool: LocalPool | None = None
        #: the threads that drive chunked jobs (every job, with Dask): their tasks run on the pool or the cluster
        self._drivers: ThreadPoolExecutor | None = None
        self._drivers_warm = False
        self._lock_fd: int | None = None
        self._running: dict[Future, dict] = {}
        self._last_beat = 0.0

    @property
    def pool_rebuilds(self) -> int:
        """How often the pool started new workers after one died."""
        return self._pool.rebuilds if self._pool is not None else 0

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
            self._start_pools()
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
        job's fault) once nothing of it runs any more: its workers are dead and its
        driver thread has returned (its tasks failed with the pool, so it does at once
        unless it is between two of them, e.g. drawing its plot). With a Dask backend,
        whose chunks may still run, the attempt counts."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        workers_gone = False
        if self._pool is not None:
            workers_gone = self._pool.close(WORKER_STOP_S)
        if self.backend is not None:
            self.backend.close()
        if self._drivers is not None:
            wait(list(self._running), timeout=WORKER_STOP_S)
            self._drivers.shutdown(wait=False, cancel_futures=True)
        # Jobs still running go back to the queue for the next start.
        for fut, job in self._running.items():
            refund = workers_gone and fut.done()
            if self.store.requeue(job["id"], job["attempts"], refund=refund) and refund:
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
            return self._drivers is not None
        _, age = self.store.runner_heartbeat()  # standby: is the owner alive?
        return age is not None and age < STALE_S

    def not_ready_reason(self) -> str | None:
        """Why jobs cannot run now although the runner is alive (the Dask scheduler is unreachable), or None."""
        if self.backend is None or not self.owner:
            return None
        return self.backend.not_ready_reason()

    def _start_pools(self) -> None:
        self._drivers = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="ordertrack-job")
        if self.backend is None:
            self._pool = LocalPool(self.workers, self.worker_nice)
        else:  # every job is driven from here: import the engine now, before the first job needs it
            self._warm_drivers()

    def _warm_drivers(self) -> None:
        """The drivers import the engine here (the chunk grid, ROI, assembly): about 160 MB and
        two seconds of CPU in the server, so the local executor pays them only once a video job
        comes (the first one waits for them; order jobs never need them)."""
        if not self._drivers_warm:
            self._drivers_warm = True
            self._drivers.submit(warm)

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
            self._running[self._submit(job)] = job
        if not self._running:
            self._wake.wait(self.poll_s)
            self._wake.clear()
            return
        done, _ = wait(list(self._running), timeout=self.poll_s, return_when=FIRST_COMPLETED)
        for fut in done:
            job = self._running.pop(fut)
            try:
                out = fut.result()
            except BrokenProcessPool:
                # a worker died under one of the job's tasks; every other job with a task on the pool
                # then is told so by its own task, and the pool starts new workers for the rest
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

    def _submit(self, job: dict) -> Future:
        """Start one attempt. A job that splits into several tasks (a video of several chunks;
        any chunked job, with Dask) is driven from a thread here; any other runs on the pool
        in one piece, as one task: driving it from here would only add the server's work (tens
        of small tasks) to an upload that has nothing to share out."""
        from .jobs import JOBS

        module = JOBS.get(job["kind"])
        if self.backend is not None:
            return self._drivers.submit(run_job, self.store.db_path, job, self.jobs_dir, self.backend)
        if module is not None and module.CHUNKED:
            # how many tasks it splits into is the engine's to say (its chunk grid): asked in a
            # driver thread, which imports the engine, not in this loop
            self._warm_drivers()
            return self._drivers.submit(self._split_or_whole, job, module)
        return self._pool.submit(f"{job['id']}/a{job['attempts']}", run_job, self.store.db_path, job, self.jobs_dir)

    def _split_or_whole(self, job: dict, module) -> dict:
        """(a driver thread) Drive a job that splits into several tasks from here; run any other on
        the pool in one piece and wait for it."""
        try:
            split = module.n_tasks(job["params"], int(job.get("progress_total") or 0)) > 1
        except Exception:  # bad params: the job itself reports them
            split = False
        if split:
            return run_job(self.store.db_path, job, self.jobs_dir, None, self._pool)
        return self._pool.submit(f"{job['id']}/a{job['attempts']}", run_job, self.store.db_path, job,
                                 self.jobs_dir).result()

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
