"""Python client of the ordertrack HTTP API (``ordertrack serve``).

It imports httpx, pydantic and the engine's result models only (no FastAPI,
no server code), so ``pip install ordertrack`` is enough to use it::

    from service.client import Client, ias_arrays

    with Client("http://127.0.0.1:8000") as client:
        job = client.submit_video("fan.mp4", stages=3)
        job.wait(on_progress=lambda done, total: print(done, "/", total))
        result = job.result()                 # engine.tacho.models.TrackResult
        t_s, rev_per_s = ias_arrays(result)   # numpy arrays (NaN where unknown)
        job.plot("ias.png")

Errors: every problem+json answer of the server is raised as an
:class:`ApiError` subclass chosen by status (:class:`Unauthorized`,
:class:`NotFound`, :class:`Conflict`, :class:`PayloadTooLarge`,
:class:`UnsupportedMediaType`, :class:`ValidationFailed`, ...) carrying
``status``, ``title``, ``detail`` (and ``errors`` for validation). A job that
ends badly raises :class:`JobFailed` / :class:`JobCancelled` from
:meth:`Job.wait`; a wait that runs out raises :class:`WaitTimeout`.

:class:`AsyncClient` offers the same calls for asyncio (``await
client.submit_video(...)``, ``await job.wait()``): every operation is written
once, as a generator of effects (send, sleep, read a line, ...) that the two
clients perform with ``httpx.Client`` or ``httpx.AsyncClient``.

Retries: idempotent calls (GET) are retried with exponential backoff on
connection errors, timeouts, 429 and 503 (following ``Retry-After``). Uploads
(POST) and cancel/delete (DELETE, which deletes a job that is already
finished) are sent once.
"""

from __future__ import annotations

import email.utils
import io
import json
import mimetypes
import os
import random
import time
from dataclasses import dataclass, field
from enum import Enum
from http import HTTPStatus
from typing import TYPE_CHECKING, Any, BinaryIO, Callable, Iterator, Union
from urllib.parse import quote

import httpx

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np

    from engine.tacho.models import Quality, TrackResult
    from engine.orders.models import OrderSpectrumResult

__all__ = [
    "Client", "AsyncClient", "Job", "JobStatus", "Problem",
    "OrdertrackError", "ApiError", "BadRequest", "Unauthorized", "NotFound", "Conflict", "PayloadTooLarge",
    "UnsupportedMediaType", "ValidationFailed", "TooManyRequests", "ServerError", "ServiceUnavailable",
    "ConnectionFailed", "RequestTimeout", "JobError", "JobFailed", "JobCancelled", "WaitTimeout",
    "ias_arrays", "track_arrays", "spectrum_arrays", "TrackArrays", "SpectrumArrays",
]


class JobState(str, Enum):
    """The server's job states (``JobStatus.status``; mirrors ``service.store.JobStatus``, which
    this client does not import: it needs no server code)."""

    QUEUED = "queued"
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"

    def __str__(self) -> str:
        return self.value


FINISHED = (JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED)
CHUNK = 1 << 20  # upload chunk, bytes
ProgressCallback = Callable[[int, int], None]
Source = Union[str, "os.PathLike[str]", BinaryIO, bytes]


# -- errors -----------------------------------------------------------------
@dataclass(frozen=True)
class Problem:
    """An RFC 9457 problem (the server's error body, or a job's ``error``)."""

    status: int
    title: str
    detail: str
    type: str = "about:blank"
    instance: str | None = None
    errors: list[dict[str, Any]] | None = None

    @classmethod
    def from_json(cls, body: dict, status: int | None = None) -> "Problem":
        st = int(body.get("status") or status or 0)
        return cls(status=st, title=str(body.get("title") or _phrase(st)), detail=str(body.get("detail") or ""),
                   type=str(body.get("type") or "about:blank"), instance=body.get("instance"),
                   errors=body.get("errors"))


def _phrase(status: int) -> str:
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


class OrdertrackError(Exception):
    """Base of every error this client raises."""


class ApiError(OrdertrackError):
    """The server answered with an error status (a problem+json body when it is ours)."""

    def __init__(self, problem: Problem, response: httpx.Response | None = None):
        super().__init__(f"{problem.status} {problem.title}: {problem.detail}")
        self.problem = problem
        self.response = response
        self.status = problem.status
        self.title = problem.title
        self.detail = problem.detail
        self.type = problem.type
        self.instance = problem.instance
        self.errors = problem.errors
        self.retry_after = _retry_after(response) if response is not None else None


class BadRequest(ApiError):
    """400"""


class Unauthorized(ApiError):
    """401: missing or wrong API key."""


class NotFound(ApiError):
    """404: unknown job (or path)."""


class Conflict(ApiError):
    """409: e.g. the result of a job that has not finished (or has no result)."""


class PayloadTooLarge(ApiError):
    """413: the upload is over the server's limit."""


class UnsupportedMediaType(ApiError):
    """415: the upload is not a video (or signal) file."""


class ValidationFailed(ApiError):
    """422: invalid parameters or an undecodable file; ``errors`` lists the fields."""


class TooManyRequests(ApiError):
    """429: the queue is full; ``retry_after`` says when to try again."""


class ServerError(ApiError):
    """5xx"""


class ServiceUnavailable(ServerError):
    """503"""


_BY_STATUS: dict[int, type[ApiError]] = {
    400: BadRequest, 401: Unauthorized, 404: NotFound, 409: Conflict, 413: PayloadTooLarge,
    415: UnsupportedMediaType, 422: ValidationFailed, 429: TooManyRequests, 503: ServiceUnavailable,
}


