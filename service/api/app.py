"""The ordertrack HTTP API (FastAPI); ``service.api.app:app`` is the ASGI app.

Settings come from :func:`service.settings.load_settings` (``ORDERTRACK_*``
environment) unless :func:`create_app` is given them (``ordertrack serve``).
The routes are in :mod:`service.api.routes`, one module per resource.
"""

from __future__ import annotations

import os
from contextlib import asynccontextmanager

from fastapi import APIRouter, Depends, FastAPI

from engine.errors import InputError

from ..runner import Runner
from ..settings import Settings, load_settings
from ..store import Store, StoreUnusable, check_store_file
from .deps import require_api_key
from .docs import add_offline_docs
from .openapi import use_problem_openapi
from .problems import add_exception_handlers, problem_responses
from .routes import health, jobs, orders, videos
from .routes import web as web_routes
from .uploads import PART_SUFFIX, remove


def check_data_dir(settings: Settings) -> None:
    """Before serving: a job store that would lose jobs (damaged, or emptied while uploads and
    results remain) stops the start with one line saying which file and what to do
    (an :class:`~engine.errors.InputError`: ``ordertrack serve`` exits with status 2)."""
    try:
        check_store_file(settings.db_path, settings.data_dir)
    except StoreUnusable as exc:
        raise InputError(str(exc)) from None


def create_app(settings: Settings | None = None, web: bool = True) -> FastAPI:
    """The API app; ``web``: with the browser page and its support endpoints.

    With ``settings`` (``ordertrack serve``) the data dir is checked at once
    (:func:`check_data_dir`); without, when the app starts."""
    if settings is not None:
        check_data_dir(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        s = settings or load_settings()
        check_data_dir(s)
        os.makedirs(s.uploads_dir, exist_ok=True)
        os.makedirs(s.jobs_dir, exist_ok=True)
        for name in os.listdir(s.uploads_dir):  # partial uploads of a dead server
            if name.endswith(PART_SUFFIX):
                remove(os.path.join(s.uploads_dir, name))
        store = Store(s.db_path)
        from ..executors import make_backend

        runner = Runner(store, s.jobs_dir, workers=s.workers, lock_path=os.path.join(s.data_dir, "runner.lock"),
                        worker_nice=s.worker_nice, backend=make_backend(s))
        runner.start()
        app.state.settings, app.state.store, app.state.runner = s, store, runner
        try:
            yield
        finally:
            runner.stop()

    app = FastAPI(title="ordertrack", version="1.0.0", lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="Video tachometer and computed order tracking: jobs over HTTP.")
    add_offline_docs(app)
    v1 = APIRouter(prefix="/v1", dependencies=[Depends(require_api_key)], responses=problem_responses(401))
    for module in (videos, orders, jobs):
        v1.include_router(module.router)
    if web:
        v1.include_router(web_routes.router)
    app.include_router(v1)
    app.include_router(health.router)
    if web:
        app.include_router(web_routes.page)
        web_routes.mount_static(app)
    add_exception_handlers(app)
    use_problem_openapi(app)
    return app


app = create_app()


def openapi_text() -> str:
    """The OpenAPI document as committed in ``openapi/openapi.json``."""
    import json

    return json.dumps(app.openapi(), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":  # python -m service.api.app > openapi/openapi.json
    import sys

    sys.stdout.write(openapi_text())
