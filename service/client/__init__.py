"""Python client of the ordertrack REST API (needs httpx, not the server).

Everything public is importable from here; the modules behind it are private.
"""

from ._client import (
    Client, AsyncClient, Job, JobStatus, Problem, OrdertrackError,
    ApiError, BadRequest, Unauthorized, NotFound, Conflict, PayloadTooLarge,
    UnsupportedMediaType, ValidationFailed, TooManyRequests, ServerError, ServiceUnavailable, ConnectionFailed,
    RequestTimeout, JobError, JobFailed, JobCancelled, WaitTimeout, ias_arrays,
    track_arrays, spectrum_arrays, TrackArrays, SpectrumArrays,
    speed_spec, CHUNK,
)

__all__ = ['Client', 'AsyncClient', 'Job', 'JobStatus', 'Problem', 'OrdertrackError', 'ApiError', 'BadRequest', 'Unauthorized', 'NotFound', 'Conflict', 'PayloadTooLarge', 'UnsupportedMediaType', 'ValidationFailed', 'TooManyRequests', 'ServerError', 'ServiceUnavailable', 'ConnectionFailed', 'RequestTimeout', 'JobError', 'JobFailed', 'JobCancelled', 'WaitTimeout', 'ias_arrays', 'track_arrays', 'spectrum_arrays', 'TrackArrays', 'SpectrumArrays', 'speed_spec', 'CHUNK']
