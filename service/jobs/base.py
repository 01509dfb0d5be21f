"""What the job modules share: the worker's view of one attempt, and result files
written atomically (a reader never sees half a file)."""

from __future__ import annotations

import os
import threading
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Callable

#: ``progress(done, total)``; the worker's raises to stop the job (cancelled, or fenced out).
Progress = Callable[[int, int], None]

#: pyplot is not thread-safe (jobs share a process with a Dask backend)
PLOT_LOCK = threading.Lock()


def no_progress(done: int, total: int) -> None:
    pass


@dataclass(frozen=True)
class JobRun:
    """One attempt of a stored job, as the worker hands it to the job's module."""

    id: str
    params: dict
    input_path: str
    #: the client's name of the input (display only: results never show the server's paths)
    input_filename: str | None
    #: the data dir's ``jobs/`` (``jobs/<id>/`` holds what the submission left for the job)
    jobs_dir: str
    #: ``jobs/<id>/a<attempt>/``: where this attempt writes its files
    out_dir: str
    progress: Progress = no_progress
    options: dict = field(default_factory=dict)
    #: the executor for the job's chunk tasks: the local pool's or the Dask cluster's (None: this process)
    executor: Executor | None = None
    #: processes, or chunks with an executor
    workers: int = 1
    #: the local pool's executor, for what must stay on this machine but not in the calling
    #: thread (the server's): calibration's candidate fits, writing the plot and overlay (None: this thread)
    local_executor: Executor | None = None


class CannotWrite(Exception):
    """An output file cannot be written; ``output`` says which (``result``, ``plot``, ...),
    ``errno`` the OSError's (kept here too: an exception that comes back from a pool worker
    has lost its ``__cause__``)."""

    def __init__(self, output: str, path: str, reason: str, errno: int | None = None):
        super().__init__(output, path, reason, errno)
        self.output, self.path, self.reason, self.errno = output, path, reason, errno

    def __str__(self) -> str:
        return f"{self.path}: cannot write ({self.reason})"


def temp_path(path: str) -> str:
    """A sibling of ``path`` with the same extension (writers pick the format from it)."""
    return f"{path}.tmp{os.path.splitext(path)[1]}"


def publish(output: str, path: str, write: Callable[[str], object]) -> str:
    """``write(tmp)`` next to ``path``, then rename it to ``path``; an OSError becomes :class:`CannotWrite`."""
    tmp = temp_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        try:
            os.remove(tmp)
        except OSError:
            pass
        raise CannotWrite(output, path, exc.strerror or str(exc), exc.errno) from exc
    return path


def write_text(path: str, text: str) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
