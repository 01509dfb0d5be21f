"""``POST /v1/order-spectra``: upload a signal and start an order-spectrum job.

Multipart: the ``signal`` file (WAV, CSV/TXT or NPY, streamed to disk) and a
JSON ``params`` part checked by :class:`~engine.orders.models.OrderParams`. A
video job as the speed source is named by its ``job_id`` (never by a server
path); its result is copied next to the new job at submission.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from engine.errors import InputError
from engine.orders.models import IasSpeed, OrderParams, ProfileSpeed, TachoSpeed

from ...jobs.orders import STEPS, speed_result_path
from ...store import FINISHED, JobKind, JobStatus, Store
from ..deps import RunnerDep, SettingsDep, StoreDep, check_queue
from ..problems import Problem, empty_upload, problem_responses, queue_full, validation_errors
from ..schemas import JobStatus as JobStatusBody
from ..uploads import (MULTIPART_OVERHEAD, PART_SUFFIX, Sink, body_chunks, check_upload_room, disk_full,
                       missing_part, parse_multipart, probe_slots, remove, safe_filename, storage_full)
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


def probe_signal(path: str, kind: str, fs: float | None) -> tuple[int, float | None, int]:
    """(channels, sample rate from the file or None, samples per channel: estimated from the
    first 64 KiB for a CSV) without loading the whole file; InputError when unreadable."""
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
            return 1, None, int(arr.shape[0])
        rows, cols = arr.shape
        transposed = rows < cols and rows <= 16
        return (rows if transposed else cols), None, int(cols if transposed else rows)
    if kind == "wav":
        try:
            rate, data = _read_wav(path)
        except Exception as exc:  # scipy's parser fails in many ways on hostile bytes
            raise InputError(f"{name}: not a readable WAV file ({type(exc).__name__}: {exc})") from None
        if data.size == 0:
            raise InputError(f"{name}: the WAV file has no samples")
        if fs is not None and abs(float(fs) - rate) > 1e-6 * rate:
            raise InputError(f"fs {fs:g} contradicts the WAV rate {rate} Hz")
        return (1 if data.ndim == 1 else int(data.shape[1])), float(rate), int(data.shape[0])
    from engine.orders.io import read_table

    with open(path, "rb") as fh:
        head = fh.read(1 << 16)
        more = bool(fh.read(1))
    if more and b"\n" in head:
        head = head[: head.rindex(b"\n") + 1]
    total = os.path.getsize(path)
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
    rows = int(arr.shape[0])
    n = rows if not more else int(np.ceil(rows * total / max(1, len(head))))  # the head's rows per byte
    return int(arr.shape[1]), None, n


def param_problem(detail: str, errors: list[dict]) -> Problem:
    return Problem(422, detail, slug="validation-error", title="Invalid order parameters", errors=errors)


#: Highest sample rate accepted, Hz (a vibration DAQ samples at most a few hundred kHz).
MAX_FS_HZ = 10_000_000.0
#: Range of the gear ratio between the speed source's shaft and the analysed one.
RATIO_RANGE = (1e-6, 1e6)


def non_finite(obj, loc: tuple = ()) -> list[tuple]:
    """Paths of the NaN / Infinity numbers in a parsed JSON value (Python's json reads
    ``NaN``, ``Infinity`` and ``1e999`` as such)."""
    if isinstance(obj, float):
        return [] if math.isfinite(obj) else [loc]
    if isinstance(obj, dict):
        return [p for k, v in obj.items() for p in non_finite(v, loc + (str(k),))]
    if isinstance(obj, list):
        return [p for i, v in enumerate(obj) for p in non_finite(v, loc + (str(i),))]
    return []


def check_ranges(params: OrderParams) -> None:
    """What the model lets through but no analysis can use: 422 naming the field."""
    errors = []
    if params.fs is not None and params.fs > MAX_FS_HZ:
        errors.append({"loc": ["body", "params", "fs"], "type": "less_than_equal",
                       "msg": f"{params.fs:g} Hz is out of range (at most {MAX_FS_HZ:g} Hz)"})
    lo, hi = RATIO_RANGE
    if not (lo <= params.ratio <= hi):
        errors.append({"loc": ["body", "params", "ratio"], "type": "value_error",
                       "msg": f"{params.ratio:g} is out of range ({lo:g} .. {hi:g})"})
    if errors:
        raise param_problem("; ".join(f"{'.'.join(e['loc'][2:])}: {e['msg']}" for e in errors), errors)


def nyquist_problems(params: OrderParams, fs_hz: float | None) -> None:
    """422 naming the field when a frequency of the params is at or above the Nyquist frequency
    of a known sample rate (the high-pass cut-off; a stated fixed line would never be seen)."""
    if not fs_hz:
        return
    nyq = 0.5 * float(fs_hz)
    errors = []
    if params.highpass_hz is not None and params.highpass_hz >= nyq:
        errors.append({"loc": ["body", "params", "highpass_hz"], "type": "less_than",
                       "msg": f"{params.highpass_hz:g} Hz is at or above the Nyquist frequency {nyq:g} Hz"})
    for i, f in enumerate(params.fixed_hz or []):
        if f >= nyq:
            errors.append({"loc": ["body", "params", "fixed_hz", i], "type": "less_than",
                           "msg": f"{f:g} Hz is at or above the Nyquist frequency {nyq:g} Hz"})
    if errors:
        raise param_problem("; ".join(f"{'.'.join(map(str, e['loc'][2:]))}: {e['msg']}" for e in errors), errors)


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
    bad = non_finite(obj)
    if bad:
        errors = [{"loc": ["body", "params", *p], "msg": "must be a finite number (not NaN or infinity)",
                   "type": "finite_number"} for p in bad]
        raise param_problem("; ".join(f"{'.'.join(e['loc'][2:])}: {e['msg']}" for e in errors), errors)
    if speed is None:
        raise param_problem("params.speed: a speed source is required",
                            [{"loc": ["body", "params", "speed"], "msg": "field required", "type": "missing"}])
    try:
        params = OrderParams.model_validate(obj)
    except ValidationError as exc:
        errors = []
        for e in validation_errors(exc.errors()):
            e["loc"] = ["body", "params"] + e["loc"]
            errors.append(e)
        raise param_problem("invalid order parameters: " + "; ".join(
            f"{'.'.join(e['loc'][2:]) or 'params'}: {e['msg']}" for e in errors), errors) from None
    check_ranges(params)
    return params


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


def ias_curve(path: str) -> tuple[list[float], list[float | None]]:
    """(t_s, rev_per_s) of a video job's result file (null where the speed is unknown)."""
    try:
        with open(path, "rb") as fh:
            ias = json.load(fh)["ias"]
        return ias["t_s"], ias["rev_per_s"]
    except (OSError, ValueError, KeyError, TypeError):
        return [], []


