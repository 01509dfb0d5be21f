"""RFC 9457 problem details (``application/problem+json``): every error the API answers.

Also how the API words the engine's input errors: an :class:`~engine.errors.InputError`
names a parameter in engine terms (``param``); the API names it as its requests
do (:data:`PARAMETER_NAMES`).
"""

from __future__ import annotations

import logging
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from engine.errors import InputError, MissingParameter

from ..store import JobKind
from .schemas import ProblemDetail

PROBLEM_TYPE = "https://ordertrack.dev/problems/"
MEDIA_TYPE = "application/problem+json"
#: Retry-After of a 429 "queue full"
QUEUE_RETRY_AFTER_S = 10

log = logging.getLogger("ordertrack.app")


def problem_body(status: int, detail: str | None = None, *, slug: str | None = None, title: str | None = None,
                 instance: str | None = None, errors: list | None = None) -> dict:
    try:
        phrase = HTTPStatus(status).phrase
    except ValueError:
        phrase = "Error"
    slug = slug or phrase.lower().replace(" ", "-").replace("'", "")
    body = {
        "type": PROBLEM_TYPE + slug,
        "title": title or phrase,
        "status": status,
        "detail": detail or phrase,
        "instance": instance,
    }
    if errors is not None:
        body["errors"] = errors
    return body


class Problem(Exception):
    """Raise from a route to answer with a problem+json response."""

    def __init__(self, status: int, detail: str, *, slug: str | None = None, title: str | None = None,
                 errors: list | None = None, headers: dict | None = None):
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.slug = slug
        self.title = title
        self.errors = errors
        self.headers = headers or {}

    def response(self, instance: str | None) -> JSONResponse:
        body = problem_body(self.status, self.detail, slug=self.slug, title=self.title, instance=instance,
                            errors=self.errors)
        return problem_response(body, self.headers)


def problem_response(body: dict, headers: dict | None = None) -> JSONResponse:
    return JSONResponse(body, status_code=body["status"], media_type=MEDIA_TYPE, headers=headers or None)


def problem_responses(*codes: int) -> dict:
    """``responses=`` of a route that answers these error statuses (problem+json, in the spec too)."""
    return {c: {"model": ProblemDetail, "content": {MEDIA_TYPE: {}}} for c in codes}


def validation_errors(errors) -> list[dict]:
    """Pydantic/FastAPI error list -> JSON-safe ``errors[]`` entries."""
    out = []
    for err in errors:
        loc = [str(p) for p in err.get("loc", ())]
        out.append({"loc": loc, "msg": str(err.get("msg", "")), "type": str(err.get("type", ""))})
    return out


# -- problems more than one route answers ---------------------------------------
def queue_full() -> Problem:
    return Problem(429, "too many queued jobs; try again later", slug="queue-full", title="Queue full",
                   headers={"Retry-After": str(QUEUE_RETRY_AFTER_S)})


def empty_upload(what: str = "the upload") -> Problem:
    return Problem(422, f"{what} is empty (0 bytes)", slug="empty-upload", title="Empty upload")


# -- the engine's input errors, in the API's words --------------------------------
#: An engine parameter (``InputError.param``) as a job's request names it, where the names differ:
#: a video job's parameters are query parameters of ``POST /v1/videos``, an order job's the
#: fields of its JSON ``params`` part.
PARAMETER_NAMES: dict[JobKind, dict[str, str]] = {
    JobKind.VIDEO: {"center": "center_x and center_y"},
    JobKind.ORDERS: {"time_offset_s": "speed.time_offset_s", "trigger": "speed.trigger"},
}


def input_error_detail(exc: InputError, kind: JobKind | str) -> str:
    """The message of an input error of a ``kind`` job, with a hint naming the request's parameter."""
    name = PARAMETER_NAMES.get(kind, {}).get(exc.param or "")
    if name is None:
        return str(exc)
    return f"{exc}; give {name}" if isinstance(exc, MissingParameter) else f"{exc} (check {name})"


# -- handlers: every error the app answers is a problem ---------------------------
def add_exception_handlers(app: FastAPI) -> None:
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
