"""The ordertrack HTTP API (FastAPI); ``service.api.app:app`` is the ASGI app.

Settings come from :func:`service.settings.load_settings` (``ORDERTRACK_*``
environment) unless :func:`create_app` is given them (``ordertrack serve``).
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import json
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
from engine.tacho.models import TrackParams, TrackResult
from engine.orders.models import IasSpeed, OrderParams, OrderSpectrumResult, TachoSpeed

from .problems import MEDIA_TYPE, Problem, problem_body, problem_response, validation_errors
from ..runner import Runner, speed_result_path
from .schemas import Health, JobList, JobStatus, ProblemDetail, job_status
from ..settings import Settings, load_settings
from ..store import FINISHED, Store

log = logging.getLogger("ordertrack.app")

CHUNK = 1 << 20
VIDEO_EXTS = {".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm", ".3gp"}
#: Largest ``params`` part of an order-spectrum request (a speed profile can be long).
MAX_PARAMS_BYTES = 16 << 20
#: Query parameters of ``POST /v1/videos`` that are not tracking parameters.
VIDEO_OPTIONS = {"overlay"}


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
        if key in VIDEO_OPTIONS:
            continue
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


def _bool_query(request: Request, name: str) -> bool:
    items = request.query_params.getlist(name)
    if not items:
        return False
    value = items[0].strip().lower()
    if len(items) > 1 or value not in ("true", "false", "1", "0"):
        raise Problem(422, f"{name}: expected true or false (once)", slug="validation-error",
                      title="Invalid request parameters",
                      errors=[{"loc": ["query", name], "msg": "expected true or false", "type": "bool_parsing"}])
    return value in ("true", "1")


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


async def _body_chunks(request: Request):
    """The request body, chunk by chunk. There is no limit on the total time
    (a long upload that keeps sending lives as long as it needs), but a body
    that stalls for ``upload_idle_timeout_s`` is answered with 408."""
    idle = request.app.state.settings.upload_idle_timeout_s
    it = request.stream().__aiter__()
    while True:
        try:
            chunk = await asyncio.wait_for(it.__anext__(), idle)
        except StopAsyncIteration:
            return
        except asyncio.TimeoutError:
            raise Problem(408, f"no upload data received for {idle:g} s", slug="upload-timeout",
                          title="Upload stalled", headers={"Connection": "close"}) from None
        except ClientDisconnect:
            raise Problem(400, "the client disconnected before the upload finished", slug="upload-incomplete",
                          title="Upload incomplete") from None
        yield chunk


def _missing_part(name: str) -> Problem:
    return Problem(422, f"multipart body has no '{name}' part", slug="validation-error", title="Invalid request body",
                   errors=[{"loc": ["body", name], "msg": "field required", "type": "missing"}])


async def _stream_multipart(request: Request, files: dict[str, _Sink], fields: dict[str, int] | None = None,
                            strict: bool = False) -> tuple[dict[str, str | None], dict[str, bytes]]:
    """Stream a multipart body: each part named in ``files`` into its sink,
    each part named in ``fields`` (name -> byte limit) into memory.

    Returns (filename of each file part, bytes of each field part). Every
    file part is required (422 when absent); ``strict`` also rejects unknown
    and repeated parts; otherwise they are skipped.
    """
    from python_multipart.multipart import MultipartParser, parse_options_header

    fields = fields or {}
    _, opts = parse_options_header(request.headers.get("content-type", ""))
    boundary = opts.get(b"boundary")
    if not boundary:
        raise Problem(400, "multipart body without a boundary", slug="bad-multipart", title="Malformed multipart body")
    state = {"field": b"", "value": b"", "headers": {}, "target": None}
    filenames: dict[str, str | None] = {}
    values: dict[str, bytearray] = {}

    def on_part_begin():
        state["headers"], state["target"] = {}, None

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
        seen = name in filenames or name in values
        if strict and (seen or (name not in files and name not in fields)):
            why = "given more than once" if seen else "unknown part"
            raise Problem(422, f"multipart part {name!r}: {why}", slug="validation-error",
                          title="Invalid request body",
                          errors=[{"loc": ["body", name], "msg": why,
                                   "type": "duplicate" if seen else "extra_forbidden"}])
        if seen:
            return
        if name in files:
            fn = params.get(b"filename")
            filenames[name] = fn.decode("utf-8", "replace") if fn is not None else None
            state["target"] = ("file", name)
        elif name in fields:
            values[name] = bytearray()
            state["target"] = ("field", name)

    def on_part_data(data, start, end):
        target = state["target"]
        if target is None:
            return
        kind, name = target
        if kind == "file":
            files[name].write(data[start:end])
        else:
            buf = values[name]
            buf += data[start:end]
            if len(buf) > fields[name]:
                raise Problem(413, f"multipart part {name!r} exceeds {fields[name]} bytes", slug="upload-too-large",
                              title="Upload too large")

    def on_part_end():
        state["target"] = None

    parser = MultipartParser(boundary, {
        "on_part_begin": on_part_begin, "on_header_field": on_header_field, "on_header_value": on_header_value,
        "on_header_end": on_header_end, "on_headers_finished": on_headers_finished, "on_part_data": on_part_data,
        "on_part_end": on_part_end,
    })
    try:
        async for chunk in _body_chunks(request):
            parser.write(chunk)
        parser.finalize()
    except Problem:
        raise
    except Exception as exc:  # python-multipart parse errors
        raise Problem(400, f"malformed multipart body: {exc}", slug="bad-multipart",
                      title="Malformed multipart body") from None
    for name in files:
        if name not in filenames:
            raise _missing_part(name)
    return filenames, {k: bytes(v) for k, v in values.items()}


_PROBES: dict = {}


def _probe_slots() -> asyncio.Semaphore:
    """Decoder probes are CPU-bound: at most one per core at a time, so that a
    burst of uploads cannot take every thread and core from status requests."""
    loop = asyncio.get_running_loop()
    sem = _PROBES.get(loop)
    if sem is None:
        _PROBES.clear()
        sem = _PROBES[loop] = asyncio.Semaphore(max(1, os.cpu_count() or 1))
    return sem


def _discard_upload(sink, *paths: str | None) -> None:
    """A rejected upload leaves nothing behind: close its sink, remove its files."""
    sink.close()
    for path in paths:
        if path:
            _remove(path)


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


# -- auth -------------------------------------------------------------------
async def require_api_key(request: Request) -> None:  # async: no thread hop on every request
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
    params.append({"name": "overlay", "in": "query", "required": False,
                   "description": "also render the fitted templates over the frames: GET /v1/jobs/{id}/overlay.mp4",
                   "schema": {"type": "boolean", "default": False}})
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


def _queue_full() -> Problem:
    return Problem(429, "too many queued jobs; try again later", slug="queue-full", title="Queue full",
                   headers={"Retry-After": str(QUEUE_RETRY_AFTER_S)})


QUEUE_RETRY_AFTER_S = 10


async def _check_queue(store: Store, settings: Settings) -> None:
    """429 before reading the body; :meth:`Store.create` checks again atomically."""
    if await run_in_threadpool(store.count, "queued") >= settings.max_queued:
        raise _queue_full()


# -- routes -----------------------------------------------------------------
v1 = APIRouter(prefix="/v1", dependencies=[Depends(require_api_key)], responses=_problems(401))


@v1.post("/videos", status_code=202, response_model=JobStatus, openapi_extra=_track_query_openapi(),
         responses=_problems(400, 408, 413, 415, 422, 429), summary="Start a video tracking job")
async def post_video(request: Request):
    params = track_params_from_query(request)
    overlay = _bool_query(request, "overlay")
    settings: Settings = request.app.state.settings
    store = _store(request)
    await _check_queue(store, settings)
    job_id = str(uuid.uuid4())
    part = os.path.join(settings.uploads_dir, job_id + ".part")
    sink = _Sink(part, settings.max_upload_bytes)
    final = None
    try:
        ctype = request.headers.get("content-type", "").lower()
        if ctype.startswith("multipart/form-data"):
            filename = (await _stream_multipart(request, {"file": sink}))[0]["file"]
        else:
            filename = _filename_from_disposition(request.headers.get("content-disposition"))
            async for chunk in _body_chunks(request):
                sink.write(chunk)
        sink.close()
        filename = _safe_filename(filename)
        if sink.bytes == 0:
            raise Problem(422, "the upload is empty (0 bytes)", slug="empty-upload", title="Empty upload")
        from engine.tacho.video import probe, sniff_container

        if not sniff_container(part):
            raise Problem(415, "the upload is not a video file (unrecognised container bytes)",
                          slug="unsupported-media", title="Unsupported media type")
        ext = os.path.splitext(filename)[1].lower()
        final = os.path.join(settings.uploads_dir, job_id + (ext if ext in VIDEO_EXTS else ".video"))
        os.replace(part, final)
        try:
            async with _probe_slots():
                info = await run_in_threadpool(probe, final)
        except InputError as exc:
            detail = str(exc).replace(final, filename)
            raise Problem(422, detail, slug="undecodable-video", title="Video cannot be decoded") from None
        row = await run_in_threadpool(
            store.create, "video", params.model_dump(exclude_defaults=False), job_id=job_id,
            input_filename=filename, input_bytes=sink.bytes, input_sha256=sink.sha.hexdigest(), input_path=final,
            total=info.n_frames, options={"overlay": overlay}, max_queued=settings.max_queued)
        if row is None:
            raise _queue_full()
    except BaseException:
        _discard_upload(sink, part, final)
        raise
    request.app.state.runner.wake()
    return _status_response(row, 202, {"Location": f"/v1/jobs/{job_id}"})


# -- order spectra ----------------------------------------------------------
SIGNAL_KINDS = ("wav", "npy", "csv")


def _sniff_signal(path: str) -> str | None:
    """'wav', 'npy' or 'csv' from the first bytes; None when it is none of them."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if head.startswith(b"\x93NUMPY"):
        return "npy"
    if head[:4] in (b"RIFF", b"RF64") and head[8:12] == b"WAVE":
        return "wav"
    if b"\0" in head:
        return None
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 4:  # not just a character cut at the end of the sample
            return None
    return "csv"


