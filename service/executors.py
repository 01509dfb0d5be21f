"""Where a job's chunk tasks run, behind one ``concurrent.futures.Executor`` interface.

* ``local`` (default): the runner runs each job on its own ``spawn`` process
  pool worker; the job tracks its frames in that process.
* ``dask`` (``ORDERTRACK_EXECUTOR=dask``, ``ORDERTRACK_DASK_SCHEDULER=tcp://host:8786``):
  the runner drives each job from a thread of the server process and sends
  the job's chunk tasks (``engine.tacho.pipeline.chunk_task``: a path on the
  storage the workers share, a frame range, small per-frame records back) to
  the Dask cluster through ``distributed.Client.get_executor()``. Dask
  recomputes the chunks of a killed worker elsewhere (``retries`` on top for
  a chunk that raised); no frames or video bytes go through the scheduler.

``dask[distributed]`` is the optional extra ``ordertrack[dask]``; it is
imported only when the Dask executor is selected.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import CancelledError, Executor

log = logging.getLogger("ordertrack.executors")

#: Chunks per Dask worker thread: more than one so that a fast worker takes the slow one's tail.
DASK_CHUNKS_PER_THREAD = 2
#: Dask resubmits a chunk that raised this many times (a killed worker's chunks are recomputed anyway).
DASK_RETRIES = 2
#: How long a connection attempt to the scheduler may take.
CONNECT_TIMEOUT_S = 5.0


class SchedulerLost(Exception):
    """The Dask scheduler went away while a job was running (the job goes back to the queue)."""


class DaskBackend:
    """A lazily (re)connected ``distributed.Client`` and its ``concurrent.futures`` executor."""

    name = "dask"

    def __init__(self, address: str, retries: int = DASK_RETRIES, connect_timeout_s: float = CONNECT_TIMEOUT_S):
        self.address = address
        self.retries = int(retries)
        self.connect_timeout_s = connect_timeout_s
        self._client = None
        self._executor: Executor | None = None
        self._lock = threading.Lock()
        self.last_error: str | None = None
        self._next_try = 0.0

    # -- connection -------------------------------------------------------
    def connect(self) -> bool:
        """Connect if not connected (at most every few seconds); True when ready."""
        with self._lock:
            if self._connected():
                return True
            if time.monotonic() < self._next_try:
                return False
            self._drop()
            try:
                from distributed import Client

                client = Client(self.address, timeout=self.connect_timeout_s, set_as_default=False)
            except Exception as exc:  # OSError, TimeoutError, ImportError
                self.last_error = f"{type(exc).__name__}: {exc}"
                self._next_try = time.monotonic() + 2.0
                log.warning("Dask scheduler %s unreachable: %s", self.address, self.last_error)
                return False
            self._client = client
            self._executor = client.get_executor(retries=self.retries, pure=False)
            self.last_error = None
            log.info("connected to the Dask scheduler %s", self.address)
            return True

    def _connected(self) -> bool:
        return self._client is not None and self._client.status == "running"

    def ready(self) -> bool:
        return self._connected()

    def not_ready_reason(self) -> str | None:
        if self._connected():
            return None
        return f"the Dask scheduler {self.address} is unreachable" + (f" ({self.last_error})" if self.last_error else "")

    def _drop(self) -> None:
        if self._client is not None:
            try:
                self._client.close(timeout=2)
            except Exception:
                pass
        self._client = None
        self._executor = None

    def close(self) -> None:
        with self._lock:
            self._drop()

    # -- what a job uses ----------------------------------------------------
    def executor(self) -> Executor:
        if not self._connected():
            raise SchedulerLost(self.not_ready_reason())
        return self._executor

    def parallelism(self) -> int:
        """Chunks a job is split into: the cluster's worker threads times ``DASK_CHUNKS_PER_THREAD``."""
        try:
            threads = sum(self._client.nthreads().values())
        except Exception:
            threads = 1
        return max(1, threads) * DASK_CHUNKS_PER_THREAD

    def lost(self) -> bool:
        return not self._connected()

    # -- what a job's failure means ------------------------------------------
    def scheduler_lost(self, exc: BaseException) -> bool:
        """Whether ``exc`` ended a job because the scheduler went away (the job goes back to the queue):
        :class:`SchedulerLost`, a chunk future cancelled under it, or any error while it is gone."""
        return isinstance(exc, (SchedulerLost, CancelledError)) or self.lost()

    def worker_killed(self, exc: BaseException) -> bool:
        """Whether Dask gave up on a chunk that killed the workers it ran on (``distributed.KilledWorker``)."""
        from distributed.scheduler import KilledWorker  # installed: this backend is only made when it is

        return isinstance(exc, KilledWorker)


def make_backend(settings) -> DaskBackend | None:
    """``None`` for the local process pool; a :class:`DaskBackend` for ``executor == "dask"``."""
    if settings.executor == "local":
        return None
    if settings.executor == "dask":
        return DaskBackend(settings.dask_scheduler)
    raise ValueError(f"unknown executor {settings.executor!r}")
