"""openapi/openapi.json is generated from the app: regenerate with
``PYTHONPATH=. python -m service.api.app > openapi/openapi.json``."""

import json
import os

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_committed_openapi_matches_app():
    from service.api.app import openapi_text

    with open(os.path.join(ROOT, "openapi", "openapi.json")) as fh:
        committed = fh.read()
    assert json.loads(committed) == json.loads(openapi_text()), (
        "openapi/openapi.json is stale: PYTHONPATH=. python -m service.api.app > openapi/openapi.json")


def test_every_operation_declares_problem_responses():
    from service.api.app import app

    spec = app.openapi()
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            errors = {code: r for code, r in op["responses"].items() if code[0] in "45"}
            if path.startswith("/v1"):
                assert "401" in errors, (method, path)
            for code, resp in errors.items():
                assert list(resp["content"]) == ["application/problem+json"], (method, path, code)
    assert "ProblemDetail" in spec["components"]["schemas"]
    assert "HTTPValidationError" not in json.dumps(spec)


def test_app_without_the_page():
    from service.api.app import create_app

    spec = create_app(web=False).openapi()
    assert "/v1/videos/preview" not in spec["paths"] and "/v1/jobs/{job_id}/frames/{index}" not in spec["paths"]
    assert {"/v1/videos", "/v1/order-spectra", "/v1/jobs", "/healthz", "/readyz"} <= set(spec["paths"])
    paths = {getattr(r, "path", None) for r in create_app(web=False).routes}
    assert "/" not in paths and "/static" not in paths
