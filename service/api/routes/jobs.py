"""``/v1/jobs``: list, status, progress events, result files, cancel and delete."""

from __future__ import annotations

import asyncio
import json
import os
import shutil

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse

from engine.orders.models import OrderSpectrumResult
from engine.tacho.models import TrackResult

from ...jobs.track import speed_csv
from ...store import FINISHED, JobKind, JobStatus
from ..deps import SettingsDep, StoreDep, job_or_404
from ..problems import Problem, problem_responses
from ..schemas import JobList, KindValue, StatusValue, job_status
from ..schemas import JobStatus as JobStatusBody
from ..uploads import remove

router = APIRouter()

#: Retry-After of a job's status while it is queued / running
RETRY_AFTER_S = {JobStatus.QUEUED: "2", JobStatus.RUNNING: "1"}
EVENTS_POLL_S = 0.25


def status_response(row: dict, status_code: int = 200, headers: dict | None = None) -> JSONResponse:
    """A job's status; a polling hint (Retry-After) while it has not finished."""
    headers = dict(headers or {})
    if row["status"] not in FINISHED:
        headers["Retry-After"] = RETRY_AFTER_S[row["status"]]
    return JSONResponse(job_status(row).model_dump(mode="json"), status_code=status_code, headers=headers)


#: A cursor is a job's ``seq``, an SQLite INTEGER: at most 2**63 - 1 (19 digits).
MAX_CURSOR = 2**63 - 1


def cursor_seq(cursor: str | None) -> int | None:
    """The ``seq`` a ``?cursor=`` names; 422 naming ``cursor`` when it cannot be one."""
    if cursor is None:
        return None
    value = int(cursor)  # the pattern made sure it is digits only
    if value > MAX_CURSOR:
        raise Problem(422, f"cursor: {cursor[:40]}{'...' if len(cursor) > 40 else ''} is not a cursor this server "
                           "gave (out of range); pass a next_cursor of an earlier page, or none",
                      slug="validation-error", title="Invalid request parameters",
                      errors=[{"loc": ["query", "cursor"], "msg": f"out of range (at most {MAX_CURSOR})",
                               "type": "less_than_equal"}])
    return value


@router.get("/jobs", response_model=JobList, responses=problem_responses(422), summary="List jobs, newest first")
def list_jobs(store: StoreDep, status: StatusValue | None = Query(None), kind: KindValue | None = Query(None),
              limit: int = Query(50, ge=1, le=500),
              cursor: str | None = Query(None, pattern=r"^[0-9]+$", max_length=400,
                                         description="next_cursor of the previous page")):
    rows = store.list(status=status, kind=kind, limit=limit + 1, before_seq=cursor_seq(cursor))
    nxt = str(rows[limit - 1]["seq"]) if len(rows) > limit else None
    return JobList(jobs=[job_status(r) for r in rows[:limit]], next_cursor=nxt)


@router.get("/jobs/{job_id}", response_model=JobStatusBody, responses=problem_responses(404), summary="Job status")
async def get_job(store: StoreDep, job_id: str):
    # The hot polling path: one primary-key read, done on the event loop (a WAL
    # reader never waits for writers), which saves two thread hand-offs.
    return status_response(job_or_404(store, job_id))


@router.get("/jobs/{job_id}/events", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "'progress' events ({done, total}), then one 'status' event (job status)"},
                       **problem_responses(404)},
            summary="Server-Sent Events: progress and the final status")