class ConnectionFailed(OrdertrackError, ConnectionError):
    """The server could not be reached (after the retries, for idempotent calls)."""


class RequestTimeout(OrdertrackError, TimeoutError):
    """One HTTP request took longer than the client's ``timeout`` (after the retries)."""


class JobError(OrdertrackError):
    """A job did not end with a result; ``job`` is its last :class:`JobStatus`."""

    def __init__(self, message: str, job: "JobStatus"):
        super().__init__(message)
        self.job = job


class JobFailed(JobError):
    """The job failed; ``problem`` (also ``title``, ``detail``) says why."""

    def __init__(self, job: "JobStatus"):
        prob = job.error or Problem(status=0, title="Job failed", detail="the job failed without an error report")
        super().__init__(f"job {job.id} failed: {prob.title}: {prob.detail}", job)
        self.problem = prob
        self.title = prob.title
        self.detail = prob.detail
        self.type = prob.type


class JobCancelled(JobError):
    """The job was cancelled."""

    def __init__(self, job: "JobStatus"):
        super().__init__(f"job {job.id} was cancelled", job)


class WaitTimeout(JobError, TimeoutError):
    """:meth:`Job.wait` ran out of time; the job goes on on the server."""

    def __init__(self, job: "JobStatus", timeout: float):
        super().__init__(f"job {job.id} is still {job.status} after {timeout:g} s "
                         f"({job.done}/{job.total} frames)", job)
        self.timeout = timeout


def _retry_after(response: httpx.Response | None) -> float | None:
    """``Retry-After`` in seconds (delta-seconds or an HTTP date), or None."""
    if response is None:
        return None
    raw = response.headers.get("retry-after")
    if not raw:
        return None
    try:
        return max(0.0, float(raw))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(raw)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def error_from_response(response: httpx.Response) -> ApiError:
    """The typed :class:`ApiError` for an error response (problem+json or not)."""
    status = response.status_code
    problem = None
    try:
        body = response.json()
        if isinstance(body, dict) and ("title" in body or "detail" in body):
            problem = Problem.from_json(body, status)
    except (ValueError, UnicodeDecodeError):
        pass
    if problem is None:  # not ours (a proxy?): keep what it said
        text = response.text.strip()[:500] if response.content else ""
        problem = Problem(status=status, title=_phrase(status), detail=text or _phrase(status))
    cls = _BY_STATUS.get(status) or (ServerError if status >= 500 else ApiError)
    return cls(problem, response)


# -- job status ---------------------------------------------------------------
@dataclass(frozen=True)
class JobStatus:
    """``GET /v1/jobs/{id}``, parsed. ``retry_after`` is the server's polling hint (s).

    ``quality``: a succeeded video job's tracking verdict, the engine's
    :class:`~engine.tacho.models.Quality` (``verdict`` good / degraded /
    unusable, ``valid_fraction``, ``reasons``); None for order jobs and
    unfinished ones. A job whose video is unusable still *succeeded*: check
    ``quality.verdict`` before trusting its speed."""

    id: str
    kind: str
    status: str
    done: int = 0
    total: int = 0
    created_at: str | None = None
    started_at: str | None = None
    finished_at: str | None = None
    params: dict[str, Any] = field(default_factory=dict)
    input: dict[str, Any] = field(default_factory=dict)
    error: Problem | None = None
    retry_after: float | None = None
    quality: "Quality | None" = None
    overlay: bool = False  # submitted with overlay=True: Job.overlay(path) saves it once it succeeded

    @property
    def finished(self) -> bool:
        return self.status in FINISHED

    @property
    def succeeded(self) -> bool:
        return self.status == JobState.SUCCEEDED

    @classmethod
    def from_json(cls, body: dict, retry_after: float | None = None) -> "JobStatus":
        prog = body.get("progress") or {}
        err = body.get("error")
        return cls(id=body["id"], kind=body.get("kind", ""), status=body["status"],
                   done=int(prog.get("done") or 0), total=int(prog.get("total") or 0),
                   created_at=body.get("created_at"), started_at=body.get("started_at"),
                   finished_at=body.get("finished_at"), params=body.get("params") or {},
                   input=body.get("input") or {}, error=Problem.from_json(err) if err else None,
                   retry_after=retry_after, quality=_quality(body.get("quality")),
                   overlay=bool(body.get("overlay")))


def _quality(body: dict | None) -> "Quality | None":
    """The status's verdict as the engine's model (imported only when there is one)."""
    if not body:
        return None
    from engine.tacho.models import Quality

    return Quality.model_validate(body)


# -- uploads ------------------------------------------------------------------
class _Upload:
    """A body source: streamed from disk in :data:`CHUNK` pieces, never read whole."""

    def __init__(self, source: Source, filename: str | None = None, default_name: str = "upload"):
        self._owned = None
        if isinstance(source, (bytes, bytearray, memoryview)):
            self.fh: BinaryIO = io.BytesIO(bytes(source))
            name = None
        elif isinstance(source, (str, os.PathLike)):
            path = os.fspath(source)
            self.fh = self._owned = open(path, "rb")
            name = os.path.basename(path)
        elif hasattr(source, "read"):
            self.fh = source  # type: ignore[assignment]
            name = getattr(source, "name", None)
            name = os.path.basename(name) if isinstance(name, str) else None
        else:
            raise TypeError(f"expected a path, a binary file object or bytes, not {type(source).__name__}")
        self.filename = filename or name or default_name
        self.size = self._remaining()

    def _remaining(self) -> int | None:
        try:
            pos = self.fh.tell()
            try:
                end = os.fstat(self.fh.fileno()).st_size
            except (AttributeError, OSError, io.UnsupportedOperation):
                end = self.fh.seek(0, os.SEEK_END)
                self.fh.seek(pos)
            return max(0, end - pos)
        except (AttributeError, OSError, io.UnsupportedOperation):
            return None

    def chunks(self, on_upload: ProgressCallback | None = None) -> Iterator[bytes]:
        sent = 0
        total = self.size or 0
        while True:
            data = self.fh.read(CHUNK)
            if not data:
                break
            sent += len(data)
            if on_upload is not None:
                on_upload(sent, total)
            yield data

    def close(self) -> None:
        if self._owned is not None:
            self._owned.close()


