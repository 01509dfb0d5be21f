"""The job runner: one thread in the server process owning one process pool.

The runner claims queued jobs from the store and runs :func:`run_job` on a
``spawn`` :class:`~concurrent.futures.ProcessPoolExecutor`. The worker writes
its progress straight into SQLite (its own connection) and its result JSON to a
temp file that is then renamed. A dead worker (``BrokenProcessPool``) rebuilds
the pool and re-queues the job; after ``MAX_ATTEMPTS`` the job fails.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from .store import Store

log = logging.getLogger("ordertrack.runner")

MAX_ATTEMPTS = 2
PROGRESS_INTERVAL_S = 0.25


class Cancelled(Exception):
    pass


def _write_atomic(path: str, text: str) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _error(slug: str, title: str, detail: str, status: int = 422) -> dict:
    from .problems import problem_body

    return problem_body(status, detail, slug=slug, title=title)


def run_job(db_path: str, job: dict, jobs_dir: str) -> dict:
    """Run one job inside a pool process; returns the finish fields for the store."""
    store = Store(db_path)
    job_id = job["id"]
    out_dir = os.path.join(jobs_dir, job_id)
    os.makedirs(out_dir, exist_ok=True)
    last = [0.0]

    def progress(done: int, total: int) -> None:
        t = time.monotonic()
        if t - last[0] < PROGRESS_INTERVAL_S and done < total:
            return
        last[0] = t
        if store.progress(job_id, done, total):
            raise Cancelled()

    from engine.errors import InputError, TrackingError

    try:
        if job["kind"] == "video":
            from engine.models import TrackParams
            from engine.pipeline import track_video
            from engine.plots import plot_ias

            params = TrackParams(**job["params"])
            result = track_video(job["input_path"], params, workers=1, progress=progress)
            if result.meta.video is not None:
                result.meta.video = job.get("input_filename") or result.meta.video
            result_path = os.path.join(out_dir, "result.json")
            _write_atomic(result_path, result.model_dump_json())
            plot_path = os.path.join(out_dir, "plot.png")
            plot_ias(result, plot_path + ".tmp.png")
            os.replace(plot_path + ".tmp.png", plot_path)
        else:
            raise InputError(f"unknown job kind {job['kind']!r}")
    except Cancelled:
        return {"status": "cancelled", "error": None}
    except InputError as exc:
        return {"status": "failed", "error": _error("input-error", "Input cannot be processed", str(exc))}
    except TrackingError as exc:
        return {"status": "failed", "error": _error("tracking-failed", "Tracking failed", str(exc))}
    except Exception as exc:  # a bug: report it on the job, keep the worker alive
        log.error("job %s crashed:\n%s", job_id, traceback.format_exc())
        return {"status": "failed",
                "error": _error("internal-error", "Internal error", f"{type(exc).__name__}: {exc}", 500)}
    return {"status": "succeeded", "error": None, "result_path": result_path, "plot_path": plot_path}


class Runner:
    def __init__(self, store: Store, jobs_dir: str, workers: int = 1, poll_s: float = 0.2):
        self.store = store
        self.jobs_dir = jobs_dir
        self.workers = max(1, int(workers))
        self.poll_s = poll_s
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._pool: ProcessPoolExecutor | None = None
        self._running: dict[Future, dict] = {}
        self.pool_rebuilds = 0

    # -- lifecycle --------------------------------------------------------
    def start(self) -> None:
        os.makedirs(self.jobs_dir, exist_ok=True)
        n = self.store.recover()
        if n:
            log.warning("re-queued %d job(s) left running by a previous server", n)
        self._pool = self._new_pool()
        self._thread = threading.Thread(target=self._loop, name="ordertrack-runner", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        # Jobs still running go back to the queue for the next start.
        for job in self._running.values():
            self.store.requeue(job["id"])
        self._running.clear()

    def wake(self) -> None:
        self._wake.set()

    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and self._pool is not None

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"))

    # -- loop -------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._step()
            except Exception:  # never let the runner thread die
                log.error("runner step failed:\n%s", traceback.format_exc())
                time.sleep(1.0)

    def _step(self) -> None:
        while len(self._running) < self.workers and not self._stop.is_set():
            job = self.store.claim()
            if job is None:
                break
            try:
                fut = self._pool.submit(run_job, self.store.db_path, job, self.jobs_dir)
            except BrokenProcessPool:
                self.store.requeue(job["id"])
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
                out = {"status": "failed", "error": _error("internal-error", "Internal error",
                                                          f"{type(exc).__name__}: {exc}", 500)}
            self.store.finish(job["id"], out["status"], error=out.get("error"),
                              result_path=out.get("result_path"), plot_path=out.get("plot_path"))
        if broken:
            # Every other in-flight job on the broken pool died with it.
            for fut, job in list(self._running.items()):
                self._running.pop(fut)
                self._worker_died(job)
            self._rebuild()

    def _worker_died(self, job: dict) -> None:
        if job["attempts"] >= MAX_ATTEMPTS:
            self.store.finish(job["id"], "failed", error=_error(
                "worker-died", "Worker process died",
                f"the worker process died {job['attempts']} times while running this job", 500))
        else:
            log.warning("worker died running job %s (attempt %d); re-queued", job["id"], job["attempts"])
            self.store.requeue(job["id"])

    def _rebuild(self) -> None:
        try:
            self._pool.shutdown(wait=False, cancel_futures=True)
        except Exception:
            pass
        self._pool = self._new_pool()
        self.pool_rebuilds += 1