def speed_span_revolutions(t_s, rev_per_s, offset_s: float, ratio: float,
                           duration_s: float) -> tuple[float, float, float]:
    """(revolutions, lowest speed, top speed) of the analysed shaft over the part of a speed curve
    that overlaps the signal (times shifted by ``offset_s``; unknown samples skipped)."""
    import numpy as np

    t = np.asarray(t_s, dtype=float)
    v = np.array([np.nan if x is None else x for x in rev_per_s], dtype=float) if len(rev_per_s) else np.zeros(0)
    keep = np.isfinite(t) & np.isfinite(v) if t.size == v.size else np.zeros(0, bool)
    t, v = t[keep] + offset_s, np.clip(v[keep], 0, None) * ratio
    if t.size < 2:
        return 0.0, 0.0, 0.0
    inside = (t >= 0) & (t <= duration_s)
    lo, hi = max(0.0, float(t[0])), min(duration_s, float(t[-1]))
    if hi <= lo:
        return 0.0, 0.0, 0.0
    grid = np.union1d(t[inside], [lo, hi])
    vg = np.interp(grid, t, v)
    revs = float(np.trapezoid(vg, grid) if hasattr(np, "trapezoid") else np.trapz(vg, grid))
    return revs, float(vg.min()), float(vg.max())


def check_memory(params: OrderParams, settings, n_samples: int, channels: int, fs_hz: float | None,
                 curve) -> None:
    """422 naming the parameter when the analysis would need more memory than
    ``max_analysis_mb`` (the engine's estimate, from the sizes known at submission)."""
    from engine.errors import BadParameter
    from engine.orders.analysis import check_analysis_memory

    if not fs_hz:
        return
    offset = getattr(params.speed, "time_offset_s", 0.0) or 0.0
    revs, v_min, v_max = speed_span_revolutions(curve[0], curve[1], offset, params.ratio, n_samples / fs_hz)
    try:
        check_analysis_memory(params, settings.max_analysis_bytes, n_samples=n_samples, fs_hz=fs_hz,
                              revolutions=revs, max_rev_per_s=v_max or None, channels=channels)
    except BadParameter as exc:
        loc = ["body", "signal"] if exc.param == "signal" else ["body", "params", exc.param]
        raise Problem(422, str(exc), slug="analysis-too-large", title="Analysis too large",
                      errors=[{"loc": loc, "msg": str(exc).split(": ", 1)[-1], "type": "too_large"}]) from None