class _MultipartFile:
    """File-like view of an upload for httpx's multipart encoder (which reads it in
    chunks): positions are relative to where the upload starts, so httpx can
    learn its length (a Content-Length instead of chunked encoding) and rewind
    to the start without touching what precedes it. Reports upload progress."""

    def __init__(self, upload: _Upload, on_upload: ProgressCallback | None):
        self._fh = upload.fh
        self._size = upload.size
        self._start = upload.fh.tell() if upload.size is not None else 0
        self._sent = 0
        self._cb = on_upload

    def read(self, n: int = -1) -> bytes:
        data = self._fh.read(CHUNK if n is None or n < 0 else min(n, CHUNK))
        self._sent += len(data)
        if data and self._cb is not None:
            self._cb(self._sent, self._size or 0)
        return data

    def tell(self) -> int:
        if self._size is None:
            raise io.UnsupportedOperation("not seekable")
        return self._fh.tell() - self._start

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if self._size is None:
            raise io.UnsupportedOperation("not seekable")
        base = {os.SEEK_SET: 0, os.SEEK_CUR: self.tell(), os.SEEK_END: self._size}[whence]
        pos = min(max(0, base + offset), self._size)
        self._fh.seek(self._start + pos)
        if pos == 0:
            self._sent = 0
        return pos


def _content_disposition(filename: str) -> str:
    ascii_name = "".join(ch if 32 <= ord(ch) < 127 and ch not in '"\\' else "_" for ch in filename)
    return f"attachment; filename=\"{ascii_name}\"; filename*=UTF-8''{quote(filename, safe='')}"


def _guess_type(filename: str, default: str) -> str:
    ctype, _ = mimetypes.guess_type(filename)
    return ctype or default


# -- effects: what an operation asks its driver to do --------------------------
# Every operation (status, upload, wait, download, ...) is written once, as a
# generator that yields these effects and gets their outcome back; the
# synchronous Client and the AsyncClient only differ in how they perform them.
@dataclass
class _Send:
    method: str
    path: str
    kw: dict
    stream: bool = False


@dataclass
class _Sleep:
    seconds: float


@dataclass
class _ReadBody:  # read (and close) a streamed response
    resp: httpx.Response


@dataclass
class _NextLine:  # the next line of a streamed response, or None at its end
    resp: httpx.Response


@dataclass
class _SaveTo:  # copy a streamed response's body into an open file
    resp: httpx.Response
    fh: BinaryIO


@dataclass
class _Close:
    resp: httpx.Response


