"""Pydantic models of the HTTP API (job status, lists, problems, the page's video preview).

``status`` and ``kind`` take the values of :class:`service.store.JobStatus` and
:class:`service.store.JobKind` (inline string enums in the spec).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field

from engine.tacho.models import Quality, Roi

from .. import store

#: the values of a job's ``status`` and ``kind`` (what query parameters accept too)
StatusValue = Literal[tuple(store.JobStatus)]  # type: ignore[valid-type]
KindValue = Literal[tuple(store.JobKind)]  # type: ignore[valid-type]

#: The preview image's longest side (the page maps clicks with the video's own size).
PREVIEW_MAX_SIDE = 1600


class ProblemDetail(BaseModel):
    """RFC 9457 problem details."""

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    errors: list[dict[str, Any]] | None = Field(None, description="validation errors (loc, msg, type)")


class Progress(BaseModel):
    done: int
    total: int


class JobInput(BaseModel):
    filename: str | None = None
    bytes: int | None = None
    sha256: str | None = None


# A job as ``GET /v1/jobs/{id}`` answers it (no docstring: it would be the spec's description).
class JobStatus(BaseModel):
    id: str
    kind: KindValue
    status: StatusValue
    progress: Progress
    created_at: str
    started_at: str | None = None
    finished_at: str | None = None
    params: dict[str, Any]
    input: JobInput
    error: ProblemDetail | None = None
    overlay: bool = Field(False, description="a video job submitted with overlay=true: its fitted templates over "
                                             "the frames are at GET /v1/jobs/{id}/overlay.mp4 once it succeeded")
    quality: Quality | None = Field(
        None, description="a succeeded video job's tracking verdict (its result's meta.quality): good, degraded "
                          "or unusable, with the reasons; a job succeeds even when its video is unusable. "
                          "Null for order jobs, unfinished jobs and results without a verdict")
    chunks: list[ChunkRun] | None = Field(
        None, description="a video job's chunks so far, on the server's own worker pool: a video is tracked in "
                          "chunks of its frames (about 10 s each; the polar method in one), which the pool's "
                          "worker processes share out with the other running jobs' chunks. Null for order jobs, "
                          "queued jobs, a video of one chunk and the polar method (run in one piece, in one "
                          "worker) and the Dask executor")


class ChunkRun(BaseModel):
    worker_pid: int = Field(description="process id of the server's pool worker that tracks (tracked) the chunk")
    frames: int = Field(description="frames it has tracked")
    state: Literal["running", "done", "stopped", "failed"] = Field(
        description="done; stopped: its job was cancelled (or went back to the queue) while it ran; failed: it "
                    "raised, or its worker died")


class JobList(BaseModel):
    jobs: list[JobStatus]
    next_cursor: str | None = Field(None, description="pass as ?cursor= for the next (older) page")


class Health(BaseModel):
    status: str


class VideoPreview(BaseModel):
    """First frame of a video and the automatic ROI (nothing is queued)."""

    width: int = Field(description="frame width, px")
    height: int = Field(description="frame height, px")
    fps: float = Field(description="nominal frame rate")
    n_frames: int
    duration_s: float
    codec: str
    image: str = Field(description="the first frame as a data: URL (JPEG, longest side at most "
                                   f"{PREVIEW_MAX_SIDE} px; coordinates are in full-frame px)")
    auto_roi: Roi | None = Field(None, description="automatic ROI (rotation centre, default size); "
                                                   "null when nothing turns")
    auto_roi_error: str | None = Field(None, description="why there is no automatic ROI")
    default_size: int = Field(description="default ROI side for this frame height, px")


def job_status(row: dict) -> JobStatus:
    return JobStatus(
        id=row["id"], kind=row["kind"], status=row["status"],
        progress=Progress(done=row["progress_done"] or 0, total=row["progress_total"] or 0),
        created_at=row["created_at"], started_at=row["started_at"], finished_at=row["finished_at"],
        params=row["params"],
        input=JobInput(filename=row["input_filename"], bytes=row["input_bytes"], sha256=row["input_sha256"]),
        error=row["error"], quality=row.get("quality"), chunks=row.get("chunks"),
        overlay=bool((row.get("options") or {}).get("overlay")),
    )
