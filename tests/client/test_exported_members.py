"""The public surface of ``service.client``, pinned (after httpx's tests/test_exported_members.py).

Adding or removing a public name is an API change: do it on purpose, here too.
"""

import service.client

EXPORTED = [
    "Client", "AsyncClient", "Job", "JobStatus", "Problem", "OrdertrackError", "ApiError", "BadRequest",
    "Unauthorized", "NotFound", "Conflict", "PayloadTooLarge", "UnsupportedMediaType", "ValidationFailed",
    "TooManyRequests", "ServerError", "ServiceUnavailable", "ConnectionFailed", "RequestTimeout", "JobError",
    "JobFailed", "JobCancelled", "WaitTimeout", "ias_arrays", "track_arrays", "spectrum_arrays", "TrackArrays",
    "SpectrumArrays", "speed_spec", "CHUNK",
]
METHODS = {
    "Client": ["close", "health", "job", "jobs", "order_spectrum", "ready", "submit_video"],
    "AsyncClient": ["aclose", "health", "job", "jobs", "order_spectrum", "ready", "submit_video"],
    "Job": ["cancel", "delete", "overlay", "plot", "result", "speed_csv", "status", "url", "wait", "waveform_csv"],
}


def test_all_imports_are_exported():
    public = [name for name in vars(service.client) if not name.startswith("_")]
    assert sorted(service.client.__all__) == sorted(public)


def test_exported_members_are_pinned():
    assert service.client.__all__ == EXPORTED
    for name in EXPORTED:
        assert name == "CHUNK" or getattr(service.client, name).__module__.startswith("service.client"), name


def test_public_methods_are_pinned():
    for cls, methods in METHODS.items():
        klass = getattr(service.client, cls)
        assert sorted(n for n in dir(klass) if not n.startswith("_")) == methods, cls


def test_errors_are_one_family():
    errors = [getattr(service.client, n) for n in EXPORTED if isinstance(getattr(service.client, n), type)
              and issubclass(getattr(service.client, n), Exception)]
    assert errors and all(issubclass(e, service.client.OrdertrackError) for e in errors)