class _Base:
    """State and operations shared by :class:`Client` and :class:`AsyncClient`."""

    def __init__(self, base_url: str = "http://127.0.0.1:8000", api_key: str | None = None, *,
                 timeout: float = 30.0, retries: int = 3, backoff: float = 0.5, max_backoff: float = 30.0,
                 headers: dict[str, str] | None = None):
        if api_key is None:
            api_key = os.environ.get("ORDERTRACK_API_KEY") or None
        hdrs = {"Accept": "application/json, application/problem+json", **(headers or {})}
        if api_key:
            hdrs["Authorization"] = f"Bearer {api_key}"
        self.base_url = base_url.rstrip("/")
        self.timeout = timeout
        self.retries = max(0, int(retries))
        self.backoff = backoff
        self.max_backoff = max_backoff
        self._http_kw = dict(base_url=self.base_url, headers=hdrs, timeout=httpx.Timeout(timeout),
                             follow_redirects=False)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.base_url!r})"

    # -- requests ---------------------------------------------------------------
    def _delay(self, attempt: int, response: httpx.Response | None) -> float:
        d = min(self.max_backoff, self.backoff * (2 ** attempt)) * (0.5 + random.random() / 2)
        ra = _retry_after(response)
        if ra is not None:
            d = max(d, min(ra, self.max_backoff))
        return d

    def _request(self, method: str, path: str, *, stream: bool = False, retry: bool | None = None, **kw):
        """One call (a generator); GET/HEAD are retried, everything else is sent once."""
        if retry is None:
            retry = method in ("GET", "HEAD")
        attempts = 1 + (self.retries if retry else 0)
        for attempt in range(attempts):
            last = attempt + 1 == attempts
            try:
                resp = yield _Send(method, path, kw, stream)
            except httpx.TimeoutException as exc:
                if not last:
                    yield _Sleep(self._delay(attempt, None))
                    continue
                raise RequestTimeout(f"{method} {path}: no answer within {self.timeout:g} s "
                                     f"({type(exc).__name__})") from exc
            except httpx.TransportError as exc:
                if not last:
                    yield _Sleep(self._delay(attempt, None))
                    continue
                hint = ""
                if method == "POST" and isinstance(exc, (httpx.WriteError, httpx.RemoteProtocolError,
                                                         httpx.ReadError)):
                    hint = " (the server closed the connection during the upload: is it over the size limit?)"
                raise ConnectionFailed(f"{method} {self.base_url}{path}: {type(exc).__name__}: {exc}{hint}") \
                    from exc
            if resp.status_code in (429, 503) and not last:
                if stream:
                    yield _Close(resp)
                yield _Sleep(self._delay(attempt, resp))
                continue
            if resp.status_code >= 400:
                if stream:
                    yield _ReadBody(resp)
                raise error_from_response(resp)
            return resp
        raise AssertionError("unreachable")  # pragma: no cover

    def _op_json(self, path: str, **kw):
        resp = yield from self._request("GET", path, **kw)
        return resp.json()

    def _op_download(self, path: str, dest: str | os.PathLike):
        dest = os.fspath(dest)
        part = dest + ".part"
        attempts = 1 + self.retries
        for attempt in range(attempts):
            resp = yield from self._request("GET", path, stream=True)
            try:
                with open(part, "wb") as fh:
                    yield _SaveTo(resp, fh)
                os.replace(part, dest)
                return dest
            except httpx.TransportError as exc:
                if attempt + 1 == attempts:
                    raise ConnectionFailed(f"GET {path}: {type(exc).__name__}: {exc}") from exc
                yield _Sleep(self._delay(attempt, None))
            finally:
                if os.path.exists(part):
                    os.remove(part)
        raise AssertionError("unreachable")  # pragma: no cover

    # -- service and jobs ---------------------------------------------------------
    def _op_ready(self):
        try:
            yield from self._request("GET", "/readyz", retry=False)
        except ServiceUnavailable:
            return False
        return True

    def _op_jobs(self, status, kind, limit):
        out: list[Job] = []
        cursor = None
        while True:
            page = 500 if limit is None else max(1, min(500, limit - len(out)))
            q = {k: v for k, v in {"status": status, "kind": kind, "limit": page, "cursor": cursor}.items()
                 if v is not None}
            body = yield from self._op_json("/v1/jobs", params=q)
            out.extend(Job(self, j["id"], JobStatus.from_json(j)) for j in body["jobs"])
            cursor = body.get("next_cursor")
            if not cursor or (limit is not None and len(out) >= limit):
                return out

    def _job_from(self, resp: httpx.Response) -> "Job":
        st = JobStatus.from_json(resp.json(), _retry_after(resp))
        return Job(self, st.id, st)

    def _op_submit_video(self, path_or_file, center, size, stages, profile, seed, readout_s, filename,
                         content_type, on_upload, params):
        q: dict[str, Any] = {"stages": stages, "profile": profile}
        if center is not None:
            cx, cy = center
            q["center_x"], q["center_y"] = cx, cy
        for k, v in {"size": size, "seed": seed, "readout_s": readout_s, **params}.items():
            if v is not None:
                q[k] = ("true" if v else "false") if isinstance(v, bool) else v
        up = _Upload(path_or_file, filename, "video.mp4")
        headers = {"Content-Type": content_type or _guess_type(up.filename, "application/octet-stream"),
                   "Content-Disposition": _content_disposition(up.filename)}
        if up.size is not None:
            headers["Content-Length"] = str(up.size)
        try:
            resp = yield from self._request("POST", "/v1/videos", params=q, content=up.chunks(on_upload),
                                            headers=headers)
        finally:
            up.close()
        return self._job_from(resp)

    def _op_order_spectrum(self, signal, fs, column, speed, time_offset_s, filename, on_upload, params):
        body: dict[str, Any] = {}
        for k, v in {"fs": fs, "column": column, **params}.items():
            if v is not None:
                body[k] = v
        spec = speed_spec(speed, time_offset_s)
        if spec is not None:
            body["speed"] = spec
        if hasattr(signal, "__array__") and not isinstance(signal, (bytes, bytearray, memoryview)) \
                and not hasattr(signal, "read"):
            import numpy as np

            buf = io.BytesIO()
            np.save(buf, np.asarray(signal), allow_pickle=False)
            buf.seek(0)
            signal = buf
            filename = filename or "signal.npy"
        up = _Upload(signal, filename, "signal.npy")
        ctype = _guess_type(up.filename, "application/octet-stream")
        files = [
            ("params", (None, json.dumps(body), "application/json")),
            ("signal", (up.filename, _MultipartFile(up, on_upload), ctype)),
        ]
        try:
            resp = yield from self._request("POST", "/v1/order-spectra", files=files)
        finally:
            up.close()
        return self._job_from(resp)


_SUBMIT_VIDEO_DOC = """Upload a video (streamed from disk) and start a tracking job -> :class:`Job`.

        ``path_or_file``: a path, a binary file object (read from its current
        position) or bytes. ``center`` is the ROI centre ``(x, y)`` in
        full-frame px (automatic when omitted), ``size`` the ROI side; other
        keyword arguments are passed as query parameters (``lowpass_order``,
        ``threshold``, ``overlay=True``, ``method="polar"`` for any rotating
        part, ``symmetry``, ``rpm_min``/``rpm_max`` to settle a blade alias,
        ...), validated by the server (422 :class:`ValidationFailed` on a bad
        one). A blade alias left open is a ``degraded`` result whose
        ``meta.ambiguity`` lists the candidate speeds. ``on_upload(sent_bytes,
        total_bytes)`` follows the upload.
        """