def _probe_signal(path: str, kind: str, fs: float | None) -> tuple[int, float | None]:
    """(channels, sample rate from the file or None) without loading the whole file; InputError when unreadable."""
    import numpy as np

    name = "the signal"
    if kind == "npy":
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except Exception as exc:  # numpy's header parser fails in many ways on hostile bytes
            raise InputError(f"{name}: not a readable NPY file ({type(exc).__name__}: {exc})") from None
        if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
            raise InputError(f"{name}: NPY array is not real numbers ({arr.dtype})")
        if arr.ndim not in (1, 2) or arr.size == 0:
            raise InputError(f"{name}: expected samples x channels, got shape {arr.shape}")
        if arr.ndim == 1:
            return 1, None
        rows, cols = arr.shape
        return (rows if rows < cols and rows <= 16 else cols), None
    if kind == "wav":
        from scipy.io import wavfile

        try:
            try:
                rate, data = wavfile.read(path, mmap=True)
            except ValueError as exc:
                if "mmap" not in str(exc).lower():
                    raise
                rate, data = wavfile.read(path)
        except Exception as exc:  # scipy's parser fails in many ways on hostile bytes
            raise InputError(f"{name}: not a readable WAV file ({type(exc).__name__}: {exc})") from None
        if data.size == 0:
            raise InputError(f"{name}: the WAV file has no samples")
        if fs is not None and abs(float(fs) - rate) > 1e-6 * rate:
            raise InputError(f"fs {fs:g} contradicts the WAV rate {rate} Hz")
        return (1 if data.ndim == 1 else int(data.shape[1])), float(rate)
    from engine.orders.io import read_table

    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
        more = bool(fh.read(1))
    if more and b"\n" in head:
        head = head[: head.rindex(b"\n")]
    tmp = path + ".head.csv"
    try:
        with open(tmp, "wb") as fh:
            fh.write(head)
        try:
            arr = read_table(tmp)
        except InputError as exc:
            raise InputError(str(exc).replace(tmp, name)) from None
    finally:
        _remove(tmp)
    return int(arr.shape[1]), None


