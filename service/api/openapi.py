"""The OpenAPI document: FastAPI's, with every error a problem+json and the
schemas that multipart parts and ``job_id`` speed sources need."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from engine.orders.models import OrderParams

from .problems import MEDIA_TYPE
from .schemas import ProblemDetail


def _add_schema(schemas: dict, model) -> None:
    """Add a pydantic model's JSON schema (and its ``$defs``) to ``components.schemas``."""
    schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
    for name, sub in schema.pop("$defs", {}).items():
        schemas.setdefault(name, sub)
    schemas.setdefault(model.__name__, schema)


def build_openapi(app: FastAPI) -> dict:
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
    return spec


def use_problem_openapi(app: FastAPI) -> None:
    """``app.openapi()`` builds (once) and returns :func:`build_openapi`'s document."""
    def openapi() -> dict:
        if app.openapi_schema is None:
            app.openapi_schema = build_openapi(app)
        return app.openapi_schema

    app.openapi = openapi
