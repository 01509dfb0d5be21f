"""The ordertrack HTTP API (FastAPI); ``service.app:app`` is the ASGI app.

Settings come from :func:`service.settings.load_settings` (``ORDERTRACK_*``
environment) unless :func:`create_app` is given them (``ordertrack serve``).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import re
import shutil
import uuid
from contextlib import asynccontextmanager
from typing import Literal

from fastapi import APIRouter, Depends, FastAPI, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from engine.errors import InputError
from engine.models import TrackParams, TrackResult

from .problems import MEDIA_TYPE, Problem, problem_body, problem_response, validation_errors
from .runner import Runner
from .schemas import Health, JobList, JobStatus, ProblemDetail, job_status
from .settings import Settings, load_settings
from .store import FINISHED, Store

log = logging.getLogger("ordertrack.app")

CHUNK = 1 << 20
VIDEO_EXTS = {".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm", ".3gp"}


def _problems(*codes: int) -> dict:
    return {c: {"model": ProblemDetail, "content": {MEDIA_TYPE: {}}} for c in codes}


def _safe_filename(name: str | None) -> str:
    """A display name only (never used as a path): last component, printable, bounded."""
    if not name:
        return "upload"
    name = re.split(r"[\\/]", name)[-1]
    name = "".join(ch for ch in name if ch.isprintable()).strip().lstrip(".")
    return name[:200] or "upload"


def _filename_from_disposition(value: str | None) -> str | None:
    if not value:
        return None
    m = re.search(r"filename\*=(?:UTF-8'')?([^;]+)", value, re.I) or re.search(r'filename="?([^";]+)"?', value, re.I)
    if not m:
        return None
    from urllib.parse import unquote

    return unquote(m.group(1).strip())


def _coerce(value: str):
    for conv in (int, float):
        try:
            return conv(value)
        except ValueError:
            pass
    return value


def track_params_from_query(request: Request) -> TrackParams:
    fields = TrackParams.model_fields
    values, errors = {}, []
    for key in request.query_params.keys():
        items = request.query_params.getlist(key)
        if key not in fields:
            errors.append({"loc": ["query", key], "msg": "unknown parameter", "type": "extra_forbidden"})
        elif len(items) > 1:
            errors.append({"loc": ["query", key], "msg": "given more than once", "type": "duplicate"})
        else:
            values[key] = _coerce(items[0])
    if not errors:
        try:
            return TrackParams(**values)
        except ValidationError as exc:
            for e in validation_errors(exc.errors()):
                e["loc"] = ["query"] + (e["loc"] or ["parameters"])
                errors.append(e)
    raise Problem(422, "invalid tracking parameters: " + "; ".join(f"{e['loc'][-1]}: {e['msg']}" for e in errors),
                  slug="validation-error", title="Invalid request parameters", errors=errors)


class _Sink:
    """Writes an upload to disk while counting bytes and hashing; enforces the size limit."""

    def __init__(self, path: str, limit: int):
        self.path, self.limit = path, limit
        self.fh = open(path, "wb")
        self.sha = hashlib.sha256()
        self.bytes = 0

    def write(self, data: bytes) -> None:
        if not data:
            return
        self.bytes += len(data)
        if self.bytes > self.limit:
            raise Problem(413, f"upload exceeds the limit of {self.limit} bytes", slug="upload-too-large",
                          title="Upload too large")
        self.sha.update(data)
        self.fh.write(data)

    def close(self) -> None:
        if not self.fh.closed:
            self.fh.close()


async def _stream_multipart(request: Request, sink: _Sink) -> str | None:
    """Stream the ``file`` part of a multipart body into ``sink``; returns its filename."""
    from python_multipart.multipart import MultipartParser, parse_options_header

    _, opts = parse_options_header(request.headers.get("content-type", ""))
    boundary = opts.get(b"boundary")
    if not boundary:
        raise Problem(400, "multipart body without a boundary", slug="bad-multipart", title="Malformed multipart body")
    state = {"field": b"", "value": b"", "headers": {}, "target": False, "found": False, "filename": None}

    def on_part_begin():
        state["headers"], state["target"] = {}, False

    def on_header_field(data, start, end):
        state["field"] += data[start:end]

    def on_header_value(data, start, end):
        state["value"] += data[start:end]

    def on_header_end():
        state["headers"][state["field"].decode("latin-1").lower()] = state["value"].decode("utf-8", "replace")
        state["field"], state["value"] = b"", b""

    def on_headers_finished():
        disp = state["headers"].get("content-disposition", "")
        _, params = parse_options_header(disp)
        name = params.get(b"name", b"").decode("utf-8", "replace")
        if name == "file" and not state["found"]:
            state["target"], state["found"] = True, True
            fn = params.get(b"filename")
            state["filename"] = fn.decode("utf-8", "replace") if fn is not None else None

    def on_part_data(data, start, end):
        if state["target"]:
            sink.write(data[start:end])

    def on_part_end():
        state["target"] = False

    parser = MultipartParser(boundary, {
        "on_part_begin": on_part_begin, "on_header_field": on_header_field, "on_header_value": on_header_value,
        "on_header_end": on_header_end, "on_headers_finished": on_headers_finished, "on_part_data": on_part_data,
        "on_part_end": on_part_end,
    })
    try:
        async for chunk in request.stream():
            parser.write(chunk)
        parser.finalize()
    except Problem:
        raise
    except Exception as exc:  # python-multipart parse errors
        raise Problem(400, f"malformed multipart body: {exc}", slug="bad-multipart",
                      title="Malformed multipart body") from None
    if not state["found"]:
        raise Problem(422, "multipart body has no 'file' part", slug="validation-error",
                      title="Invalid request body", errors=[{"loc": ["body", "file"], "msg": "field required",
                                                            "type": "missing"}])
    return state["filename"]


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


# -- auth -------------------------------------------------------------------
def require_api_key(request: Request) -> None:
    key = request.app.state.settings.api_key
    if not key:
        return
    scheme, _, token = request.headers.get("authorization", "").partition(" ")
    ok = scheme.lower() == "bearer" and hmac.compare_digest(token.strip().encode(), key.encode())
    if not ok:
        raise Problem(401, "a valid 'Authorization: Bearer <key>' header is required", slug="unauthorized",
                      title="Unauthorized", headers={"WWW-Authenticate": 'Bearer realm="ordertrack"'})


def _store(request: Request) -> Store:
    return request.app.state.store


def _job_or_404(request: Request, job_id: str) -> dict:
    try:
        uuid.UUID(job_id)
    except ValueError:
        raise Problem(404, f"no job {job_id!r}", slug="job-not-found", title="Job not found") from None
    row = _store(request).get(job_id)
    if row is None:
        raise Problem(404, f"no job {job_id}", slug="job-not-found", title="Job not found")
    return row


def _status_response(row: dict, status_code: int = 200, headers: dict | None = None) -> JSONResponse:
    headers = dict(headers or {})
    if row["status"] not in FINISHED:
        headers["Retry-After"] = "1" if row["status"] == "running" else "2"
    return JSONResponse(job_status(row).model_dump(mode="json"), status_code=status_code, headers=headers)


def _track_query_openapi() -> dict:
    schema = TrackParams.model_json_schema()
    params = []
    for name, prop in schema["properties"].items():
        params.append({"name": name, "in": "query", "required": False,
                       "description": prop.get("description", ""),
                       "schema": {k: v for k, v in prop.items() if k not in ("description", "title")}})
    return {
        "parameters": params,
        "requestBody": {
            "required": True,
            "description": "the raw video bytes, or multipart/form-data with a 'file' part",
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
                "video/*": {"schema": {"type": "string", "format": "binary"}},
                "multipart/form-data": {"schema": {"type": "object", "required": ["file"], "properties": {
                    "file": {"type": "string", "format": "binary"}}}},
            },
        },
    }


# -- routes -----------------------------------------------------------------
v1 = APIRouter(prefix="/v1", dependencies=[Depends(require_api_key)], responses=_problems(401))


@v1.post("/videos", status_code=202, response_model=JobStatus, openapi_extra=_track_query_openapi(),
         responses=_problems(400, 413, 415, 422, 429), summary="Start a video tracking job")
async def post_video(request: Request):
    params = track_params_from_query(request)
    settings: Settings = request.app.state.settings
    store = _store(request)
    if store.count("queued") >= settings.max_queued:
        raise Problem(429, "too many queued jobs; try again later", slug="queue-full", title="Queue full",
                      headers={"Retry-After": "10"})
    job_id = str(uuid.uuid4())
    part = os.path.join(settings.uploads_dir, job_id + ".part")
    sink = _Sink(part, settings.max_upload_bytes)
    final = None
    try:
        ctype = request.headers.get("content-type", "").lower()
        try:
            if ctype.startswith("multipart/form-data"):
                filename = await _stream_multipart(request, sink)
            else:
                filename = _filename_from_disposition(request.headers.get("content-disposition"))
                async for chunk in request.stream():
                    sink.write(chunk)
        except ClientDisconnect:
            raise Problem(400, "the client disconnected before the upload finished", slug="upload-incomplete",
                          title="Upload incomplete") from None
        sink.close()
        filename = _safe_filename(filename)
        if sink.bytes == 0:
            raise Problem(422, "the upload is empty (0 bytes)", slug="empty-upload", title="Empty upload")
        from engine.video import probe, sniff_container

        if not sniff_container(part):
            raise Problem(415, "the upload is not a video file (unrecognised container bytes)",
                          slug="unsupported-media", title="Unsupported media type")
        ext = os.path.splitext(filename)[1].lower()
        final = os.path.join(settings.uploads_dir, job_id + (ext if ext in VIDEO_EXTS else ".video"))
        os.replace(part, final)
        try:
            info = await run_in_threadpool(probe, final)
        except InputError as exc:
            detail = str(exc).replace(final, filename)
            raise Problem(422, detail, slug="undecodable-video", title="Video cannot be decoded") from None
        row = store.create("video", params.model_dump(exclude_defaults=False), job_id=job_id,
                           input_filename=filename, input_bytes=sink.bytes, input_sha256=sink.sha.hexdigest(),
                           input_path=final, total=info.n_frames)
    except BaseException:
        sink.close()
        _remove(part)
        if final:
            _remove(final)
        raise
    request.app.state.runner.wake()
    return _status_response(row, 202, {"Location": f"/v1/jobs/{job_id}"})


@v1.get("/jobs", response_model=JobList, responses=_problems(422), summary="List jobs, newest first")
def list_jobs(request: Request,
              status: Literal["queued", "running", "succeeded", "failed", "cancelled"] | None = Query(None),
              kind: Literal["video", "orders"] | None = Query(None), limit: int = Query(50, ge=1, le=500),
              cursor: str | None = Query(None, pattern=r"^[0-9]+$")):
    rows = _store(request).list(status=status, kind=kind, limit=limit + 1,
                                before_seq=int(cursor) if cursor else None)
    nxt = str(rows[limit - 1]["seq"]) if len(rows) > limit else None
    return JobList(jobs=[job_status(r) for r in rows[:limit]], next_cursor=nxt)


@v1.get("/jobs/{job_id}", response_model=JobStatus, responses=_problems(404), summary="Job status")
def get_job(request: Request, job_id: str):
    return _status_response(_job_or_404(request, job_id))


@v1.get("/jobs/{job_id}/events", response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {}},
                         "description": "'progress' events ({done, total}), then one 'status' event (job status)"},
                   **_problems(404)},
        summary="Server-Sent Events: progress and the final status")
async def job_events(request: Request, job_id: str):
    row = await run_in_threadpool(_job_or_404, request, job_id)
    store = _store(request)

    async def events():
        import asyncio
        import json

        last = None
        current = row
        while True:
            if current is None:  # deleted meanwhile
                return
            prog = (current["progress_done"], current["progress_total"], current["status"])
            if prog != last:
                last = prog
                data = {"done": current["progress_done"], "total": current["progress_total"],
                        "status": current["status"]}
                yield f"event: progress\ndata: {json.dumps(data)}\n\n"
            if current["status"] in FINISHED:
                yield f"event: status\ndata: {job_status(current).model_dump_json()}\n\n"
                return
            if await request.is_disconnected():
                return
            await asyncio.sleep(0.25)
            current = await run_in_threadpool(store.get, job_id)

    return StreamingResponse(events(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


def _finished_file(request: Request, job_id: str, key: str) -> str:
    row = _job_or_404(request, job_id)
    if row["status"] in ("queued", "running"):
        raise Problem(409, f"job {job_id} is {row['status']}; the result is not ready", slug="job-not-finished",
                      title="Job not finished", headers={"Retry-After": "1"})
    if row["status"] != "succeeded" or not row[key] or not os.path.exists(row[key]):
        raise Problem(409, f"job {job_id} is {row['status']} and has no result", slug="job-has-no-result",
                      title="Job has no result")
    return row[key]


@v1.get("/jobs/{job_id}/result", responses={200: {"model": TrackResult}, **_problems(404, 409)},
        summary="Result JSON (the same JSON the CLI writes)")
def get_result(request: Request, job_id: str):
    return FileResponse(_finished_file(request, job_id, "result_path"), media_type="application/json")


@v1.get("/jobs/{job_id}/plot.png", response_class=FileResponse,
        responses={200: {"content": {"image/png": {}}}, **_problems(404, 409)}, summary="IAS plot")
def get_plot(request: Request, job_id: str):
    return FileResponse(_finished_file(request, job_id, "plot_path"), media_type="image/png")


@v1.delete("/jobs/{job_id}", status_code=200, response_model=JobStatus,
           responses={202: {"model": JobStatus, "description": "cancel requested; the worker stops shortly"},
                      204: {"description": "finished job and its files deleted"}, **_problems(404)},
           summary="Cancel a queued/running job, or delete a finished one")
def delete_job(request: Request, job_id: str):
    row = _job_or_404(request, job_id)
    store = _store(request)
    settings: Settings = request.app.state.settings
    if row["status"] in FINISHED:
        store.delete(job_id)
        shutil.rmtree(os.path.join(settings.jobs_dir, job_id), ignore_errors=True)
        if row["input_path"] and os.path.dirname(os.path.abspath(row["input_path"])) == os.path.abspath(
                settings.uploads_dir):
            _remove(row["input_path"])
        return Response(status_code=204)
    row = store.cancel(job_id)
    return _status_response(row, 200 if row["status"] == "cancelled" else 202)


# -- app --------------------------------------------------------------------
def create_app(settings: Settings | None = None) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI):
        s = settings or load_settings()
        os.makedirs(s.uploads_dir, exist_ok=True)
        os.makedirs(s.jobs_dir, exist_ok=True)
        for name in os.listdir(s.uploads_dir):  # partial uploads of a dead server
            if name.endswith(".part"):
                _remove(os.path.join(s.uploads_dir, name))
        store = Store(s.db_path)
        runner = Runner(store, s.jobs_dir, workers=s.workers)
        runner.start()
        app.state.settings, app.state.store, app.state.runner = s, store, runner
        try:
            yield
        finally:
            runner.stop()

    app = FastAPI(title="ordertrack", version="1.0.0", lifespan=lifespan,
                  description="Video tachometer and computed order tracking: jobs over HTTP.")
    app.include_router(v1)

    @app.get("/healthz", response_model=Health, summary="Process up")
    def healthz():
        return Health(status="ok")

    @app.get("/readyz", response_model=Health, responses=_problems(503), summary="Store writable and pool alive")
    def readyz(request: Request):
        if not request.app.state.store.writable():
            raise Problem(503, "the job store is not writable", slug="not-ready", title="Not ready")
        if not request.app.state.runner.alive():
            raise Problem(503, "the job runner is not running", slug="not-ready", title="Not ready")
        return Health(status="ready")

    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem):
        return exc.response(request.url.path)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        body = problem_body(exc.status_code, str(exc.detail) if exc.detail else None, instance=request.url.path)
        return problem_response(body, getattr(exc, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        errors = validation_errors(exc.errors())
        detail = "; ".join(f"{'.'.join(e['loc'])}: {e['msg']}" for e in errors) or "invalid request"
        body = problem_body(422, detail, slug="validation-error", title="Invalid request parameters",
                            instance=request.url.path, errors=errors)
        return problem_response(body)

    @app.exception_handler(Exception)
    async def _internal(request: Request, exc: Exception):
        log.exception("unhandled error on %s", request.url.path)
        body = problem_body(500, "internal server error", slug="internal-error", instance=request.url.path)
        return problem_response(body)

    def custom_openapi():
        if app.openapi_schema:
            return app.openapi_schema
        from fastapi.openapi.utils import get_openapi

        spec = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        ref = {"$ref": "#/components/schemas/ProblemDetail"}
        for ops in spec["paths"].values():
            for op in ops.values():
                for code, resp in op.get("responses", {}).items():
                    if code[0] in "45":  # errors are problem+json only, FastAPI's own 422 included
                        resp["content"] = {MEDIA_TYPE: {"schema": ref}}
        schemas = spec.setdefault("components", {}).setdefault("schemas", {})
        schemas.setdefault("ProblemDetail", ProblemDetail.model_json_schema(ref_template="#/components/schemas/{model}"))
        for unused in ("HTTPValidationError", "ValidationError"):
            schemas.pop(unused, None)
        app.openapi_schema = spec
        return spec

    app.openapi = custom_openapi
    return app


app = create_app()


def openapi_text() -> str:
    """The OpenAPI document as committed in ``openapi/openapi.json``."""
    import json

    return json.dumps(app.openapi(), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":  # python -m service.app > openapi/openapi.json
    import sys

    sys.stdout.write(openapi_text())