def check_step_sizes(params: OrderParams, n_samples: int, fs_hz: float | None, curve) -> None:
    """422 naming map_rpm_step or track_time_step_s when it is too fine for the speeds (of the
    speed curve, when known at submission) or the time (the signal's duration) it divides
    (:func:`engine.orders.analysis.check_steps`)."""
    from engine.errors import BadParameter
    from engine.orders.analysis import check_steps

    if not fs_hz:
        return
    rng = None
    if curve is not None:
        offset = getattr(params.speed, "time_offset_s", 0.0) or 0.0
        revs, v_min, v_max = speed_span_revolutions(curve[0], curve[1], offset, params.ratio, n_samples / fs_hz)
        rng = (v_min, v_max) if v_max > 0 else None
    try:
        check_steps(params, rev_per_s=rng, span_s=n_samples / fs_hz)
    except BadParameter as exc:
        raise param_problem(str(exc), [{"loc": ["body", "params", exc.param], "type": "value_error",
                                        "msg": str(exc).split(": ", 1)[-1]}]) from None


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
             responses=problem_responses(400, 404, 408, 409, 413, 415, 422, 429, 507),
             summary="Start an order-spectrum job")
async def post_order_spectrum(request: Request, settings: SettingsDep, store: StoreDep, runner: RunnerDep):
    await check_queue(store, settings)
    content_type = request.headers.get("content-type", "")
    if not content_type.lower().startswith("multipart/form-data"):
        raise Problem(415, "send multipart/form-data with a 'signal' file part and a 'params' JSON part",
                      slug="unsupported-media", title="Unsupported media type")
    check_upload_room(request, settings, MAX_PARAMS_BYTES + MULTIPART_OVERHEAD)
    job_id = str(uuid.uuid4())
    part = os.path.join(settings.uploads_dir, job_id + PART_SUFFIX)
    job_dir = os.path.join(settings.jobs_dir, job_id)
    sink = Sink(part, settings.max_upload_bytes, min_free=settings.min_free_bytes)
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
                channels, file_fs, n_samples = await run_in_threadpool(probe_signal, final, kind, params.fs)
        except InputError as exc:
            raise Problem(422, str(exc), slug="unreadable-signal", title="Signal cannot be read") from None
        errors = []
        if params.fs is None and file_fs is None:
            errors.append(({"loc": ["body", "params", "fs"], "msg": "required: the file has no sample rate",
                            "type": "missing"}))
        # an index is checked here, before the job is queued; a name (str) is resolved by the job
        # against the file's own names, which fails the job with a message naming the column
        if isinstance(params.column, int) and params.column >= channels:
            errors.append({"loc": ["body", "params", "column"], "type": "value_error",
                           "msg": f"the signal has {channels} column(s)"})
        for i, col in enumerate(params.columns or []):
            if isinstance(col, int) and col >= channels:
                errors.append({"loc": ["body", "params", "columns", i], "type": "value_error",
                               "msg": f"the signal has {channels} column(s)"})
        if isinstance(params.speed, TachoSpeed) and isinstance(params.speed.tacho_column, int) \
                and params.speed.tacho_column >= channels:
            errors.append({"loc": ["body", "params", "speed", "tacho_column"], "type": "value_error",
                           "msg": f"the signal has {channels} column(s)"})
        if errors:
            raise param_problem("; ".join(f"{'.'.join(map(str, e['loc'][2:]))}: {e['msg']}" for e in errors), errors)
        fs_hz = params.fs if params.fs is not None else file_fs
        nyquist_problems(params, fs_hz)
        speed_curve = None
        if isinstance(params.speed, IasSpeed):
            src = await run_in_threadpool(speed_job_result, store, params.speed.job_id)
            os.makedirs(job_dir, exist_ok=True)
            copy = speed_result_path(settings.jobs_dir, job_id)
            try:
                await run_in_threadpool(shutil.copyfile, src, copy)
            except FileNotFoundError:  # deleted meanwhile
                raise Problem(409, f"speed.job_id: video job {params.speed.job_id} has no result",
                              slug="speed-job-has-no-result", title="Speed job has no result") from None
            except OSError as exc:
                if disk_full(exc):
                    raise storage_full("the server's disk is full: the job cannot be stored; "
                                       "try again when space has been freed") from None
                raise
            speed_curve = await run_in_threadpool(ias_curve, copy)
        elif isinstance(params.speed, ProfileSpeed):
            speed_curve = (params.speed.t_s, params.speed.speed_rev_per_s())
        # the steps against the signal's duration and (when known) the speeds; a tacho's speed is
        # known only once the job reads it: its speed bins, and its memory, are checked there
        await run_in_threadpool(check_step_sizes, params, n_samples, fs_hz, speed_curve)
        if speed_curve is not None:
            await run_in_threadpool(check_memory, params, settings, n_samples, channels, fs_hz, speed_curve)
        row = await run_in_threadpool(
            store.create, JobKind.ORDERS, params.model_dump(mode="json"), job_id=job_id, input_filename=filename,
            input_bytes=sink.bytes, input_sha256=sink.sha.hexdigest(), input_path=final, total=STEPS,
            max_queued=settings.max_queued, options={"max_analysis_mb": settings.max_analysis_mb})
        if row is None:
            raise queue_full()
    except BaseException:
        sink.discard(final)
        shutil.rmtree(job_dir, ignore_errors=True)
        raise
    runner.wake()
    return status_response(row, 202, {"Location": f"/v1/jobs/{job_id}"})
