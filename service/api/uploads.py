"""Uploads: request bodies streamed to disk, never held in memory.

- :class:`Sink`: writes a body to a file while counting and hashing it, and
  enforces the size limit (413 while streaming, with or without a
  ``Content-Length``), checks its first bytes as soon as they arrive and
  answers 507 when the disk fills up;
- :func:`check_upload_room`: 413 from a ``Content-Length`` over the limit and
  507 when the disk has no room, before the body is read;
- :func:`body_chunks`: the body chunk by chunk (408 when it stalls);
- :func:`parse_multipart`: a streaming ``multipart/form-data`` parser, file
  parts into sinks and small field parts into memory (kept apart from the
  routes, as Starlette keeps its ``formparsers``);
- :func:`accept_video_upload`: what both video routes (``POST /v1/videos``
  and the page's preview) do with a video body; :func:`probe_upload` runs a
  decoder on it.

A rejected upload leaves nothing behind; a dead server's partial uploads
(``*.part``) are removed at start-up.
"""

from __future__ import annotations

import asyncio
import errno
import hashlib
import os
import re
import shutil
from dataclasses import dataclass
from typing import AsyncIterator, Callable, TypeVar
from urllib.parse import unquote

from fastapi import Request
from fastapi.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect

from engine.errors import InputError

from ..settings import Settings
from .problems import Problem, empty_upload

#: Extensions a stored video keeps (anything else is stored as ``.video``).
VIDEO_EXTS = {".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm", ".3gp"}
PART_SUFFIX = ".part"

T = TypeVar("T")


def safe_filename(name: str | None) -> str:
    """A display name only (never used as a path): last component, printable, bounded."""
    if not name:
        return "upload"
    name = re.split(r"[\\/]", name)[-1]
    name = "".join(ch for ch in name if ch.isprintable()).strip().lstrip(".")
    return name[:200] or "upload"


def filename_from_disposition(value: str | None) -> str | None:
    if not value:
        return None
    m = re.search(r"filename\*=(?:UTF-8'')?([^;]+)", value, re.I) or re.search(r'filename="?([^";]+)"?', value, re.I)
    if not m:
        return None
    return unquote(m.group(1).strip())


def remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


#: Errors of a write that found the disk (or the user's quota) full.
DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)


def disk_full(exc: BaseException) -> bool:
    return isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS


def storage_full(detail: str) -> Problem:
    return Problem(507, detail, slug="storage-full", title="Storage full")


def too_large(limit: int) -> Problem:
    # the body is not read to its end: the connection cannot carry another request
    return Problem(413, f"upload exceeds the limit of {limit} bytes", slug="upload-too-large",
                   title="Upload too large", headers={"Connection": "close"})


def free_bytes(settings: Settings) -> tuple[int, str] | None:
    """The least free space (bytes) of the file systems the data dir's uploads, jobs and
    store are on, and which folder has it; None when none can be asked."""
    worst = None
    for path in (settings.uploads_dir, settings.jobs_dir, settings.data_dir):
        try:
            free = shutil.disk_usage(path).free
        except OSError:
            continue
        if worst is None or free < worst[0]:
            worst = (free, path)
    return worst


def low_space_reason(settings: Settings, need: int = 0) -> str | None:
    """Why there is no room (for ``need`` more bytes and the ``min_free_mb`` reserve), or None."""
    worst = free_bytes(settings)
    if worst is None:
        return None
    free, path = worst
    reserve = settings.min_free_bytes
    if free - need >= reserve:
        return None
    where = os.path.relpath(path, os.path.dirname(os.path.abspath(settings.data_dir)))
    what = f" for an upload of {need / 2**20:.1f} MiB" if need else ""
    return (f"the server's disk is (nearly) full: {free / 2**20:.1f} MiB free under {where}, "
            f"{reserve / 2**20:.0f} MiB kept in reserve{what}; try again when space has been freed")


