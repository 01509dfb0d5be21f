"""Schemathesis against a real server, driven by the committed openapi/openapi.json.

Every operation gets a bounded number of generated requests (valid and
invalid ones); none may be answered with a server error, and every response
must match the spec (status code declared, content type, headers, body
schema), and invalid requests must be rejected.
"""

from __future__ import annotations

import json
import os

import pytest

schemathesis = pytest.importorskip("schemathesis")

from hypothesis import HealthCheck, Phase, settings  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (  # noqa: E402
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.server import ROOT, Server, wait_job  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:Skipped test cases with unsupported payload media types")

MAX_EXAMPLES = int(os.environ.get("ORDERTRACK_SCHEMATHESIS_EXAMPLES", "20"))
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_headers_conformance,
          response_schema_conformance, negative_data_rejection]


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    # small upload limit and a short idle timeout keep generated bodies cheap
    import io

    import numpy as np

    from engine.synth.video import preset, render_video

    tmp = tmp_path_factory.mktemp("svc_fuzz")
    clip = str(tmp / "clip.mp4")
    render_video(clip, preset("phone", width=640, height=360, seconds=1.0, profile="steady", seed=3))
    srv = Server(str(tmp / "data"), "--max-upload-mb", "2", "--upload-idle-timeout-s", "5")
    try:
        ids = [srv.client.post("/v1/videos", params={"stages": 1, "overlay": "true"},
                               content=open(clip, "rb").read()).json()["id"]]
        buf = io.BytesIO()
        np.save(buf, np.sin(np.arange(4000) * 0.3))
        for t_s in ([0, 4], [10, 11]):  # succeeds; fails (no overlap)
            r = srv.client.post("/v1/order-spectra", files={
                "signal": ("s.npy", buf.getvalue()),
                "params": (None, json.dumps({"fs": 1000, "max_order": 4, "map": True, "tsa": True,
                                             "speed": {"t_s": t_s, "rev_per_s": [5, 5]}}))})
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
        statuses = [wait_job(srv, job_id, timeout=120)["status"] for job_id in ids]
        assert statuses[1:] == ["succeeded", "failed"], statuses
        yield srv, ids
    finally:
        srv.stop()


with open(os.path.join(ROOT, "openapi", "openapi.json")) as _fh:
    schema = schemathesis.openapi.from_dict(json.load(_fh))


@schema.parametrize()
@settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, database=None,
          phases=[Phase.explicit, Phase.generate, Phase.target, Phase.shrink],
          suppress_health_check=list(HealthCheck))
def test_api_conforms_to_its_spec(case, fuzz_server):
    srv, job_ids = fuzz_server
    case.call_and_validate(base_url=srv.url, checks=CHECKS, timeout=30)
    if "job_id" in (case.path_parameters or {}) and case.method.upper() != "DELETE":
        # the same request about real jobs (succeeded, failed; video and orders), so
        # that result, plot, overlay and event responses are checked too
        for job_id in job_ids:
            case.path_parameters = {**case.path_parameters, "job_id": job_id}
            case.call_and_validate(base_url=srv.url, checks=CHECKS, timeout=30)