_ORDER_SPECTRUM_DOC = """Upload a signal and start an order-spectrum job -> :class:`Job`.

        ``signal``: a WAV/CSV/NPY file (path or binary file object) or a numpy
        array (sent as NPY). ``speed`` is a finished video :class:`Job` or its
        id (the IAS of that job; ``time_offset_s`` shifts it onto the signal
        clock), a ``(t_s, rev_per_s)`` pair, or a speed spec dict such as
        ``{"tacho_column": 1, "pulses_per_rev": 1}`` (a column index or, for
        a CSV with a header row, its name) or ``{"pulse_times_s": [...],
        "pulses_per_rev": 60, "missing_teeth": 2}`` (or an
        ``engine.orders.models`` speed model). ``column``: the signal's column,
        an index or a header name. Other keyword arguments are order
        parameters (``max_order``, ``window``, ``amplitude``, ``map``,
        ``columns``, ``freq_map``, ``fixed_hz=[46]``, ``db_ref=1e-6``,
        ``sensitivity="100mV/g"``, ``detrend``, ``highpass_hz``,
        ``average="peak-hold"``, ``map_rpm_step``, ``track_time_step_s``,
        ``waveform_orders=[1, 2]`` (then :meth:`Job.waveform_csv`), ...).
        """


# -- the synchronous client -----------------------------------------------------
class Client(_Base):
    """Synchronous client; one connection pool, usable as a context manager.

    Parameters
    ----------
    base_url : str
        e.g. ``"http://127.0.0.1:8000"`` (the ``ordertrack serve`` default).
    api_key : str, optional
        sent as ``Authorization: Bearer <key>``; default ``$ORDERTRACK_API_KEY`` if set
        (``""``: no key).
    timeout : float
        seconds for connecting and for each read/write of one request (an upload
        may take longer in all; only a stalled one times out).
    retries : int
        extra attempts of idempotent calls on connection errors, timeouts, 429 and 503.
    backoff : float
        first retry delay, s (doubled each attempt, with jitter; ``Retry-After`` wins when larger).
    """

    def __init__(self, base_url: str = "http://127.0.0.1:8000", api_key: str | None = None, *,
                 timeout: float = 30.0, retries: int = 3, backoff: float = 0.5, max_backoff: float = 30.0,
                 transport: httpx.BaseTransport | None = None, headers: dict[str, str] | None = None):
        super().__init__(base_url, api_key, timeout=timeout, retries=retries, backoff=backoff,
                         max_backoff=max_backoff, headers=headers)
        self._http = httpx.Client(transport=transport, **self._http_kw)
        self._sleep = time.sleep

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the driver -----------------------------------------------------------------
    def _run(self, op):
        """Run an operation generator to its end, performing its effects."""
        opened: list[httpx.Response] = []
        lines: dict[int, Iterator[str]] = {}
        try:
            value, exc = None, None
            while True:
                try:
                    effect = op.throw(exc) if exc is not None else op.send(value)
                except StopIteration as stop:
                    return stop.value
                value, exc = None, None
                try:
                    value = self._perform(effect, opened, lines)
                except Exception as e:  # handed to the operation, which may handle it
                    exc = e
        finally:
            for resp in opened:
                resp.close()

    def _perform(self, effect, opened, lines):
        if isinstance(effect, _Send):
            req = self._http.build_request(effect.method, effect.path, **effect.kw)
            resp = self._http.send(req, stream=effect.stream)
            if effect.stream:
                opened.append(resp)
            return resp
        if isinstance(effect, _Sleep):
            self._sleep(effect.seconds)
            return None
        if isinstance(effect, _NextLine):
            it = lines.get(id(effect.resp))
            if it is None:
                it = lines[id(effect.resp)] = effect.resp.iter_lines()
            return next(it, None)
        if isinstance(effect, _SaveTo):
            try:
                for chunk in effect.resp.iter_bytes(CHUNK):
                    effect.fh.write(chunk)
            finally:
                effect.resp.close()
            return None
        if isinstance(effect, _ReadBody):
            try:
                return effect.resp.read()
            finally:
                effect.resp.close()
        if isinstance(effect, _Close):
            effect.resp.close()
            return None
        raise TypeError(f"unknown effect {effect!r}")  # pragma: no cover

    # -- the API ------------------------------------------------------------------
    def health(self) -> dict:
        """``GET /healthz``."""
        return self._run(self._op_json("/healthz"))

    def ready(self) -> bool:
        """``GET /readyz``: True when the store is writable and the pool alive."""
        return self._run(self._op_ready())

    def job(self, job_id: str) -> "Job":
        """A handle on an existing job (no request is made until you ask)."""
        return Job(self, str(job_id))

    def jobs(self, status: str | None = None, kind: str | None = None, limit: int | None = None) -> list["Job"]:
        """Jobs, newest first (all pages, or the first ``limit``)."""
        return self._run(self._op_jobs(status, kind, limit))

    def submit_video(self, path_or_file: Source, center: tuple[float, float] | None = None,
                     size: int | None = None, stages: int = 3, profile: str = "fast", *,
                     seed: int | None = None, readout_s: float | None = None, filename: str | None = None,
                     content_type: str | None = None, on_upload: ProgressCallback | None = None,
                     **params: Any) -> "Job":
        return self._run(self._op_submit_video(path_or_file, center, size, stages, profile, seed, readout_s,
                                               filename, content_type, on_upload, params))

    def order_spectrum(self, signal: Source | "np.ndarray", fs: float | None = None, column: int | str | None = None,
                       speed: Any = None, *, time_offset_s: float | None = None, filename: str | None = None,
                       on_upload: ProgressCallback | None = None, **params: Any) -> "Job":
        return self._run(self._op_order_spectrum(signal, fs, column, speed, time_offset_s, filename, on_upload,
                                                 params))

    submit_video.__doc__ = _SUBMIT_VIDEO_DOC
    order_spectrum.__doc__ = _ORDER_SPECTRUM_DOC