async def job_events(request: Request, store: StoreDep, job_id: str):
    row = await run_in_threadpool(job_or_404, store, job_id)

    async def events():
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
            await asyncio.sleep(EVENTS_POLL_S)
            current = await run_in_threadpool(store.get, job_id)

    return StreamingResponse(events(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


def finished_file(store, job_id: str, key: str) -> str:
    """The path in column ``key`` of a succeeded job (409 while it runs, or when it has none)."""
    row = job_or_404(store, job_id)
    if row["status"] not in FINISHED:
        raise Problem(409, f"job {job_id} is {row['status']}; the result is not ready", slug="job-not-finished",
                      title="Job not finished", headers={"Retry-After": "1"})
    if row["status"] != JobStatus.SUCCEEDED or not row[key] or not os.path.exists(row[key]):
        raise Problem(409, f"job {job_id} is {row['status']} and has no result", slug="job-has-no-result",
                      title="Job has no result")
    return row[key]


@router.get("/jobs/{job_id}/result", responses={200: {"model": TrackResult | OrderSpectrumResult,
                                                      "description": "a video job's TrackResult or an order job's "
                                                                     "OrderSpectrumResult"},
                                                **problem_responses(404, 409)},
            summary="Result JSON (the same JSON the CLI writes)")
def get_result(store: StoreDep, job_id: str):
    return FileResponse(finished_file(store, job_id, "result_path"), media_type="application/json")


@router.get("/jobs/{job_id}/result.csv", response_class=Response,
            responses={200: {"content": {"text/csv": {}}}, **problem_responses(404, 409)},
            summary="A video job's speed samples as CSV: t_s, rev_per_s, rpm, valid, then each method's "
                    "rev_per_s and valid (the CLI's --csv)")
def get_result_csv(store: StoreDep, job_id: str):
    row = job_or_404(store, job_id)
    if row["kind"] != JobKind.VIDEO:
        raise Problem(404, f"job {job_id} is an order job: its result is the JSON at /v1/jobs/{job_id}/result",
                      slug="no-csv", title="No speed table")
    with open(finished_file(store, job_id, "result_path")) as fh:
        result = TrackResult.model_validate_json(fh.read())
    return Response(speed_csv(result), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="ordertrack-{job_id[:8]}-speed.csv"'})


@router.get("/jobs/{job_id}/waveform.csv", response_class=FileResponse,
            responses={200: {"content": {"text/csv": {}}}, **problem_responses(404, 409)},
            summary="An order job's reconstructed orders (params waveform_orders) as CSV: t_s, then order_<o> "
                    "per order (the CLI's --waveform-csv)")
def get_waveform_csv(store: StoreDep, job_id: str):
    from ...jobs.orders import WAVEFORM_CSV

    row = job_or_404(store, job_id)
    if row["kind"] != JobKind.ORDERS or not (row.get("params") or {}).get("waveform_orders"):
        raise Problem(404, f"job {job_id} has no waveform table (submit an order job with waveform_orders)",
                      slug="no-waveform", title="No waveform table")
    path = os.path.join(os.path.dirname(finished_file(store, job_id, "result_path")), WAVEFORM_CSV)
    if not os.path.exists(path):
        raise Problem(409, f"job {job_id} has no waveform table", slug="job-has-no-result", title="Job has no result")
    return FileResponse(path, media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="ordertrack-{job_id[:8]}-waveform.csv"'})


@router.get("/jobs/{job_id}/plot.png", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}}}, **problem_responses(404, 409)},
            summary="IAS plot (video job) or order spectrum plot (order job)")
def get_plot(store: StoreDep, job_id: str):
    return FileResponse(finished_file(store, job_id, "plot_path"), media_type="image/png")


@router.get("/jobs/{job_id}/overlay.mp4", response_class=FileResponse,
            responses={200: {"content": {"video/mp4": {}}}, **problem_responses(404, 409)},
            summary="Fitted templates over the frames (video jobs submitted with overlay=true)")
def get_overlay(store: StoreDep, job_id: str):
    row = job_or_404(store, job_id)
    if row["kind"] != JobKind.VIDEO or not (row.get("options") or {}).get("overlay"):
        raise Problem(404, f"job {job_id} has no overlay (submit the video with ?overlay=true)",
                      slug="no-overlay", title="No overlay")
    return FileResponse(finished_file(store, job_id, "overlay_path"), media_type="video/mp4")


@router.delete("/jobs/{job_id}", status_code=200, response_model=JobStatusBody,
               responses={202: {"model": JobStatusBody, "description": "cancel requested; the worker stops shortly"},
                          204: {"description": "finished job and its files deleted"}, **problem_responses(404)},
               summary="Cancel a queued/running job, or delete a finished one")
def delete_job(store: StoreDep, settings: SettingsDep, job_id: str):
    row = job_or_404(store, job_id)
    if row["status"] in FINISHED:
        store.delete(job_id)
        shutil.rmtree(os.path.join(settings.jobs_dir, job_id), ignore_errors=True)
        if row["input_path"] and os.path.dirname(os.path.abspath(row["input_path"])) == os.path.abspath(
                settings.uploads_dir):
            remove(row["input_path"])
        return Response(status_code=204)
    row = store.cancel(job_id)
    return status_response(row, 200 if row["status"] == JobStatus.CANCELLED else 202)