class Sink:
    """Writes an upload to disk while counting bytes and hashing; enforces the size limit.

    ``check_head(path)``, when given, is called as soon as the first ``head_bytes``
    bytes are on disk (or at :meth:`close` for a shorter body): a body whose first
    bytes are wrong is refused before the rest of it is stored."""

    #: how often (bytes written) the free space is looked at
    ROOM_CHECK_BYTES = 1 << 20

    def __init__(self, path: str, limit: int, check_head: Callable[[str], None] | None = None,
                 head_bytes: int = 16, min_free: int = 0):
        self.path, self.limit = path, limit
        try:
            self.fh = open(path, "wb")
        except OSError as exc:
            if disk_full(exc):
                raise storage_full("the server's disk is full: the upload cannot be stored; "
                                   "try again when space has been freed") from None
            raise
        self.sha = hashlib.sha256()
        self.bytes = 0
        self._check_head, self._head_bytes = check_head, head_bytes
        self._min_free, self._next_room_check = min_free, 0

    def _check_room(self) -> None:
        """507 when the upload has eaten into the free-space reserve (an upload without a
        ``Content-Length`` is checked only this way)."""
        self._next_room_check = self.bytes + self.ROOM_CHECK_BYTES
        try:
            free = shutil.disk_usage(os.path.dirname(os.path.abspath(self.path))).free
        except OSError:
            return
        if free < self._min_free:
            raise storage_full(f"the server's disk is (nearly) full: {free / 2**20:.1f} MiB left after "
                               f"{self.bytes / 2**20:.1f} MiB of the upload, {self._min_free / 2**20:.0f} MiB "
                               "are kept in reserve; try again when space has been freed")

    def write(self, data: bytes) -> None:
        if not data:
            return
        before = self.bytes
        self.bytes += len(data)
        if self.bytes > self.limit:
            raise too_large(self.limit)
        self.sha.update(data)
        try:
            self.fh.write(data)
        except OSError as exc:
            if disk_full(exc):
                raise storage_full("the server's disk is full: the upload cannot be stored; "
                                   "try again when space has been freed") from None
            raise
        if self._check_head is not None and before < self._head_bytes <= self.bytes:
            self._head()
        if self._min_free and self.bytes >= self._next_room_check:
            self._check_room()

    def _head(self) -> None:
        check, self._check_head = self._check_head, None
        if not self.fh.closed:
            self._flush()
        check(self.path)

    def _flush(self) -> None:
        try:
            self.fh.flush()
        except OSError as exc:
            if disk_full(exc):
                raise storage_full("the server's disk is full: the upload cannot be stored; "
                                   "try again when space has been freed") from None
            raise

    def close(self) -> None:
        if not self.fh.closed:
            try:
                self._flush()
            finally:
                self.fh.close()
        if self._check_head is not None and self.bytes:
            self._head()

    def discard(self, *paths: str | None) -> None:
        """A rejected upload leaves nothing behind: close, remove the file and ``paths``."""
        self._check_head = None
        try:
            if not self.fh.closed:
                self.fh.close()
        except OSError:  # a full disk: the file goes anyway
            pass
        for path in (self.path, *paths):
            if path:
                remove(path)


async def body_chunks(request: Request, idle_s: float) -> AsyncIterator[bytes]:
    """The request body, chunk by chunk. There is no limit on the total time
    (a long upload that keeps sending lives as long as it needs), but a body
    that stalls for ``idle_s`` is answered with 408."""
    it = request.stream().__aiter__()
    while True:
        try:
            chunk = await asyncio.wait_for(it.__anext__(), idle_s)
        except StopAsyncIteration:
            return
        except asyncio.TimeoutError:
            raise Problem(408, f"no upload data received for {idle_s:g} s", slug="upload-timeout",
                          title="Upload stalled", headers={"Connection": "close"}) from None
        except ClientDisconnect:
            raise Problem(400, "the client disconnected before the upload finished", slug="upload-incomplete",
                          title="Upload incomplete") from None
        yield chunk


def declared_length(request: Request) -> int | None:
    raw = request.headers.get("content-length")
    try:
        return int(raw) if raw is not None else None
    except ValueError:
        return None


def check_upload_room(request: Request, settings: Settings, overhead: int = 0) -> None:
    """Before a byte of the body is read: 413 when its ``Content-Length`` is over the
    upload limit (plus ``overhead``: multipart boundaries and small parts), 507 when
    the disk has no room for it (or is nearly full whatever its size)."""
    length = declared_length(request)
    if length is not None and length > settings.max_upload_bytes + overhead:
        raise too_large(settings.max_upload_bytes)
    reason = low_space_reason(settings, length or 0)
    if reason:
        raise storage_full(reason)


# -- multipart/form-data ---------------------------------------------------------
#: Room for a multipart body's boundaries and part headers beyond its file part.
MULTIPART_OVERHEAD = 64 << 10