# -- the asynchronous client ------------------------------------------------------
class AsyncClient(_Base):
    """The same API for asyncio, on ``httpx.AsyncClient``: every call that makes a
    request is awaited (``await client.submit_video(...)``, ``await job.wait()``,
    ``await job.result()``); :meth:`job` is not (it only makes a handle).
    Callbacks (``on_progress``, ``on_upload``) are plain functions."""

    def __init__(self, base_url: str = "http://127.0.0.1:8000", api_key: str | None = None, *,
                 timeout: float = 30.0, retries: int = 3, backoff: float = 0.5, max_backoff: float = 30.0,
                 transport: httpx.AsyncBaseTransport | None = None, headers: dict[str, str] | None = None):
        super().__init__(base_url, api_key, timeout=timeout, retries=retries, backoff=backoff,
                         max_backoff=max_backoff, headers=headers)
        self._http = httpx.AsyncClient(transport=transport, **self._http_kw)

    async def _sleep(self, seconds: float) -> None:
        import asyncio

        await asyncio.sleep(seconds)

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> "AsyncClient":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.aclose()

    async def _run(self, op):
        opened: list[httpx.Response] = []
        lines: dict[int, Any] = {}
        try:
            value, exc = None, None
            while True:
                try:
                    effect = op.throw(exc) if exc is not None else op.send(value)
                except StopIteration as stop:
                    return stop.value
                value, exc = None, None
                try:
                    value = await self._perform(effect, opened, lines)
                except Exception as e:
                    exc = e
        finally:
            for resp in opened:
                await resp.aclose()

    async def _perform(self, effect, opened, lines):
        if isinstance(effect, _Send):
            kw = dict(effect.kw)
            content = kw.get("content")
            if content is not None and hasattr(content, "__next__"):  # a sync chunk iterator (file upload)
                kw["content"] = _aiter_chunks(content)
            req = self._http.build_request(effect.method, effect.path, **kw)
            resp = await self._http.send(req, stream=effect.stream)
            if effect.stream:
                opened.append(resp)
            return resp
        if isinstance(effect, _Sleep):
            await self._sleep(effect.seconds)
            return None
        if isinstance(effect, _NextLine):
            it = lines.get(id(effect.resp))
            if it is None:
                it = lines[id(effect.resp)] = effect.resp.aiter_lines()
            return await anext(it, None)
        if isinstance(effect, _SaveTo):
            try:
                async for chunk in effect.resp.aiter_bytes(CHUNK):
                    effect.fh.write(chunk)
            finally:
                await effect.resp.aclose()
            return None
        if isinstance(effect, _ReadBody):
            try:
                return await effect.resp.aread()
            finally:
                await effect.resp.aclose()
        if isinstance(effect, _Close):
            await effect.resp.aclose()
            return None
        raise TypeError(f"unknown effect {effect!r}")  # pragma: no cover

    async def health(self) -> dict:
        return await self._run(self._op_json("/healthz"))

    async def ready(self) -> bool:
        return await self._run(self._op_ready())

    def job(self, job_id: str) -> "Job":
        return Job(self, str(job_id))

    async def jobs(self, status: str | None = None, kind: str | None = None,
                   limit: int | None = None) -> list["Job"]:
        return await self._run(self._op_jobs(status, kind, limit))

    async def submit_video(self, path_or_file: Source, center: tuple[float, float] | None = None,
                           size: int | None = None, stages: int = 3, profile: str = "fast", *,
                           seed: int | None = None, readout_s: float | None = None, filename: str | None = None,
                           content_type: str | None = None, on_upload: ProgressCallback | None = None,
                           **params: Any) -> "Job":
        return await self._run(self._op_submit_video(path_or_file, center, size, stages, profile, seed,
                                                     readout_s, filename, content_type, on_upload, params))

    async def order_spectrum(self, signal: Source | "np.ndarray", fs: float | None = None,
                             column: int | str | None = None, speed: Any = None, *, time_offset_s: float | None = None,
                             filename: str | None = None, on_upload: ProgressCallback | None = None,
                             **params: Any) -> "Job":
        return await self._run(self._op_order_spectrum(signal, fs, column, speed, time_offset_s, filename,
                                                       on_upload, params))

    submit_video.__doc__ = _SUBMIT_VIDEO_DOC
    order_spectrum.__doc__ = _ORDER_SPECTRUM_DOC


async def _aiter_chunks(it: Iterator[bytes]):
    """A sync chunk iterator (blocking file reads) as an async one, read in a worker thread."""
    import asyncio

    while True:
        chunk = await asyncio.to_thread(next, it, None)
        if chunk is None:
            return
        yield chunk


def speed_spec(speed: Any, time_offset_s: float | None = None) -> dict | None:
    """The ``params.speed`` JSON of ``POST /v1/order-spectra`` for a speed given to the client."""
    if speed is None:
        if time_offset_s is not None:
            raise ValueError("time_offset_s needs a speed")
        return None
    if isinstance(speed, Job):
        spec: dict[str, Any] = {"job_id": speed.id}
    elif isinstance(speed, str):
        spec = {"job_id": speed}
    elif hasattr(speed, "model_dump"):  # an engine.orders.models speed model
        spec = speed.model_dump(exclude_none=True)
        if spec.get("path") is not None:
            raise ValueError("a server cannot read a result path; pass the video job (or its id) instead")
    elif isinstance(speed, dict):
        spec = dict(speed)
    elif isinstance(speed, (tuple, list)) and len(speed) == 2:
        import numpy as np

        t = np.asarray(speed[0], dtype=float).ravel()
        v = np.asarray(speed[1], dtype=float).ravel()
        if t.size != v.size:
            raise ValueError(f"speed profile: {t.size} times but {v.size} speeds")
        spec = {"t_s": t.tolist(), "rev_per_s": v.tolist()}
    else:
        raise TypeError("speed must be a Job, a job id, (t_s, rev_per_s), or a speed spec dict")
    if time_offset_s is not None:
        spec["time_offset_s"] = float(time_offset_s)
    return spec


