"""The jobs the service runs, one module per kind: input + params -> result files.

Each module's ``run`` is what the command line calls (``ordertrack track``,
``ordertrack orders``) and its ``run_job`` what the worker calls for one
attempt of a stored job (:class:`~service.jobs.base.JobRun` -> the result
files by store column); ``CHUNKED`` says whether its work is split into chunk
tasks that an executor (the local pool, a Dask cluster) can run, and ``n_tasks(params,
n_frames)`` into how many for a given job. :mod:`service.runner` looks the kind up in
:data:`JOBS`.
"""

from __future__ import annotations

from types import ModuleType

from ..store import JobKind
from . import orders, track
from .base import CannotWrite, JobRun

#: kind -> the job's module
JOBS: dict[JobKind, ModuleType] = {
    JobKind.VIDEO: track,
    JobKind.ORDERS: orders,
}

__all__ = ["JOBS", "CannotWrite", "JobRun", "orders", "track"]