def missing_part(name: str) -> Problem:
    return Problem(422, f"multipart body has no '{name}' part", slug="validation-error", title="Invalid request body",
                   errors=[{"loc": ["body", name], "msg": "field required", "type": "missing"}])


async def parse_multipart(chunks: AsyncIterator[bytes], content_type: str, files: dict[str, Sink],
                          fields: dict[str, int] | None = None,
                          strict: bool = False) -> tuple[dict[str, str | None], dict[str, bytes]]:
    """Stream a multipart body: each part named in ``files`` into its sink,
    each part named in ``fields`` (name -> byte limit) into memory.

    Returns (filename of each file part, bytes of each field part). Every
    file part is required (422 when absent); ``strict`` also rejects unknown
    and repeated parts; otherwise they are skipped.
    """
    from python_multipart.multipart import MultipartParser, parse_options_header

    fields = fields or {}
    _, opts = parse_options_header(content_type)
    boundary = opts.get(b"boundary")
    if not boundary:
        raise Problem(400, "multipart body without a boundary", slug="bad-multipart", title="Malformed multipart body")
    state = {"field": b"", "value": b"", "headers": {}, "target": None, "ended": False}
    filenames: dict[str, str | None] = {}
    values: dict[str, bytearray] = {}

    def on_part_begin():
        state["headers"], state["target"] = {}, None

    def on_header_field(data, start, end):
        state["field"] += data[start:end]

    def on_header_value(data, start, end):
        state["value"] += data[start:end]

    def on_header_end():
        state["headers"][state["field"].decode("latin-1").lower()] = state["value"].decode("utf-8", "replace")
        state["field"], state["value"] = b"", b""

    def on_headers_finished():
        disp = state["headers"].get("content-disposition", "")
        _, params = parse_options_header(disp)
        name = params.get(b"name", b"").decode("utf-8", "replace")
        seen = name in filenames or name in values
        if strict and (seen or (name not in files and name not in fields)):
            why = "given more than once" if seen else "unknown part"
            raise Problem(422, f"multipart part {name!r}: {why}", slug="validation-error",
                          title="Invalid request body",
                          errors=[{"loc": ["body", name], "msg": why,
                                   "type": "duplicate" if seen else "extra_forbidden"}])
        if seen:
            return
        if name in files:
            fn = params.get(b"filename")
            filenames[name] = fn.decode("utf-8", "replace") if fn is not None else None
            state["target"] = ("file", name)
        elif name in fields:
            values[name] = bytearray()
            state["target"] = ("field", name)

    def on_part_data(data, start, end):
        target = state["target"]
        if target is None:
            return
        kind, name = target
        if kind == "file":
            files[name].write(data[start:end])
        else:
            buf = values[name]
            buf += data[start:end]
            if len(buf) > fields[name]:
                raise Problem(413, f"multipart part {name!r} exceeds {fields[name]} bytes", slug="upload-too-large",
                              title="Upload too large")

    def on_part_end():
        state["target"] = None

    def on_end():
        state["ended"] = True

    parser = MultipartParser(boundary, {
        "on_part_begin": on_part_begin, "on_header_field": on_header_field, "on_header_value": on_header_value,
        "on_header_end": on_header_end, "on_headers_finished": on_headers_finished, "on_part_data": on_part_data,
        "on_part_end": on_part_end, "on_end": on_end,
    })
    try:
        async for chunk in chunks:
            parser.write(chunk)
        parser.finalize()
    except Problem:
        raise
    except Exception as exc:  # python-multipart parse errors
        raise Problem(400, f"malformed multipart body: {exc}", slug="bad-multipart",
                      title="Malformed multipart body") from None
    if not state["ended"]:  # a cut-off body: its last part may be incomplete
        raise Problem(400, "malformed multipart body: it ends without its closing boundary "
                           "(the upload was cut off?)", slug="bad-multipart", title="Malformed multipart body")
    for name in files:
        if name not in filenames:
            raise missing_part(name)
    return filenames, {k: bytes(v) for k, v in values.items()}


# -- decoder probes ----------------------------------------------------------------
_PROBES: dict = {}


def probe_slots() -> asyncio.Semaphore:
    """Decoder probes are CPU-bound: at most one per core at a time, so that a
    burst of uploads cannot take every thread and core from status requests."""
    loop = asyncio.get_running_loop()
    sem = _PROBES.get(loop)
    if sem is None:
        _PROBES.clear()
        sem = _PROBES[loop] = asyncio.Semaphore(max(1, os.cpu_count() or 1))
    return sem