def _param_problem(detail: str, errors: list[dict]) -> Problem:
    return Problem(422, detail, slug="validation-error", title="Invalid order parameters", errors=errors)


def order_params_from_json(raw: bytes) -> OrderParams:
    """The ``params`` part: JSON validated by :class:`OrderParams`; ``speed`` is
    required and a client may not name a server-side ``path``."""
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise _param_problem(f"params: not valid JSON ({exc})",
                             [{"loc": ["body", "params"], "msg": "invalid JSON", "type": "json_invalid"}]) from None
    if not isinstance(obj, dict):
        raise _param_problem("params: expected a JSON object",
                             [{"loc": ["body", "params"], "msg": "expected an object", "type": "dict_type"}])
    speed = obj.get("speed")
    if isinstance(speed, dict) and "path" in speed:
        raise _param_problem("params.speed.path: server-side paths are not accepted; give the job_id of a video job",
                             [{"loc": ["body", "params", "speed", "path"], "msg": "not accepted from clients",
                               "type": "extra_forbidden"}])
    if speed is None:
        raise _param_problem("params.speed: a speed source is required",
                             [{"loc": ["body", "params", "speed"], "msg": "field required", "type": "missing"}])
    try:
        return OrderParams.model_validate(obj)
    except ValidationError as exc:
        errors = []
        for e in validation_errors(exc.errors()):
            e["loc"] = ["body", "params"] + e["loc"]
            errors.append(e)
        raise _param_problem("invalid order parameters: " + "; ".join(
            f"{'.'.join(e['loc'][2:]) or 'params'}: {e['msg']}" for e in errors), errors) from None


