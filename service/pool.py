"""The local executor: one ``spawn`` process pool shared out among the running jobs, task by task.

The runner's :class:`LocalPool` runs every task of the local executor: the chunk
tasks of a video job (``engine.tacho.pipeline.chunk_task``, the polar method's one
``polar_task``, calibration's candidate fits), which the job's driver thread in
the server submits through its own :class:`JobExecutor` (as a Dask job's go to
the cluster), and an order job as one task.

Fair: the pool never holds more tasks than it has workers. The others wait in
one queue per job here, and each time a worker frees up it goes to the job
that holds the fewest workers at that moment (ties: the job served longest
ago, a newcomer first). So one job alone gets every worker, like ``ordertrack
track --workers N``; a second job gets the next free worker, and its chunks
run between the first one's instead of after them. Fair means an equal share
of the workers, decided chunk by chunk (a chunk is not preempted, so a 4K
chunk holds its worker longer than a 360p one).

Each running task has a *lane*: shared memory (one slot per worker) where its
worker puts its pid and counts the frames the task tracks (through the
engine's frame counter, :func:`engine.tacho.chunks.init_worker`, which the
chunk tasks add every frame to), and where it reads a stop flag at every
frame. So the driver reports the job's progress frame by frame while its
chunks run elsewhere, and a cancelled job's running chunks end at their next
frame instead of tracking on to the end of their range.

A worker that dies (killed, out of memory) breaks the whole
``ProcessPoolExecutor``: the tasks then running fail with ``BrokenProcessPool``
(their jobs go back to the queue, see :mod:`service.runner`), the pool starts
new workers, and the tasks still queued run on them.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections import deque
from concurrent.futures import Executor, Future, InvalidStateError, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

log = logging.getLogger("ordertrack.pool")

#: A pool worker whose server died exits within this many seconds.
ORPHAN_CHECK_S = 1.0


class ChunkStopped(Exception):
    """Raised inside a worker, at the next frame, by a task whose job stopped it (cancelled, fenced out)."""


class PoolClosed(Exception):
    """The pool was shut down (the server stops) before or while the task ran."""


class TaskState:
    """What became of a task (the values the API shows for a job's chunks)."""

    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"
    STOPPED = "stopped"


# -- the worker side ---------------------------------------------------------------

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


def stop_processes(procs: list, timeout: float) -> bool:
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


def worker_init(nice: int) -> None:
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


def warm() -> None:
    """Import what jobs need (numpy, OpenCV, SciPy, numba, matplotlib) before the first job arrives.

    Then ``gc.freeze()``: what was just imported lives as long as the process, and the
    garbage collector stops walking it. Those imports hold about 110 000 objects, which
    made every full collection of the server (where the drivers of video jobs import
    them too) take 150 ms instead of 20: pauses that the status latency showed.
    """
    import gc

    import engine.orders.analysis  # noqa: F401
    import engine.tacho.pipeline  # noqa: F401
    import engine.plots.tacho  # noqa: F401
    import engine.plots.orders  # noqa: F401
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401

    gc.freeze()


class _Lanes:
    """One slot per worker in shared memory: the running task's pid, its frames so far, its stop flag.
    Each slot has one writer at a time (the worker running the slot's task; the parent only
    before the task starts and for the stop flag), so no lock: the parent reads whole int64s."""

    def __init__(self, ctx, n: int):
        self.pid = ctx.RawArray("q", n)
        self.frames = ctx.RawArray("q", n)
        self.stop = ctx.RawArray("b", n)


_LANES: _Lanes | None = None  # a worker's view of its pool's lanes (set by _init)


def _init(nice: int, lanes: _Lanes) -> None:
    global _LANES
    worker_init(nice)
    _LANES = lanes


class _LaneCounter:
    """The frame counter a task's engine code counts into (``engine.tacho.chunks.init_worker``
    takes anything with ``get_lock()`` and ``value``, as a ``multiprocessing.Value``): each
    frame lands in the task's lane, and a set stop flag ends the task there."""

    def __init__(self, lane: int):
        self._lane = lane
        self._lock = threading.Lock()  # one task per worker process: no other process writes the slot

    def get_lock(self):
        return self._lock

    @property
    def value(self) -> int:
        return _LANES.frames[self._lane]

    @value.setter
    def value(self, v: int) -> None:
        _LANES.frames[self._lane] = v
        if _LANES.stop[self._lane]:
            raise ChunkStopped()


def _lane_task(lane: int, fn, args: tuple, kwargs: dict):
    """What a pool worker runs: ``fn(*args, **kwargs)`` with its frames counted into ``lane``."""
    from engine.tacho.chunks import init_worker

    _LANES.pid[lane] = os.getpid()
    if _LANES.stop[lane]:
        raise ChunkStopped()
    init_worker(_LaneCounter(lane))
    try:
        return fn(*args, **kwargs)
    finally:
        init_worker(None)


# -- the server side ---------------------------------------------------------------

@dataclass(eq=False)
class _Task:
    key: str  # the job (attempt) it belongs to
    fn: object
    args: tuple
    kwargs: dict
    future: Future = field(default_factory=Future)  # what the submitter holds
    state: str = TaskState.QUEUED
    lane: int | None = None
    lanes: _Lanes | None = None  # the pool generation it ran on
    pid: int = 0
    frames: int = 0

    def live_frames(self) -> int:
        if self.state == TaskState.RUNNING and self.lanes is not None:
            return int(self.lanes.frames[self.lane])
        return self.frames

    def live_pid(self) -> int:
        if self.state == TaskState.RUNNING and self.lanes is not None:
            return int(self.lanes.pid[self.lane])
        return self.pid


class LocalPool:
    """``workers`` spawn processes and the queues of the jobs' tasks (see the module's doc)."""

    def __init__(self, workers: int, nice: int = 0):
        self.workers = max(1, int(workers))
        self.nice = int(nice)
        self._ctx = multiprocessing.get_context("spawn")
        self._cond = threading.Condition()
        self._queues: dict[str, deque[_Task]] = {}  # per job, in submission order
        self._running: dict[int, _Task] = {}  # lane -> task
        self._held: dict[str, int] = {}  # job -> tasks running
        self._served: dict[str, int] = {}  # job -> when it last got a worker (kept while its executor is open)
        self._open: set[str] = set()  # jobs with an open JobExecutor
        self._clock = itertools.count()
        self._broken = False
        self._closed = False
        #: pools started anew after a worker died
        self.rebuilds = 0
        self._ppe, self._lanes = self._start()
        self._thread = threading.Thread(target=self._dispatch, name="ordertrack-pool", daemon=True)
        self._thread.start()

    def _start(self) -> tuple[ProcessPoolExecutor, _Lanes]:
        lanes = _Lanes(self._ctx, self.workers)
        ppe = ProcessPoolExecutor(max_workers=self.workers, mp_context=self._ctx, initializer=_init,
                                  initargs=(self.nice, lanes))
        for _ in range(self.workers):  # start the workers now, not on the first job
            try:
                ppe.submit(warm)
            except BrokenProcessPool:
                break
        return ppe, lanes

    def processes(self) -> list:
        """The current worker processes (``multiprocessing.Process``)."""
        return list((getattr(self._ppe, "_processes", None) or {}).values())

    # -- what jobs call ----------------------------------------------------------
    def executor(self, key: str, chunk_tasks: tuple[str, ...] = ()) -> JobExecutor:
        """A job's executor; ``chunk_tasks``: the qualified names of the task functions that
        track frames (what :meth:`JobExecutor.chunks` lists)."""
        with self._cond:
            self._open.add(key)
        return JobExecutor(self, key, chunk_tasks)

    def _forget(self, key: str) -> None:
        """(under the lock) Drop an idle job's record; one whose executor is open keeps its turn."""
        if key not in self._open and key not in self._queues and key not in self._held:
            self._served.pop(key, None)

    def close_executor(self, key: str) -> None:
        with self._cond:
            self._open.discard(key)
            self._forget(key)

    def submit(self, key: str, fn, /, *args, **kwargs) -> Future:
        """Queue ``fn(*args, **kwargs)`` as a task of job ``key``."""
        return self._submit(key, fn, args, kwargs).future

    def _submit(self, key: str, fn, args: tuple, kwargs: dict) -> _Task:
        task = _Task(key, fn, args, kwargs)
        with self._cond:
            if self._closed:
                raise PoolClosed("the server is shutting down")
            self._queues.setdefault(key, deque()).append(task)
            self._cond.notify_all()
        return task

    def stop_tasks(self, tasks: list[_Task]) -> None:
        """Queued tasks are dropped; running ones stop at their next frame."""
        with self._cond:
            for task in tasks:
                if task.state == TaskState.QUEUED:
                    task.state = TaskState.STOPPED  # _pick drops it
                    if not task.future.cancel():  # handed to a broken pool once, so "running" already
                        try:
                            task.future.set_exception(ChunkStopped())
                        except InvalidStateError:
                            pass
                elif task.state == TaskState.RUNNING and task.lanes is not None:
                    task.lanes.stop[task.lane] = 1
            self._cond.notify_all()

    # -- the dispatcher ---------------------------------------------------------
    def _pick(self) -> _Task | None:
        """The next task (under the lock): the first queued task of the job holding the fewest workers."""
        best, best_rank = None, None
        for key in list(self._queues):
            queue = self._queues[key]
            while queue and (queue[0].state == TaskState.STOPPED or queue[0].future.cancelled()):  # dropped
                queue.popleft()
            if not queue:
                del self._queues[key]
                continue
            rank = (self._held.get(key, 0), self._served.get(key, -1))
            if best_rank is None or rank < best_rank:
                best, best_rank = key, rank
        if best is None:
            return None
        task = self._queues[best].popleft()
        if not self._queues[best]:
            del self._queues[best]
        return task

    def _dispatch(self) -> None:
        while True:
            with self._cond:
                while not self._closed and (len(self._running) >= self.workers or not self._queues
                                            or (self._broken and self._running)):
                    self._cond.wait()
                if self._closed:
                    return
                rebuild = self._broken  # no task of the broken pool is left running
            if rebuild:
                self._rebuild()
                continue
            with self._cond:
                task = self._pick()
                # (a task handed back by a broken pool is "running" already)
                if task is None or not (task.future.running() or task.future.set_running_or_notify_cancel()):
                    continue
                lane = min(set(range(self.workers)) - set(self._running))
                lanes, ppe = self._lanes, self._ppe
                lanes.pid[lane], lanes.frames[lane], lanes.stop[lane] = 0, 0, 0
                task.lane, task.lanes, task.state = lane, lanes, TaskState.RUNNING
                self._running[lane] = task
                self._held[task.key] = self._held.get(task.key, 0) + 1
                self._served[task.key] = next(self._clock)
            # (never call into the ProcessPoolExecutor holding the lock: its thread runs our callbacks)
            try:
                inner = ppe.submit(_lane_task, lane, task.fn, task.args, task.kwargs)
            except BrokenProcessPool:
                self._finished(task, ppe, exc=None, requeue=True)
                continue
            except RuntimeError as exc:  # shut down meanwhile
                self._finished(task, ppe, exc=PoolClosed(str(exc)))
                continue
            inner.add_done_callback(lambda f, task=task, ppe=ppe: self._inner_done(task, ppe, f))

    def _inner_done(self, task: _Task, ppe: ProcessPoolExecutor, inner: Future) -> None:
        if inner.cancelled():
            self._finished(task, ppe, exc=PoolClosed("the server is shutting down"))
            return
        exc = inner.exception()
        if exc is None:
            self._finished(task, ppe, exc=None, value=inner.result())
        else:
            self._finished(task, ppe, exc=exc)

    def _finished(self, task: _Task, ppe, exc: BaseException | None, value=None, requeue: bool = False) -> None:
        with self._cond:
            if task.lanes is not None:
                task.pid, task.frames = int(task.lanes.pid[task.lane]), int(task.lanes.frames[task.lane])
            if self._running.get(task.lane) is task:
                del self._running[task.lane]
            n = self._held.get(task.key, 1) - 1
            if n > 0:
                self._held[task.key] = n
            else:
                self._held.pop(task.key, None)
                self._forget(task.key)
            if isinstance(exc, BrokenProcessPool) or requeue:
                self._broken = self._broken or ppe is self._ppe
            if requeue and not self._closed:
                # the pool was already broken when it was handed the task: not the task's fault, it runs on the next
                task.state, task.lane, task.lanes = TaskState.QUEUED, None, None
                self._queues.setdefault(task.key, deque()).appendleft(task)
                self._cond.notify_all()
                return
            task.state = (TaskState.DONE if exc is None else
                          TaskState.STOPPED if isinstance(exc, (ChunkStopped, PoolClosed)) else TaskState.FAILED)
            self._cond.notify_all()
        try:
            if exc is None:
                task.future.set_result(value)
            else:
                task.future.set_exception(exc)
        except InvalidStateError:  # closed meanwhile: its submitter was told already
            pass

    def _rebuild(self) -> None:
        log.warning("a pool worker died; starting new workers")
        new = self._start()
        with self._cond:
            old = self._ppe
            self._ppe, self._lanes = new
            self._broken = False
            self.rebuilds += 1
        old.shutdown(wait=False, cancel_futures=True)

    # -- shutdown ---------------------------------------------------------------
    def close(self, timeout: float) -> bool:
        """Run nothing more: queued tasks fail with :class:`PoolClosed`, the workers get SIGTERM
        (then SIGKILL after ``timeout``), so running tasks fail with ``BrokenProcessPool``;
        True when every worker is gone."""
        with self._cond:
            self._closed = True
            queued = [t for q in self._queues.values() for t in q]
            self._queues.clear()
            ppe = self._ppe
            self._cond.notify_all()
        procs = self.processes()
        for task in queued:
            task.state = TaskState.STOPPED
            try:
                task.future.set_exception(PoolClosed("the server is shutting down"))
            except InvalidStateError:
                pass
        ppe.shutdown(wait=False, cancel_futures=True)
        return stop_processes(procs, timeout)


class JobExecutor(Executor):
    """One job's view of the :class:`LocalPool`: its tasks queue in the job's own line and
    are shared out with other jobs' (see the module's doc)."""

    def __init__(self, pool: LocalPool, key: str, chunk_tasks: tuple[str, ...] = ()):
        self._pool = pool
        self._key = key
        self._chunk_tasks = set(chunk_tasks)
        self._tasks: list[_Task] = []
        self._lock = threading.Lock()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        task = self._pool._submit(self._key, fn, args, kwargs)
        with self._lock:
            self._tasks.append(task)
        return task.future

    def _all(self) -> list[_Task]:
        with self._lock:
            return list(self._tasks)

    def frames_done(self) -> int:
        """Frames the job's tasks have tracked so far, running ones included."""
        return sum(t.live_frames() for t in self._all())

    def chunks(self) -> list[dict]:
        """The job's frame-tracking tasks that have started: each one's worker pid, frames and state."""
        out = []
        for t in self._all():
            if t.state == TaskState.QUEUED or t.lanes is None:
                continue
            if f"{getattr(t.fn, '__module__', '')}.{getattr(t.fn, '__qualname__', '')}" not in self._chunk_tasks:
                continue
            out.append({"worker_pid": t.live_pid(), "frames": t.live_frames(), "state": t.state})
        return out

    def stop(self) -> None:
        """Drop the job's queued tasks; its running ones stop at their next frame."""
        self._pool.stop_tasks(self._all())

    def wait_stopped(self, timeout: float) -> bool:
        """Wait (at most ``timeout``) until none of the job's tasks runs; True when none does."""
        deadline = time.monotonic() + timeout
        while any(t.state == TaskState.RUNNING for t in self._all()):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def close(self) -> None:
        """The job is over: the pool forgets it once nothing of it runs."""
        self._pool.close_executor(self._key)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if cancel_futures:
            self.stop()
