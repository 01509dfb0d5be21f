"""Video input: probe, stream frames with their presentation timestamps, seek.

Frames come from OpenCV's decoder one at a time and are cropped to the ROI
as they arrive, so no video is ever held whole in memory. Timestamps are the
container's presentation times (``CAP_PROP_POS_MSEC`` after each read, which
OpenCV's FFmpeg backend derives from the frame's pts), so variable-frame-rate
phone videos get their real times.
"""

from __future__ import annotations

import os
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from typing import Iterator

import cv2
import numpy as np

from .errors import InputError
from .models import VideoInfo
from .preprocess import luminance

VIDEO_EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm", ".3gp")

# Leading bytes of the containers we accept (offset, signature).
_MAGIC = (
    (4, b"ftyp"),  # ISO BMFF: mp4, mov, m4v, 3gp
    (4, b"moov"),
    (4, b"mdat"),
    (4, b"wide"),
    (4, b"free"),
    (0, b"RIFF"),  # avi
    (0, b"\x1a\x45\xdf\xa3"),  # Matroska / WebM
)


def sniff_container(path: str) -> bool:
    """True when the file's first bytes look like a video container we decode."""
    with open(path, "rb") as fh:
        head = fh.read(16)
    return any(head[off : off + len(sig)] == sig for off, sig in _MAGIC)


def _open(path: str, threads: int = 0) -> cv2.VideoCapture:
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if os.path.isdir(path):
        raise InputError(f"{path}: is a directory, not a video file")
    if os.path.getsize(path) == 0:
        raise InputError(f"{path}: file is empty")
    if not sniff_container(path):
        raise InputError(f"{path}: not a video file (unrecognised container bytes)")
    # threads 0 = FFmpeg's choice (one per core); a pool worker asks for 1:
    # the pool is the parallelism, and frame threads only add overhead there
    cap = cv2.VideoCapture(path, cv2.CAP_FFMPEG, [cv2.CAP_PROP_N_THREADS, int(threads)] if threads else [])
    if not cap.isOpened():
        raise InputError(f"{path}: the decoder cannot open this file (corrupt or unsupported codec)")
    return cap


def probe(path: str) -> VideoInfo:
    """Open a video, decode its first frame and report its metadata.

    Raises
    ------
    InputError
        Missing, empty, non-video, undecodable or frameless files, with the
        file name and the reason.
    """
    cap = _open(path)
    try:
        ok, frame = cap.read()
        if not ok or frame is None:
            raise InputError(f"{path}: no decodable video frame (truncated or not a video)")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC) or 0)
        codec = "".join(chr((fourcc >> (8 * i)) & 0xFF) for i in range(4)).strip("\x00 ") or "unknown"
        h, w = frame.shape[:2]
    finally:
        cap.release()
    if not np.isfinite(fps) or fps <= 0 or fps > 1000:
        fps = 30.0
    n = max(n, 1)
    return VideoInfo(path=path, n_frames=n, fps_nominal=fps, width=w, height=h, duration_s=n / fps, codec=codec)


@dataclass(frozen=True)
class Crop:
    """A square crop window ``[x0, x0+size) x [y0, y0+size)`` in full-frame px."""

    x0: int
    y0: int
    size: int

    @property
    def center(self) -> tuple[float, float]:
        """Centre in full-frame pixel coordinates (pixel centres at integers)."""
        return (self.x0 + (self.size - 1) / 2.0, self.y0 + (self.size - 1) / 2.0)


def crop_for(center_x: float, center_y: float, size: int, width: int, height: int) -> Crop:
    """The crop window of side ``size`` centred on a point, kept inside the frame."""
    size = int(min(size, width, height))
    x0 = int(round(center_x - (size - 1) / 2.0))
    y0 = int(round(center_y - (size - 1) / 2.0))
    x0 = min(max(x0, 0), width - size)
    y0 = min(max(y0, 0), height - size)
    return Crop(x0, y0, size)


@dataclass(frozen=True)
class LumaPlane:
    """How the decoder's own luma plane maps to BT.601 luminance: ``gain * Y + offset``."""

    gain: float
    offset: float


