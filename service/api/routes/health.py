"""``/healthz`` (the process is up) and ``/readyz`` (jobs can be stored and run); no API key."""

from __future__ import annotations

from fastapi import APIRouter

from ..deps import RunnerDep, SettingsDep, StoreDep
from ..problems import Problem, problem_responses
from ..schemas import Health
from ..uploads import low_space_reason

router = APIRouter()


@router.get("/healthz", response_model=Health, summary="Process up")
def healthz():
    return Health(status="ok")


@router.get("/readyz", response_model=Health, responses=problem_responses(503),
            summary="Store writable, pool alive and room on the disk")
def readyz(store: StoreDep, runner: RunnerDep, settings: SettingsDep):
    low = low_space_reason(settings)
    if low:  # uploads are refused (507) and results may not fit: not ready until space is freed
        raise Problem(503, low, slug="not-ready", title="Not ready")
    if not store.writable():
        raise Problem(503, "the job store is not writable", slug="not-ready", title="Not ready")
    if not runner.alive():
        raise Problem(503, "the job runner is not running", slug="not-ready", title="Not ready")
    reason = runner.not_ready_reason()
    if reason:  # e.g. the Dask scheduler is unreachable: jobs stay queued
        raise Problem(503, reason, slug="not-ready", title="Not ready")
    return Health(status="ready")