def _speed_job_result(request: Request, speed_job_id: str) -> str:
    """Result path of the finished video job an order job takes its speed from (404/409/422 otherwise)."""
    try:
        uuid.UUID(speed_job_id)
        row = _store(request).get(speed_job_id)
    except ValueError:
        row = None
    if row is None:
        raise Problem(404, f"speed.job_id: no job {speed_job_id!r}", slug="speed-job-not-found",
                      title="Speed job not found")
    if row["kind"] != "video":
        raise _param_problem(f"speed.job_id: job {speed_job_id} is an {row['kind']} job, not a video job",
                             [{"loc": ["body", "params", "speed", "job_id"], "msg": "not a video job",
                               "type": "value_error"}])
    if row["status"] in ("queued", "running"):
        raise Problem(409, f"speed.job_id: video job {speed_job_id} is {row['status']}; wait until it has succeeded",
                      slug="speed-job-not-finished", title="Speed job not finished", headers={"Retry-After": "2"})
    path = row["result_path"]
    if row["status"] != "succeeded" or not path or not os.path.exists(path):
        raise Problem(409, f"speed.job_id: video job {speed_job_id} is {row['status']} and has no result",
                      slug="speed-job-has-no-result", title="Speed job has no result")
    return path


def _orders_openapi() -> dict:
    return {"requestBody": {
        "required": True,
        "content": {"multipart/form-data": {
            "schema": {"type": "object", "required": ["signal", "params"], "properties": {
                "signal": {"type": "string", "format": "binary",
                           "description": "WAV, CSV/TXT (optional header lines) or NPY (1-D, or samples x channels)"},
                "params": {"$ref": "#/components/schemas/OrderParams"},
            }},
            "encoding": {"params": {"contentType": "application/json"}},
        }},
    }}


@v1.post("/order-spectra", status_code=202, response_model=JobStatus, openapi_extra=_orders_openapi(),
         responses=_problems(400, 404, 408, 409, 413, 415, 422, 429), summary="Start an order-spectrum job")
async def post_order_spectrum(request: Request):
    settings: Settings = request.app.state.settings
    store = _store(request)
    await _check_queue(store, settings)
    if not request.headers.get("content-type", "").lower().startswith("multipart/form-data"):
        raise Problem(415, "send multipart/form-data with a 'signal' file part and a 'params' JSON part",
                      slug="unsupported-media", title="Unsupported media type")
    job_id = str(uuid.uuid4())
    part = os.path.join(settings.uploads_dir, job_id + ".part")
    job_dir = os.path.join(settings.jobs_dir, job_id)
    sink = _Sink(part, settings.max_upload_bytes)
    final = None
    try:
        filenames, values = await _stream_multipart(request, {"signal": sink}, {"params": MAX_PARAMS_BYTES},
                                                    strict=True)
        sink.close()
        if "params" not in values:
            raise _missing_part("params")
        params = order_params_from_json(values["params"])
        filename = _safe_filename(filenames["signal"])
        if sink.bytes == 0:
            raise Problem(422, "the signal is empty (0 bytes)", slug="empty-upload", title="Empty upload")
        kind = await run_in_threadpool(_sniff_signal, part)
        if kind is None:
            raise Problem(415, "the signal is not a WAV, CSV/TXT or NPY file", slug="unsupported-media",
                          title="Unsupported media type")
        final = os.path.join(settings.uploads_dir, f"{job_id}.{kind}")
        os.replace(part, final)
        try:
            async with _probe_slots():
                channels, file_fs = await run_in_threadpool(_probe_signal, final, kind, params.fs)
        except InputError as exc:
            raise Problem(422, str(exc), slug="unreadable-signal", title="Signal cannot be read") from None
        errors = []
        if params.fs is None and file_fs is None:
            errors.append(({"loc": ["body", "params", "fs"], "msg": "required: the file has no sample rate",
                            "type": "missing"}))
        if params.column >= channels:
            errors.append({"loc": ["body", "params", "column"], "type": "value_error",
                           "msg": f"the signal has {channels} column(s)"})
        if isinstance(params.speed, TachoSpeed) and params.speed.tacho_column >= channels:
            errors.append({"loc": ["body", "params", "speed", "tacho_column"], "type": "value_error",
                           "msg": f"the signal has {channels} column(s)"})
        if errors:
            raise _param_problem("; ".join(f"{'.'.join(e['loc'][2:])}: {e['msg']}" for e in errors), errors)
        if isinstance(params.speed, IasSpeed):
            src = await run_in_threadpool(_speed_job_result, request, params.speed.job_id)
            os.makedirs(job_dir, exist_ok=True)
            try:
                await run_in_threadpool(shutil.copyfile, src, speed_result_path(settings.jobs_dir, job_id))
            except FileNotFoundError:  # deleted meanwhile
                raise Problem(409, f"speed.job_id: video job {params.speed.job_id} has no result",
                              slug="speed-job-has-no-result", title="Speed job has no result") from None
        row = await run_in_threadpool(
            store.create, "orders", params.model_dump(mode="json"), job_id=job_id, input_filename=filename,
            input_bytes=sink.bytes, input_sha256=sink.sha.hexdigest(), input_path=final, total=3,
            max_queued=settings.max_queued)
        if row is None:
            raise _queue_full()
    except BaseException:
        _discard_upload(sink, part, final)
        shutil.rmtree(job_dir, ignore_errors=True)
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
async def get_job(request: Request, job_id: str):
    # The hot polling path: one primary-key read, done on the event loop (a WAL
    # reader never waits for writers), which saves two thread hand-offs.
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