_LUMA_CACHE: dict[tuple, LumaPlane | None] = {}
# limited ("TV", 16..235) and full ("PC", 0..255) range luma
_LUMA_MAPS = ((1.0 / 219.0, -16.0 / 219.0), (1.0 / 255.0, 0.0))


@contextmanager
def _quiet_opencv():
    """OpenCV warns (once, at some retrieve) that it hands out the raw plane: that is what we asked for."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


def luma_calibration(path: str) -> LumaPlane | None:
    """Whether the decoder's luma plane can stand for the BT.601 luminance of its RGB frames.

    Converting every full frame to BGR costs more than decoding it, and the
    tracker needs only the grey crop. With ``CAP_PROP_CONVERT_RGB`` off,
    OpenCV's FFmpeg backend hands out 8-bit planar YUV as its Y plane; BT.601
    luminance of the decoder's RGB (which it converts with the BT.601 matrix)
    is about ``(Y - 16) / 219`` (limited range) or ``Y / 255`` (full range),
    up to the decoder's rounding. Rather than trust a colour-range flag, the
    first frame is decoded both ways and the affine map of Y onto its
    luminance is fitted on the pixels the RGB conversion did not clip; it is
    taken when it reproduces them within 1.5/255 RMS and lies near one of
    the two standard maps. Otherwise, or when the frame is too flat to tell
    (10-bit video, packed formats, other matrices, a backend without the
    option), the BGR path is used. The result is cached per file version.
    """
    try:
        st = os.stat(path)
    except OSError:
        return None
    key = (os.path.realpath(path), st.st_size, st.st_mtime_ns)
    if key in _LUMA_CACHE:
        return _LUMA_CACHE[key]
    result = None
    cap_bgr, cap_y = _open(path), _open(path)
    try:
        ok_b, bgr = cap_bgr.read()
        if ok_b and bgr is not None and bgr.ndim == 3 and cap_y.set(cv2.CAP_PROP_CONVERT_RGB, 0):
            with _quiet_opencv():
                ok_y, raw = cap_y.read()
            h, w = bgr.shape[:2]
            if ok_y and raw is not None and raw.ndim == 2 and raw.dtype == np.uint8 \
                    and raw.shape[1] == w and raw.shape[0] >= h:
                y = raw[:h:2, ::2].astype(np.float64).ravel()
                lum = luminance(bgr[::2, ::2]).astype(np.float64).ravel()
                # pixels the RGB conversion did not clip, over a range of levels
                # wide enough to tell the two standard maps apart
                ok = (lum > 1.5 / 255.0) & (lum < 253.5 / 255.0)
                if ok.sum() >= 100 and np.ptp(np.percentile(y[ok], [5, 95])) >= 32:
                    A = np.stack([y[ok], np.ones(int(ok.sum()))], axis=1)
                    (gain, offset), *_ = np.linalg.lstsq(A, lum[ok], rcond=None)
                    rms = float(np.sqrt(np.mean((A @ (gain, offset) - lum[ok]) ** 2)))
                    near = any(abs(gain / g - 1.0) < 0.05 and abs(offset - o) < 4.0 / 255.0 for g, o in _LUMA_MAPS)
                    if rms < 1.5 / 255.0 and near:
                        result = LumaPlane(float(gain), float(offset))
    finally:
        cap_bgr.release()
        cap_y.release()
    if len(_LUMA_CACHE) > 64:
        _LUMA_CACHE.clear()
    _LUMA_CACHE[key] = result
    return result


@dataclass
class Frame:
    index: int
    t_s: float
    image: np.ndarray  # cropped luminance, float32 [0, 1], or full BGR when no crop


def iter_frames(
    path: str,
    crop: Crop | None = None,
    start: int = 0,
    stop: int | None = None,
    gray: bool = True,
    step: int = 1,
    decode_threads: int = 0,
) -> Iterator[Frame]:
    """Stream frames ``start <= index < stop`` (every ``step``-th) in order.

    Each frame is cropped to ``crop`` at once and, with ``gray``, converted
    to BT.601 luminance; only the crop is ever converted (from the decoder's
    luma plane when :func:`luma_calibration` vouches for it, which spares
    the full-frame colour conversion). Seeking to ``start`` is frame
    accurate (see :func:`open_at`). ``decode_threads``: the decoder's
    threads (0 = one per core).
    """
    luma = luma_calibration(path) if gray else None
    cap, index = open_at(path, start, threads=decode_threads)
    if luma is not None and not cap.set(cv2.CAP_PROP_CONVERT_RGB, 0):
        luma = None
    gain, offset = (np.float32(luma.gain), np.float32(luma.offset)) if luma is not None else (None, None)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 30.0) or 30.0
        while stop is None or index < stop:
            want = (index - start) % step == 0
            ok = cap.grab()
            if not ok:
                break
            if want:
                with _quiet_opencv() if luma is not None else nullcontext():
                    ok, img = cap.retrieve()
                if not ok or img is None:
                    break
                t_s = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                if not np.isfinite(t_s):
                    t_s = index / fps
                if crop is not None:
                    img = img[crop.y0 : crop.y0 + crop.size, crop.x0 : crop.x0 + crop.size]
                if luma is not None:
                    if crop is None:
                        img = img[: int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))]
                    out = np.clip(img.astype(np.float32) * gain + offset, 0.0, 1.0)
                else:
                    out = luminance(img) if gray else img
                yield Frame(index, t_s, out)
            index += 1
    finally:
        cap.release()


def packet_timestamps(path: str) -> np.ndarray | None:
    """Presentation times (s) of every video frame from the container, without decoding.

    Reads only packet headers (PyAV demuxer), so it costs a fraction of a
    decode pass. Returns None when the container gives no usable pts.
    """
    try:
        import av
    except ImportError:  # pragma: no cover - av is a base dependency
        return None
    try:
        with av.open(path) as container:
            stream = container.streams.video[0]
            pts = [p.pts for p in container.demux(stream) if p.pts is not None and p.size > 0]
            tb = float(stream.time_base)
            start = stream.start_time if stream.start_time is not None else (min(pts) if pts else 0)
    except Exception:
        return None
    if not pts:
        return None
    return (np.sort(np.asarray(pts, dtype=np.float64)) - start) * tb


def open_at(path: str, index: int, timestamps: np.ndarray | None = None,
            threads: int = 0) -> tuple[cv2.VideoCapture, int]:
    """A capture whose next read returns frame ``index``; returns it and that index.

    Tries OpenCV's ``CAP_PROP_POS_FRAMES`` seek and verifies it: the frame it
    lands on must carry frame ``index``'s presentation time (from
    :func:`packet_timestamps`). Some codecs and variable-frame-rate files make
    OpenCV land elsewhere; then the file is reopened and decoded up to
    ``index`` (always exact, slower).
    """
    cap = _open(path, threads)
    if index <= 0:
        return cap, 0
    ts = timestamps if timestamps is not None else packet_timestamps(path)
    if ts is not None and index < ts.size:
        cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        if cap.grab():
            got = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            tol = 0.25 * float(np.median(np.diff(ts))) if ts.size > 1 else 1e-3
            if abs(got - ts[index]) <= tol:
                # frame ``index`` is grabbed already: hand it to the caller's first grab()
                return _Regrabbed(cap), index
        cap.release()
        cap = _open(path, threads)
    return cap, seek(cap, index)


def seek(cap: cv2.VideoCapture, index: int) -> int:
    """Decode and skip frames until the next read returns frame ``index`` (exact, slow).

    Returns the index of the next frame to be read (smaller when the file ends first).
    """
    done = 0
    while done < index and cap.grab():
        done += 1
    return done


class _Regrabbed:
    """A capture whose current (already grabbed) frame is handed out by the next grab()."""

    def __init__(self, cap: cv2.VideoCapture):
        self._cap = cap
        self._pending = True

    def grab(self) -> bool:
        if self._pending:
            self._pending = False
            return True
        return self._cap.grab()

    def __getattr__(self, name):
        return getattr(self._cap, name)


def read_timestamps(path: str) -> np.ndarray:
    """Presentation timestamps of every frame (s), by a grab-only pass."""
    cap = _open(path)
    out = []
    try:
        while cap.grab():
            out.append(cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0)
    finally:
        cap.release()
    return np.asarray(out)
