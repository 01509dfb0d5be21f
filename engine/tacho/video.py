"""Video input: probe, stream frames with their presentation timestamps, seek.

Frames come from OpenCV's decoder one at a time and are cropped to the ROI
as they arrive, so no video is ever held whole in memory. Timestamps are the
container's presentation times (``CAP_PROP_POS_MSEC`` after each read, which
OpenCV's FFmpeg backend derives from the frame's pts), so variable-frame-rate
phone videos get their real times.
"""

from __future__ import annotations

import functools
import os
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterator

import cv2
import numpy as np

from ..errors import InputError
from .preprocess import luminance

if TYPE_CHECKING:
    from .models import VideoInfo

#: held while the process' OpenCV log level is lowered around a retrieve (see iter_frames)
_QUIET = threading.Lock()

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
    # (imported here: pydantic is not needed by a worker process that only reads frames)
    from .models import VideoInfo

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


@dataclass
class Frame:
    index: int
    t_s: float
    image: np.ndarray  # cropped luminance, float32 [0, 1], or full BGR when no crop
    side: np.ndarray | None = None  # with ``side_rows``: :func:`side_rows` of the uncropped frame


#: the least width, px, of a group of columns whose rows' mean :func:`side_rows` takes
SIDE_MIN_PX = 32


def side_rows(plane: np.ndarray, crop: Crop) -> np.ndarray:
    """The mean of each of the crop's rows over two groups of the frame's columns outside it.

    ``plane``: the whole frame's 8-bit luma, H x W. Returns ``(2, crop.size)`` float32, 8-bit
    units: the columns left of the crop and those right of it where both are at least
    ``SIDE_MIN_PX`` wide, else the wider side's inner and outer halves; NaN where that side too
    is narrower than ``2 * SIDE_MIN_PX``. Two groups of other content, in the same rows: a
    lighting gain that a rolling shutter puts on whole rows shows in both alike (see
    :func:`~engine.tacho.evidence.lighting_gain`). About 0.1 ms a 1080p frame.
    """
    rows = plane[crop.y0 : crop.y0 + crop.size]
    left, right = crop.x0, plane.shape[1] - (crop.x0 + crop.size)
    if min(left, right) >= SIDE_MIN_PX:
        parts = (rows[:, :left], rows[:, crop.x0 + crop.size :])
    elif max(left, right) >= 2 * SIDE_MIN_PX:
        a, b = (0, left) if left >= right else (crop.x0 + crop.size, plane.shape[1])
        mid = (a + b) // 2
        parts = (rows[:, a:mid], rows[:, mid:b])
    else:
        return np.full((2, crop.size), np.nan, np.float32)
    return np.stack([cv2.reduce(p, 1, cv2.REDUCE_AVG, dtype=cv2.CV_32F)[:, 0] for p in parts])