# -- jobs ---------------------------------------------------------------------
class Job:
    """A job on the server. ``last_status`` is the last :class:`JobStatus` seen (may be None).

    With an :class:`AsyncClient`, the methods that make requests return
    awaitables (``await job.wait()``)."""

    def __init__(self, client: _Base, job_id: str, status: JobStatus | None = None):
        self.client = client
        self.id = job_id
        self.last_status = status

    def __repr__(self) -> str:
        st = self.last_status.status if self.last_status else "?"
        return f"<Job {self.id} {st}>"

    @property
    def url(self) -> str:
        return f"/v1/jobs/{self.id}"

    def status(self) -> JobStatus:
        """Fetch the current status."""
        return self.client._run(self._op_status())

    def wait(self, timeout: float | None = None, on_progress: ProgressCallback | None = None,
             poll_interval: float | None = None, events: bool = False) -> "Job":
        """Block until the job finishes; returns the job when it succeeded
        (``job.last_status`` is its final status, with the verdict ``quality``:
        an unusable video is a succeeded job, not an error).

        Polls at the server's ``Retry-After`` hint (or every ``poll_interval``
        s), or follows the Server-Sent Events stream with ``events=True``.
        ``on_progress(done, total)`` is called whenever the progress changes.
        Raises :class:`JobFailed`, :class:`JobCancelled` or :class:`WaitTimeout`.
        """
        return self.client._run(self._op_wait(timeout, on_progress, poll_interval, events))

    def result(self) -> "TrackResult | OrderSpectrumResult":
        """The result as the engine's pydantic model (:class:`~engine.tacho.models.TrackResult`
        for a video job, :class:`~engine.orders.models.OrderSpectrumResult` for an
        order job). :class:`Conflict` (409) while the job has not finished."""
        return self.client._run(self._op_result())

    def plot(self, path: str | os.PathLike) -> str:
        """Save the job's plot (IAS plot or order spectrum) as PNG to ``path``; returns the path."""
        return self.client._run(self.client._op_download(self.url + "/plot.png", path))

    def overlay(self, path: str | os.PathLike) -> str:
        """Save the overlay video (when asked for at submission with ``overlay=True``) to ``path``."""
        return self.client._run(self.client._op_download(self.url + "/overlay.mp4", path))

    def speed_csv(self, path: str | os.PathLike) -> str:
        """Save a video job's speed samples as CSV to ``path`` (t_s, rev_per_s, rpm, valid, then each
        method's rev_per_s and valid: what ``ordertrack track --csv`` writes); returns the path."""
        return self.client._run(self.client._op_download(self.url + "/result.csv", path))

    def waveform_csv(self, path: str | os.PathLike) -> str:
        """Save an order job's reconstructed orders (submitted with ``waveform_orders``) as CSV to
        ``path`` (t_s, then order_<o> per order: what ``ordertrack orders --waveform-csv``
        writes); returns the path."""
        return self.client._run(self.client._op_download(self.url + "/waveform.csv", path))

    def cancel(self) -> JobStatus:
        """Cancel the job if it is queued or running (a finished job is left alone)."""
        return self.client._run(self._op_cancel())

    def delete(self) -> None:
        """Delete a finished job with its files (a queued/running job is cancelled instead)."""
        return self.client._run(self._op_delete())

    # -- operations ------------------------------------------------------------------
    def _op_status(self):
        resp = yield from self.client._request("GET", self.url)
        self.last_status = JobStatus.from_json(resp.json(), _retry_after(resp))
        return self.last_status

    def _op_wait(self, timeout, on_progress, poll_interval, events):
        deadline = None if timeout is None else time.monotonic() + timeout
        seen: list[tuple[int, int] | None] = [None]

        def report(done: int, total: int) -> None:
            if on_progress is not None and (done, total) != seen[0]:
                seen[0] = (done, total)
                on_progress(done, total)

        st = (yield from self._op_wait_events(deadline, report)) if events else None
        if st is None:
            st = yield from self._op_wait_poll(deadline, report, poll_interval)
        if st is None:
            last = self.last_status or JobStatus(id=self.id, kind="", status="unknown")
            raise WaitTimeout(last, timeout)
        if st.status == JobState.FAILED:
            raise JobFailed(st)
        if st.status == JobState.CANCELLED:
            raise JobCancelled(st)
        return self

    def _op_wait_poll(self, deadline, report, poll_interval):
        while True:
            st = yield from self._op_status()
            report(st.done, st.total)
            if st.finished:
                return st
            interval = poll_interval if poll_interval is not None else (st.retry_after or 1.0)
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                interval = min(interval, left)
            yield _Sleep(max(0.01, interval))

    def _op_wait_events(self, deadline, report):
        """Follow ``/events``; None on timeout. Reconnects on a dropped stream."""
        c = self.client
        attempt = 0
        while True:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None
            read_t = c.timeout if left is None else max(0.05, min(c.timeout, left))
            try:
                resp = yield from c._request("GET", self.url + "/events", stream=True,
                                             timeout=httpx.Timeout(c.timeout, read=read_t),
                                             headers={"Accept": "text/event-stream"})
            except RequestTimeout:
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                raise
            try:
                name, data = None, []
                while True:
                    line = yield _NextLine(resp)
                    if line is None:
                        break
                    if line.startswith(":"):
                        continue
                    if line == "":
                        if data:
                            payload = json.loads("\n".join(data))
                            if name == "progress":
                                report(int(payload.get("done") or 0), int(payload.get("total") or 0))
                            elif name == "status":
                                st = JobStatus.from_json(payload)
                                self.last_status = st
                                report(st.done, st.total)
                                yield _Close(resp)
                                return st
                        name, data = None, []
                    elif line.startswith("event:"):
                        name = line[6:].strip()
                    elif line.startswith("data:"):
                        data.append(line[5:].lstrip())
            except httpx.TimeoutException:
                yield _Close(resp)
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            except httpx.TransportError:
                yield _Close(resp)
                if attempt >= c.retries:
                    raise
                attempt += 1
                yield _Sleep(c._delay(attempt, None))
                continue
            yield _Close(resp)
            # the stream ended without a final status: look
            st = yield from self._op_status()
            if st.finished:
                report(st.done, st.total)
                return st

    def _op_result(self):
        kind = self.last_status.kind if self.last_status else None
        if not kind:
            kind = (yield from self._op_status()).kind
        resp = yield from self.client._request("GET", self.url + "/result")
        if kind == "orders":
            from engine.orders.models import OrderSpectrumResult

            return OrderSpectrumResult.model_validate_json(resp.content)
        from engine.tacho.models import TrackResult

        return TrackResult.model_validate_json(resp.content)

    def _op_cancel(self):
        st = yield from self._op_status()
        if st.finished:
            return st
        resp = yield from self.client._request("DELETE", self.url)
        if resp.status_code == 204:  # it finished in between and the server deleted it
            raise NotFound(Problem(404, "Job not found", f"job {self.id} finished before the cancel and was "
                                   "deleted"), resp)
        self.last_status = JobStatus.from_json(resp.json(), _retry_after(resp))
        return self.last_status

    def _op_delete(self):
        yield from self.client._request("DELETE", self.url)
        return None