@v1.get("/jobs/{job_id}/result", responses={200: {"model": TrackResult | OrderSpectrumResult,
                                                  "description": "a video job's TrackResult or an order job's "
                                                                 "OrderSpectrumResult"}, **_problems(404, 409)},
        summary="Result JSON (the same JSON the CLI writes)")
def get_result(request: Request, job_id: str):
    return FileResponse(_finished_file(request, job_id, "result_path"), media_type="application/json")


@v1.get("/jobs/{job_id}/plot.png", response_class=FileResponse,
        responses={200: {"content": {"image/png": {}}}, **_problems(404, 409)},
        summary="IAS plot (video job) or order spectrum plot (order job)")
def get_plot(request: Request, job_id: str):
    return FileResponse(_finished_file(request, job_id, "plot_path"), media_type="image/png")


@v1.get("/jobs/{job_id}/overlay.mp4", response_class=FileResponse,
        responses={200: {"content": {"video/mp4": {}}}, **_problems(404, 409)},
        summary="Fitted templates over the frames (video jobs submitted with overlay=true)")
def get_overlay(request: Request, job_id: str):
    row = _job_or_404(request, job_id)
    if row["kind"] != "video" or not (row.get("options") or {}).get("overlay"):
        raise Problem(404, f"job {job_id} has no overlay (submit the video with ?overlay=true)",
                      slug="no-overlay", title="No overlay")
    return FileResponse(_finished_file(request, job_id, "overlay_path"), media_type="video/mp4")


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
def _add_schema(schemas: dict, model) -> None:
    """Add a pydantic model's JSON schema (and its ``$defs``) to ``components.schemas``."""
    schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
    for name, sub in schema.pop("$defs", {}).items():
        schemas.setdefault(name, sub)
    schemas.setdefault(model.__name__, schema)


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
        from ..executors import make_backend

        runner = Runner(store, s.jobs_dir, workers=s.workers, lock_path=os.path.join(s.data_dir, "runner.lock"),
                        worker_nice=s.worker_nice, backend=make_backend(s))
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
        reason = request.app.state.runner.not_ready_reason()
        if reason:  # e.g. the Dask scheduler is unreachable: jobs stay queued
            raise Problem(503, reason, slug="not-ready", title="Not ready")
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
        _add_schema(schemas, OrderParams)
        # The API takes a video job's id, never a server-side path.
        ias = schemas["IasSpeed"]
        ias["properties"].pop("path", None)
        ias["required"] = ["job_id"]
        ias["properties"]["job_id"] = {"type": "string", "title": "Job Id",
                                       "description": "id of a succeeded video job"}
        ias["description"] = ("Speed from the IAS series of a finished video job (``job_id``); "
                              "t_acc = t_video + time_offset_s.")
        for unused in ("HTTPValidationError", "ValidationError"):
            schemas.pop(unused, None)
        app.openapi_schema = spec
        return spec

    app.openapi = custom_openapi
    return app


app = create_app()
from .web import mount_web, with_web; create_app = with_web(create_app); mount_web(app)  # noqa: E402 (the page: service/api/web.py)


def openapi_text() -> str:
    """The OpenAPI document as committed in ``openapi/openapi.json``."""
    import json

    return json.dumps(app.openapi(), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":  # python -m service.api.app > openapi/openapi.json
    import sys

    sys.stdout.write(openapi_text())