def iter_frames(
    path: str,
    crop: Crop | None = None,
    start: int = 0,
    stop: int | None = None,
    gray: bool = True,
    step: int = 1,
    decode_threads: int = 0,
    luma_plane: bool | str = False,
    timestamps: np.ndarray | None = None,
    side: bool = False,
) -> Iterator[Frame]:
    """Stream frames ``start <= index < stop`` (every ``step``-th) in order.

    Each frame is cropped to ``crop`` at once and, with ``gray``, converted
    to BT.601 luminance; only the crop is ever converted. Seeking to
    ``start`` is frame accurate (see :func:`open_at`). ``decode_threads``:
    the decoder's threads (0 = one per core).

    ``luma_plane`` (with ``gray``): the image is the decoder's own Y plane
    (``Y / 255``, video range), which spares the colour conversion of every
    full frame (about 1.3-1.7x the decode rate at 1080p); where the stream's
    pixel format has no 8-bit luma plane (:func:`has_luma_plane`), the
    colour path as without it. ``luma_plane="uint8"``: the Y plane's own bytes, not scaled
    (a view of the decoded frame; the colour path's frames stay float luminance).

    ``timestamps``: the file's :func:`packet_timestamps`, if known (the seek
    to ``start`` checks against them; a caller seeking often reads them once).

    ``side`` (with ``crop`` and the Y plane): each frame's :func:`side_rows` too, before it is
    cropped (None on the colour path).
    """
    # The hexagon path keeps the colour round trip: the Y plane measured worse
    # on faint logos there (the BGR conversion's rounding dithers the
    # 219-level luma, which the threshold and the logo match profit from).
    # The polar path correlates grey levels and is indifferent to that.
    raw_luma = luma_plane == "uint8"
    luma_plane = bool(luma_plane and gray and has_luma_plane(path))
    cap, index = open_at(path, start, timestamps, threads=decode_threads)
    if luma_plane:
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 30.0) or 30.0
        while stop is None or index < stop:
            want = (index - start) % step == 0
            ok = cap.grab()
            if not ok:
                break
            if want:
                if luma_plane:
                    # OpenCV warns once per process that it hands out the Y plane as
                    # 8UC1: that is what is asked for here, not worth a stderr line (a warning
                    # it drops does not count as given, so every retrieve is quietened; the level
                    # is the process', hence the lock: decoders in threads of their own)
                    with _QUIET:
                        level = cv2.utils.logging.getLogLevel()
                        cv2.utils.logging.setLogLevel(min(level, cv2.utils.logging.LOG_LEVEL_ERROR))
                        try:
                            ok, img = cap.retrieve()
                        finally:
                            cv2.utils.logging.setLogLevel(level)
                else:
                    ok, img = cap.retrieve()
                if not ok or img is None:
                    break
                t_s = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
                if not np.isfinite(t_s):
                    t_s = index / fps
                rows = None
                if crop is not None:
                    if side and luma_plane and img.ndim == 2 and img.dtype == np.uint8:
                        rows = side_rows(img, crop)
                    img = img[crop.y0 : crop.y0 + crop.size, crop.x0 : crop.x0 + crop.size]
                if luma_plane:
                    if img.ndim != 2 or img.dtype != np.uint8:
                        raise InputError(f"{path}: the decoder gave no 8-bit luma plane (shape {img.shape}, "
                                         f"{img.dtype}) for frame {index}")
                    # (one pass, no uint8 -> float32 temporary: the same float32 product)
                    yield Frame(index, t_s, img if raw_luma else np.multiply(img, np.float32(1.0 / 255.0),
                                                                            dtype=np.float32), rows)
                else:
                    yield Frame(index, t_s, luminance(img) if gray else img)
            index += 1
    finally:
        cap.release()