# -- numpy accessors ----------------------------------------------------------
def _floats(values) -> "np.ndarray":
    import numpy as np

    return np.array([np.nan if v is None else v for v in values], dtype=float)


def ias_arrays(result: "TrackResult") -> tuple["np.ndarray", "np.ndarray"]:
    """``(t_s, rev_per_s)`` of a :class:`~engine.tacho.models.TrackResult` as float arrays (NaN where unknown)."""
    import numpy as np

    return np.asarray(result.ias.t_s, dtype=float), _floats(result.ias.rev_per_s)


@dataclass(frozen=True)
class TrackArrays:
    """A :class:`~engine.tacho.models.TrackResult` as numpy arrays (NaN where unknown)."""

    t_s: "np.ndarray"          # IAS times, s
    rev_per_s: "np.ndarray"    # recommended IAS
    rpm: "np.ndarray"
    valid: "np.ndarray"        # bool
    differencing: "np.ndarray"
    hilbert: "np.ndarray"
    frame_t_s: "np.ndarray"    # per frame
    angle_rad: "np.ndarray"    # per frame, unwrapped and compensated


def track_arrays(result: "TrackResult") -> TrackArrays:
    import numpy as np

    ias = result.ias
    return TrackArrays(
        t_s=np.asarray(ias.t_s, dtype=float), rev_per_s=_floats(ias.rev_per_s), rpm=_floats(ias.rpm),
        valid=np.asarray(ias.valid, dtype=bool), differencing=_floats(ias.methods.differencing.rev_per_s),
        hilbert=_floats(ias.methods.hilbert.rev_per_s),
        frame_t_s=np.asarray([f.t_s for f in result.frames], dtype=float),
        angle_rad=_floats([f.angle_rad for f in result.frames]),
    )


@dataclass(frozen=True)
class SpectrumArrays:
    """An :class:`~engine.orders.models.OrderSpectrumResult` as numpy arrays (amplitudes in its
    ``amplitude_unit``)."""

    orders: "np.ndarray"
    amplitude: "np.ndarray"
    map_orders: "np.ndarray | None" = None
    map_rev_per_s: "np.ndarray | None" = None
    map_amplitude: "np.ndarray | None" = None  # (orders, speeds)
    freq_hz: "np.ndarray | None" = None  # the rpm-frequency (Campbell) map's
    freq_map_rev_per_s: "np.ndarray | None" = None
    freq_map_amplitude: "np.ndarray | None" = None  # (frequencies, speeds)
    fixed_hz: "np.ndarray | None" = None  # the fixed lines found on it (NaN: a stated one not found)


def spectrum_arrays(result: "OrderSpectrumResult") -> SpectrumArrays:
    import numpy as np

    m, fm = result.map, result.freq_map
    return SpectrumArrays(
        orders=np.asarray(result.orders, dtype=float), amplitude=np.asarray(result.amplitude, dtype=float),
        map_orders=None if m is None else np.asarray(m.orders, dtype=float),
        map_rev_per_s=None if m is None else np.asarray(m.rev_per_s, dtype=float),
        map_amplitude=None if m is None else np.asarray(m.amplitude, dtype=float),
        freq_hz=None if fm is None else np.asarray(fm.freq_hz, dtype=float),
        freq_map_rev_per_s=None if fm is None else np.asarray(fm.rev_per_s, dtype=float),
        freq_map_amplitude=None if fm is None else np.asarray(fm.amplitude, dtype=float),
        fixed_hz=None if fm is None else _floats([ln.freq_hz for ln in fm.fixed_lines]),
    )
