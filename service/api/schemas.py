"""Pydantic models of the HTTP API (job status, lists, problems)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field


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


class JobStatus(BaseModel):
    id: str
    kind: Literal["video", "orders"]
    status: Literal["queued", "running", "succeeded", "failed", "cancelled"]
    progress: Progress
    created_at: str
    started_at: str | None = None
    finished_at: str | None = None
    params: dict[str, Any]
    input: JobInput
    error: ProblemDetail | None = None


class JobList(BaseModel):
    jobs: list[JobStatus]
    next_cursor: str | None = Field(None, description="pass as ?cursor= for the next (older) page")


class Health(BaseModel):
    status: str


def job_status(row: dict) -> JobStatus:
    return JobStatus(
        id=row["id"], kind=row["kind"], status=row["status"],
        progress=Progress(done=row["progress_done"] or 0, total=row["progress_total"] or 0),
        created_at=row["created_at"], started_at=row["started_at"], finished_at=row["finished_at"],
        params=row["params"],
        input=JobInput(filename=row["input_filename"], bytes=row["input_bytes"], sha256=row["input_sha256"]),
        error=row["error"],
    )