def prefetched(frames, depth: int = 6):
    """The frames of an iterator, decoded ahead in a thread (decoding and the work on them overlap).

    OpenCV's decoder and numpy release the GIL, so the two run side by side; the
    queue is bounded, so only ``depth`` frames are held. Errors are re-raised here.
    """
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def run():
        try:
            for fr in frames:
                while not stop.is_set():
                    try:
                        q.put(fr, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    break
            q.put((end, None))
        except BaseException as exc:  # handed to the consumer
            q.put((end, exc))

    th = threading.Thread(target=run, name="prefetch-decode", daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if isinstance(item, tuple) and item and item[0] is end:
                if item[1] is not None:
                    raise item[1]
                return
            yield item
    finally:
        stop.set()
        while th.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(0.05)
        close = getattr(frames, "close", None)
        if close is not None:
            close()


#: planar (or NV12) 8-bit pixel formats whose first plane is the full-size luma (FFmpeg names)
_LUMA_FORMATS = frozenset({"yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p", "yuvj444p", "yuv440p",
                           "yuvj440p", "yuv411p", "yuv410p", "nv12", "nv21", "gray"})


@functools.lru_cache(maxsize=64)
def _pix_fmt(path: str, mtime_ns: int, size: int) -> str | None:
    try:
        import av
    except ImportError:  # pragma: no cover - av is a base dependency
        return None
    try:
        with av.open(path) as container:
            return container.streams.video[0].codec_context.pix_fmt
    except Exception:
        return None


def has_luma_plane(path: str) -> bool:
    """Whether the video's pixel format is 8-bit with a full-size Y plane first (what
    :func:`iter_frames` ``luma_plane`` reads without a colour conversion)."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    return _pix_fmt(path, st.st_mtime_ns, st.st_size) in _LUMA_FORMATS


def packet_timestamps(path: str) -> np.ndarray | None:
    """Presentation times (s) of every video frame from the container, without decoding.

    Reads only packet headers (PyAV demuxer), so it costs a fraction of a
    decode pass. Returns None when the container gives no usable pts.
    The array is read-only: a process reads a file's times once (every chunk
    a pool worker tracks seeks with them) while the file stays as it was.
    """
    try:
        st = os.stat(path)
    except OSError:
        return None
    return _packet_index(path, st.st_mtime_ns, st.st_size)[0]


def keyframe_indices(path: str) -> np.ndarray | None:
    """Indices (in presentation order, as :func:`packet_timestamps`) of the frames the container
    marks as key frames, where a decoder can start; None where unknown. Read with the timestamps,
    in the same pass over the packet headers."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return _packet_index(path, st.st_mtime_ns, st.st_size)[1]


@functools.lru_cache(maxsize=8)
def _packet_index(path: str, mtime_ns: int, size: int) -> tuple[np.ndarray | None, np.ndarray | None,
                                                                 np.ndarray | None]:
    """(times s, key frame indices, pts in the stream's time base), all in presentation order."""
    try:
        import av
    except ImportError:  # pragma: no cover - av is a base dependency
        return None, None, None
    try:
        with av.open(path) as container:
            stream = container.streams.video[0]
            pts, keys = [], []
            for p in container.demux(stream):
                if p.pts is not None and p.size > 0:
                    pts.append(p.pts)
                    if p.is_keyframe:
                        keys.append(p.pts)
            tb = float(stream.time_base)
            start = stream.start_time if stream.start_time is not None else (min(pts) if pts else 0)
    except Exception:
        return None, None, None
    if not pts:
        return None, None, None
    whole = np.sort(np.asarray(pts, dtype=np.int64))
    raw = whole.astype(np.float64)
    ts = (raw - start) * tb
    key_index = np.searchsorted(raw, np.asarray(keys, dtype=np.float64)).astype(np.int64)
    for a in (ts, key_index, whole):
        a.flags.writeable = False  # (shared by every caller in this process)
    return ts, key_index, whole


def packet_pts(path: str) -> np.ndarray | None:
    """Every video frame's presentation timestamp in the stream's time base (int64, sorted: frame
    ``i``'s is element ``i``), read with :func:`packet_timestamps`; None where unknown."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return _packet_index(path, st.st_mtime_ns, st.st_size)[2]


class KeyedSeekFailed(Exception):
    """:func:`iter_luma_keyed` cannot give the frames a read in order gives (a frame without a known
    presentation time, one missing, or a decoder that starts elsewhere): read them otherwise."""


def iter_luma_keyed(path: str, crop: Crop | None, start: int, stop: int, side: bool = False) -> Iterator[Frame]:
    """Frames ``start <= index < stop`` as the decoder's 8-bit Y plane (uint8 views, cropped to
    ``crop``), decoded (PyAV, one thread) from the key frame at or before ``start``.

    What :func:`iter_frames` gives with ``luma_plane="uint8"``, without its seek's cost:
    OpenCV's seek decodes from a key frame at least 16 frames before the one asked for, a
    fifteenth of a 240-frame segment in vain. Each frame's index is its presentation time's
    place among the file's (:func:`packet_pts`), its ``t_s`` OpenCV's ``CAP_PROP_POS_MSEC``
    formula, ``(pts - start_time) * time_base``; that the two decoders agree on a file is
    :func:`keyed_luma_agrees`' question. Raises :class:`KeyedSeekFailed` where a frame's index
    is not the next one's, or the pixel format has no 8-bit luma plane first. ``side``: each
    frame's :func:`side_rows` too (with ``crop``).
    """
    import av

    pts = packet_pts(path)
    keys = keyframe_indices(path)
    if pts is None or keys is None or not len(keys):
        raise KeyedSeekFailed(f"{path}: no packet index to seek by")
    start = int(start)
    k = int(np.searchsorted(keys, start, side="right")) - 1
    key = int(keys[k]) if k >= 0 else 0
    with av.open(path) as container:
        stream = container.streams.video[0]
        stream.thread_count = 1  # (the workers are the parallelism: see polar_segments)
        if stream.start_time is None:
            raise KeyedSeekFailed(f"{path}: the stream has no start time")
        t0 = int(stream.start_time)
        sec_per_tick = stream.time_base.numerator / float(stream.time_base.denominator)  # (OpenCV's r2d)
        if key > 0:
            container.seek(int(pts[key]), stream=stream, backward=True, any_frame=False)
        expect = None
        for f in container.decode(stream):
            if f.pts is None:
                raise KeyedSeekFailed(f"{path}: a decoded frame without a presentation time")
            i = int(np.searchsorted(pts, f.pts))
            if i >= pts.size or pts[i] != f.pts:
                raise KeyedSeekFailed(f"{path}: a decoded frame's time {f.pts} is no packet's")
            if expect is None:
                if i < start:
                    continue  # (the key frame's group, before the first frame asked for)
                expect = start
            if i != expect:
                raise KeyedSeekFailed(f"{path}: frame {i} decoded where {expect} was next")
            if i >= stop:
                return
            if f.format.name not in _LUMA_FORMATS:
                raise KeyedSeekFailed(f"{path}: pixel format {f.format.name} has no 8-bit luma plane first")
            plane = f.planes[0]
            y = np.frombuffer(plane, np.uint8).reshape(plane.height, plane.line_size)[:, :plane.width]
            rows = None
            if crop is not None:
                rows = side_rows(y, crop) if side else None
                y = y[crop.y0 : crop.y0 + crop.size, crop.x0 : crop.x0 + crop.size]
            # (OpenCV's POS_MSEC, and iter_frames' / 1000, in the same double operations: the same number)
            yield Frame(i, float(f.pts - t0) * sec_per_tick * 1000.0 / 1000.0, y, rows)
            expect += 1


#: frames compared by keyed_luma_agrees
AGREE_FRAMES = 3


def keyed_luma_agrees(path: str) -> bool:
    """Whether :func:`iter_luma_keyed` gives this file's first frames exactly as :func:`iter_frames`
    (``luma_plane="uint8"``) does: the same indices, timestamps and pixels (two builds of FFmpeg; a
    decoder that rotates, converts or times frames otherwise shows here). Cached per file."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    return _keyed_luma_agrees(path, st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=8)
def _keyed_luma_agrees(path: str, mtime_ns: int, size: int) -> bool:
    if not has_luma_plane(path):
        return False
    try:
        ref = [(f.index, f.t_s, f.image.copy()) for f in
               iter_frames(path, stop=AGREE_FRAMES, luma_plane="uint8", decode_threads=1)]
        got = [(f.index, f.t_s, f.image.copy()) for f in iter_luma_keyed(path, None, 0, AGREE_FRAMES)]
    except Exception:
        return False
    return len(ref) == len(got) > 0 and all(
        a[0] == b[0] and a[1] == b[1] and a[2].shape == b[2].shape and np.array_equal(a[2], b[2])
        for a, b in zip(ref, got))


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
