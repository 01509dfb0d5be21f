"""RFC 9457 problem details (``application/problem+json``)."""

from __future__ import annotations

from http import HTTPStatus

from fastapi.responses import JSONResponse

PROBLEM_TYPE = "https://ordertrack.dev/problems/"
MEDIA_TYPE = "application/problem+json"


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


def validation_errors(errors) -> list[dict]:
    """Pydantic/FastAPI error list -> JSON-safe ``errors[]`` entries."""
    out = []
    for err in errors:
        loc = [str(p) for p in err.get("loc", ())]
        out.append({"loc": loc, "msg": str(err.get("msg", "")), "type": str(err.get("type", ""))})
    return out
