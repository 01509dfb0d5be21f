"""``POST /v1/videos``: upload a video and start a tracking job.

The tracking parameters are query parameters, checked by the same
:class:`~engine.tacho.models.TrackParams` model as the CLI's flags.
"""

from __future__ import annotations

import math
import uuid

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from engine.tacho.models import TrackParams

from ...store import JobKind
from ..deps import RunnerDep, SettingsDep, StoreDep, check_queue
from ..problems import Problem, problem_responses, queue_full, validation_errors
from ..schemas import JobStatus
from ..uploads import accept_video_upload, probe_upload
from .jobs import status_response

#: Query parameters of ``POST /v1/videos`` that are not tracking parameters.
VIDEO_OPTIONS = {"overlay"}

router = APIRouter()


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
            value = _coerce(items[0])
            if isinstance(value, float) and not math.isfinite(value):  # "nan", "inf", "1e999"
                errors.append({"loc": ["query", key], "msg": "must be a finite number", "type": "finite_number"})
            else:
                values[key] = value
    if not errors:
        try:
            return TrackParams(**values)
        except ValidationError as exc:
            for e in validation_errors(exc.errors()):
                e["loc"] = ["query"] + (e["loc"] or ["parameters"])
                errors.append(e)
    raise params_problem(errors)


def params_problem(errors: list[dict]) -> Problem:
    return Problem(422, "invalid tracking parameters: " + "; ".join(f"{e['loc'][-1]}: {e['msg']}" for e in errors),
                   slug="validation-error", title="Invalid request parameters", errors=errors)


def check_center_in_frame(params: TrackParams, width: int, height: int) -> None:
    """422 naming ``center_x`` / ``center_y`` when the ROI centre lies outside the frame
    (known once the upload is probed)."""
    errors = []
    for name, value, side in (("center_x", params.center_x, width), ("center_y", params.center_y, height)):
        if value is not None and not (0 <= value <= side - 1):
            errors.append({"loc": ["query", name], "type": "value_error",
                           "msg": f"{value:g} is outside the frame (0..{side - 1} px: the video is "
                                  f"{width}x{height})"})
    if errors:
        raise params_problem(errors)


def bool_query(request: Request, name: str) -> bool:
    items = request.query_params.getlist(name)
    if not items:
        return False
    value = items[0].strip().lower()
    if len(items) > 1 or value not in ("true", "false", "1", "0"):
        raise Problem(422, f"{name}: expected true or false (once)", slug="validation-error",
                      title="Invalid request parameters",
                      errors=[{"loc": ["query", name], "msg": "expected true or false", "type": "bool_parsing"}])
    return value in ("true", "1")


def track_query_openapi() -> dict:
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


@router.post("/videos", status_code=202, response_model=JobStatus, openapi_extra=track_query_openapi(),
             responses=problem_responses(400, 408, 413, 415, 422, 429, 507), summary="Start a video tracking job")
async def post_video(request: Request, settings: SettingsDep, store: StoreDep, runner: RunnerDep):
    params = track_params_from_query(request)
    overlay = bool_query(request, "overlay")
    await check_queue(store, settings)
    job_id = str(uuid.uuid4())
    upload = await accept_video_upload(request, settings, job_id)
    try:
        from engine.tacho.video import probe

        info = await probe_upload(upload, probe)
        check_center_in_frame(params, info.width, info.height)
        row = await run_in_threadpool(
            store.create, JobKind.VIDEO, params.model_dump(exclude_defaults=False), job_id=job_id,
            input_filename=upload.filename, input_bytes=upload.bytes, input_sha256=upload.sha256,
            input_path=upload.path, total=info.n_frames, options={"overlay": overlay},
            max_queued=settings.max_queued)
        if row is None:
            raise queue_full()
    except BaseException:
        upload.discard()
        raise
    runner.wake()
    return status_response(row, 202, {"Location": f"/v1/jobs/{job_id}"})
