"""``POST /v1/order-spectra``: upload a signal and start an order-spectrum job.

Multipart: the ``signal`` file (WAV, CSV/TXT or NPY, streamed to disk) and a
JSON ``params`` part checked by :class:`~engine.orders.models.OrderParams`. A
video job as the speed source is named by its ``job_id`` (never by a server
path); its result is copied next to the new job at submission.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from engine.errors import InputError
from engine.orders.models import IasSpeed, OrderParams, TachoSpeed

from ...jobs.orders import STEPS, speed_result_path
from ...store import FINISHED, JobKind, JobStatus, Store
from ..deps import RunnerDep, SettingsDep, StoreDep, check_queue
from ..problems import Problem, empty_upload, problem_responses, queue_full, validation_errors
from ..schemas import JobStatus as JobStatusBody
from ..uploads import PART_SUFFIX, Sink, body_chunks, missing_part, parse_multipart, probe_slots, remove, safe_filename
from .jobs import status_response

#: Largest ``params`` part of an order-spectrum request (a speed profile can be long).
MAX_PARAMS_BYTES = 16 << 20
SIGNAL_KINDS = ("wav", "npy", "csv")

router = APIRouter()


def sniff_signal(path: str) -> str | None:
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


def _read_wav(path: str):
    """(rate, samples) of a WAV file, memory-mapped where scipy can (not every sample format)."""
    from scipy.io import wavfile

    try:
        return wavfile.read(path, mmap=True)
    except ValueError:  # this format cannot be mapped, or the file is bad: read it (bad: raises again)
        return wavfile.read(path)


def probe_signal(path: str, kind: str, fs: float | None) -> tuple[int, float | None]:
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
        try:
            rate, data = _read_wav(path)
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
        remove(tmp)
    return int(arr.shape[1]), None


def param_problem(detail: str, errors: list[dict]) -> Problem:
    return Problem(422, detail, slug="validation-error", title="Invalid order parameters", errors=errors)


def order_params_from_json(raw: bytes) -> OrderParams:
    """The ``params`` part: JSON validated by :class:`OrderParams`; ``speed`` is
    required and a client may not name a server-side ``path``."""
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise param_problem(f"params: not valid JSON ({exc})",
                            [{"loc": ["body", "params"], "msg": "invalid JSON", "type": "json_invalid"}]) from None
    if not isinstance(obj, dict):
        raise param_problem("params: expected a JSON object",
                            [{"loc": ["body", "params"], "msg": "expected an object", "type": "dict_type"}])
    speed = obj.get("speed")
    if isinstance(speed, dict) and "path" in speed:
        raise param_problem("params.speed.path: server-side paths are not accepted; give the job_id of a video job",
                            [{"loc": ["body", "params", "speed", "path"], "msg": "not accepted from clients",
                              "type": "extra_forbidden"}])
    if speed is None:
        raise param_problem("params.speed: a speed source is required",
                            [{"loc": ["body", "params", "speed"], "msg": "field required", "type": "missing"}])
    try:
        return OrderParams.model_validate(obj)
    except ValidationError as exc:
        errors = []
        for e in validation_errors(exc.errors()):
            e["loc"] = ["body", "params"] + e["loc"]
            errors.append(e)
        raise param_problem("invalid order parameters: " + "; ".join(
            f"{'.'.join(e['loc'][2:]) or 'params'}: {e['msg']}" for e in errors), errors) from None


def speed_job_result(store: Store, speed_job_id: str) -> str:
    """Result path of the finished video job an order job takes its speed from (404/409/422 otherwise)."""
    try:
        uuid.UUID(speed_job_id)
        row = store.get(speed_job_id)
    except ValueError:
        row = None
    if row is None:
        raise Problem(404, f"speed.job_id: no job {speed_job_id!r}", slug="speed-job-not-found",
                      title="Speed job not found")
    if row["kind"] != JobKind.VIDEO:
        raise param_problem(f"speed.job_id: job {speed_job_id} is an {row['kind']} job, not a video job",
                            [{"loc": ["body", "params", "speed", "job_id"], "msg": "not a video job",
                              "type": "value_error"}])
    if row["status"] not in FINISHED:
        raise Problem(409, f"speed.job_id: video job {speed_job_id} is {row['status']}; wait until it has succeeded",
                      slug="speed-job-not-finished", title="Speed job not finished", headers={"Retry-After": "2"})
    path = row["result_path"]
    if row["status"] != JobStatus.SUCCEEDED or not path or not os.path.exists(path):
        raise Problem(409, f"speed.job_id: video job {speed_job_id} is {row['status']} and has no result",
                      slug="speed-job-has-no-result", title="Speed job has no result")
    return path


def orders_openapi() -> dict:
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


@router.post("/order-spectra", status_code=202, response_model=JobStatusBody, openapi_extra=orders_openapi(),
             responses=problem_responses(400, 404, 408, 409, 413, 415, 422, 429),
             summary="Start an order-spectrum job")
async def post_order_spectrum(request: Request, settings: SettingsDep, store: StoreDep, runner: RunnerDep):
    await check_queue(store, settings)
    content_type = request.headers.get("content-type", "")
    if not content_type.lower().startswith("multipart/form-data"):
        raise Problem(415, "send multipart/form-data with a 'signal' file part and a 'params' JSON part",
                      slug="unsupported-media", title="Unsupported media type")
    job_id = str(uuid.uuid4())
    part = os.path.join(settings.uploads_dir, job_id + PART_SUFFIX)
    job_dir = os.path.join(settings.jobs_dir, job_id)
    sink = Sink(part, settings.max_upload_bytes)
    final = None
    try:
        filenames, values = await parse_multipart(body_chunks(request, settings.upload_idle_timeout_s), content_type,
                                                  {"signal": sink}, {"params": MAX_PARAMS_BYTES}, strict=True)
        sink.close()
        if "params" not in values:
            raise missing_part("params")
        params = order_params_from_json(values["params"])
        filename = safe_filename(filenames["signal"])
        if sink.bytes == 0:
            raise empty_upload("the signal")
        kind = await run_in_threadpool(sniff_signal, part)
        if kind is None:
            raise Problem(415, "the signal is not a WAV, CSV/TXT or NPY file", slug="unsupported-media",
                          title="Unsupported media type")
        final = os.path.join(settings.uploads_dir, f"{job_id}.{kind}")
        os.replace(part, final)
        try:
            async with probe_slots():
                channels, file_fs = await run_in_threadpool(probe_signal, final, kind, params.fs)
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
            raise param_problem("; ".join(f"{'.'.join(e['loc'][2:])}: {e['msg']}" for e in errors), errors)
        if isinstance(params.speed, IasSpeed):
            src = await run_in_threadpool(speed_job_result, store, params.speed.job_id)
            os.makedirs(job_dir, exist_ok=True)
            try:
                await run_in_threadpool(shutil.copyfile, src, speed_result_path(settings.jobs_dir, job_id))
            except FileNotFoundError:  # deleted meanwhile
                raise Problem(409, f"speed.job_id: video job {params.speed.job_id} has no result",
                              slug="speed-job-has-no-result", title="Speed job has no result") from None
        row = await run_in_threadpool(
            store.create, JobKind.ORDERS, params.model_dump(mode="json"), job_id=job_id, input_filename=filename,
            input_bytes=sink.bytes, input_sha256=sink.sha.hexdigest(), input_path=final, total=STEPS,
            max_queued=settings.max_queued)
        if row is None:
            raise queue_full()
    except BaseException:
        sink.discard(final)
        shutil.rmtree(job_dir, ignore_errors=True)
        raise
    runner.wake()
    return status_response(row, 202, {"Location": f"/v1/jobs/{job_id}"})
