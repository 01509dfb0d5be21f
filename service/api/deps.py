"""What the routes take from the app: the API key check, the settings, job store
and runner the lifespan put on ``app.state``, and job lookups.

The dependencies are ``async``: FastAPI runs a sync dependency on a thread,
and every request goes through them.
"""

from __future__ import annotations

import hmac
import uuid
from typing import Annotated

from fastapi import Depends, Request
from fastapi.concurrency import run_in_threadpool

from ..runner import Runner
from ..settings import Settings
from ..store import JobStatus, Store
from .problems import Problem, queue_full


async def require_api_key(request: Request) -> None:
    key = request.app.state.settings.api_key
    if not key:
        return
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    ok = scheme.lower() == "bearer" and hmac.compare_digest(token.strip().encode(), key.encode())
    if not ok:
        raise Problem(401, "a valid 'Authorization: Bearer <key>' header is required", slug="unauthorized",
                      title="Unauthorized", headers={"WWW-Authenticate": 'Bearer realm="ordertrack"'})


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_runner(request: Request) -> Runner:
    return request.app.state.runner


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
RunnerDep = Annotated[Runner, Depends(get_runner)]


def job_or_404(store: Store, job_id: str) -> dict:
    """The job's row; 404 for an unknown (or malformed) id."""
    try:
        uuid.UUID(job_id)
    except ValueError:
        raise Problem(404, f"no job {job_id!r}", slug="job-not-found", title="Job not found") from None
    row = store.get(job_id)
    if row is None:
        raise Problem(404, f"no job {job_id}", slug="job-not-found", title="Job not found")
    return row


async def check_queue(store: Store, settings: Settings) -> None:
    """429 before reading an upload's body; :meth:`Store.create` checks again atomically."""
    if await run_in_threadpool(store.count, JobStatus.QUEUED) >= settings.max_queued:
        raise queue_full()