# -- video uploads -------------------------------------------------------------------
@dataclass(frozen=True)
class Upload:
    """A stored upload."""

    path: str  # where it is on the server (never shown to the client)
    filename: str  # the client's name for it (display only)
    bytes: int
    sha256: str

    def discard(self) -> None:
        remove(self.path)


#: The container magic of a video is in its first bytes (what ``sniff_container`` reads).
VIDEO_HEAD_BYTES = 16
#: Media types a raw video body may be declared as (besides ``video/*``); none declared is fine too.
VIDEO_BODY_TYPES = {"application/octet-stream", "application/mp4", "application/x-matroska", "binary/octet-stream"}


def check_video_content_type(content_type: str, multipart: bool = True) -> None:
    """415 before the body is read when its declared type cannot be a video."""
    media = content_type.split(";", 1)[0].strip().lower()
    if not media or media.startswith("video/") or media in VIDEO_BODY_TYPES:
        return
    if multipart and media == "multipart/form-data":
        return
    accepted = "video/*, application/octet-stream" + (" or multipart/form-data with a 'file' part" if multipart else "")
    raise Problem(415, f"Content-Type {media} is not a video: send {accepted}", slug="unsupported-media",
                  title="Unsupported media type", headers={"Connection": "close"})


def check_video_head(path: str) -> None:
    """415 as soon as the first bytes are on disk, when they are no video container."""
    from engine.tacho.video import sniff_container

    if not sniff_container(path):
        raise Problem(415, "the upload is not a video file (unrecognised container bytes)",
                      slug="unsupported-media", title="Unsupported media type", headers={"Connection": "close"})


async def accept_video_upload(request: Request, settings: Settings, name: str, *, multipart: bool = True,
                              keep_part: bool = False) -> Upload:
    """Stream a video body (raw, or with ``multipart`` the ``file`` part of a
    multipart/form-data body) into ``uploads/<name>.part`` and check that it is
    a video: 415 when its declared type is no video's (before the body is read)
    or its first bytes are no video container (as soon as they arrive), 413 when
    its ``Content-Length`` is over the limit (before the body is read) or it
    grows over it, 507 when the disk has no room, 422 when empty (and 400/408
    from the transfer). It is then renamed ``<name><ext>``
    (the client's extension when it is a video one, else ``.video``), or kept
    as ``.part`` with ``keep_part`` (a temporary file: start-up removes those).
    """
    content_type = request.headers.get("content-type", "")
    is_multipart = multipart and content_type.lower().startswith("multipart/form-data")
    check_video_content_type(content_type, multipart)
    check_upload_room(request, settings, MULTIPART_OVERHEAD if is_multipart else 0)
    part = os.path.join(settings.uploads_dir, name + PART_SUFFIX)
    sink = Sink(part, settings.max_upload_bytes, check_head=check_video_head, head_bytes=VIDEO_HEAD_BYTES,
                min_free=settings.min_free_bytes)
    final = None
    try:
        chunks = body_chunks(request, settings.upload_idle_timeout_s)
        if is_multipart:
            filename = (await parse_multipart(chunks, content_type, {"file": sink}))[0]["file"]
        else:
            filename = filename_from_disposition(request.headers.get("content-disposition"))
            async for chunk in chunks:
                sink.write(chunk)
        sink.close()  # checks the first bytes of a body shorter than VIDEO_HEAD_BYTES
        filename = safe_filename(filename)
        if sink.bytes == 0:
            raise empty_upload()
        final = part
        if not keep_part:
            ext = os.path.splitext(filename)[1].lower()
            final = os.path.join(settings.uploads_dir, name + (ext if ext in VIDEO_EXTS else ".video"))
            os.replace(part, final)
    except BaseException:
        sink.discard(final)
        raise
    return Upload(path=final, filename=filename, bytes=sink.bytes, sha256=sink.sha.hexdigest())


async def probe_upload(upload: Upload, fn: Callable[..., T], *args) -> T:
    """``fn(upload.path, *args)`` on a thread (one probe per core at a time); its
    InputError is a 422 that names the client's file, not the server's path."""
    try:
        async with probe_slots():
            return await run_in_threadpool(fn, upload.path, *args)
    except InputError as exc:
        raise Problem(422, str(exc).replace(upload.path, upload.filename), slug="undecodable-video",
                      title="Video cannot be decoded") from None
