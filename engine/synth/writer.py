"""Streaming video encoder (PyAV) with real per-frame timestamps.

OpenCV's wheels cannot encode H.264/HEVC nor set per-frame timestamps, PyAV
can.  Frames are handed over one at a time as I420 (yuv420p) arrays.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from engine.errors import InputError

CODECS = {"mpeg4": "mpeg4", "h264": "libx264", "hevc": "libx265"}
CONTAINERS = {".mp4": "mp4", ".mov": "mov", ".mkv": "matroska", ".avi": "avi"}
DEFAULT_QUALITY = {"mpeg4": 3, "h264": 23, "hevc": 28}
DEFAULT_SPEED = {"h264": "veryfast", "hevc": "ultrafast"}


def codec_for_path(path: str | Path) -> str:
    """Default codec of a file extension (mp4/mov/mkv -> h264, avi -> mpeg4)."""
    ext = Path(path).suffix.lower()
    if ext not in CONTAINERS:
        raise InputError(f"unsupported video extension {ext or '(none)'!r}; use .mp4, .mov, .mkv or .avi")
    return "mpeg4" if ext == ".avi" else "h264"


def time_base_for(path: str | Path, codec: str, fps: float, vfr: bool) -> Fraction:
    """Time base that represents the timestamps exactly in the container.

    Matroska stores milliseconds; AVI has no timestamps (frame index at 1/fps);
    the mpeg4 encoder rejects denominators above 65535.
    """
    ext = Path(path).suffix.lower()
    f = Fraction(fps).limit_denominator(1001)
    if ext == ".avi":
        if vfr:
            raise InputError("AVI cannot carry variable frame timestamps; use .mp4, .mov or .mkv")
        return Fraction(f.denominator, f.numerator)
    if ext == ".mkv":
        return Fraction(1, 1000)
    if codec == "mpeg4":
        mult = max(1, min(512, 65535 // f.numerator))
        if f.numerator > 65535:
            return Fraction(1, 15360)
        return Fraction(1, f.numerator * mult)
    return Fraction(1, 90000)


class VideoWriter:
    """Context manager writing yuv420p frames with explicit timestamps.

    Parameters
    ----------
    path : str or Path
        Output file; the extension picks the container.
    codec : {"mpeg4", "h264", "hevc"}
    width, height : int
        Frame size, px (even).
    fps : float
        Nominal frame rate, frames/s.
    time_base : Fraction
        Timestamp unit, s (see :func:`time_base_for`).
    quality : int or None
        crf for h264/hevc, qscale for mpeg4; ``None`` for the codec default.
    speed_preset : str or None
        x264/x265 ``preset``.
    threads : int
        Encoder threads (1 keeps a run on one core).
    """

    def __init__(self, path, codec, width, height, fps, time_base, quality=None, speed_preset=None, threads=1):
        ext = Path(path).suffix.lower()
        if ext not in CONTAINERS:
            raise InputError(f"unsupported video extension {ext or '(none)'!r}; use .mp4, .mov, .mkv or .avi")
        if codec not in CODECS:
            raise InputError(f"unknown codec {codec!r}; expected mpeg4, h264 or hevc")
        if ext == ".avi" and codec != "mpeg4":
            raise InputError(f"codec {codec} is not supported in .avi; use mpeg4 or an .mp4/.mov/.mkv file")
        self.time_base = time_base
        # bitexact: no random Matroska UIDs, dates or library version strings,
        # so the same frames give the same bytes.
        self.container = av.open(str(path), mode="w", format=CONTAINERS[ext], options={"fflags": "+bitexact"})
        try:
            stream = self.container.add_stream(CODECS[codec], rate=Fraction(fps).limit_denominator(1001))
            stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
            # Both must be set or the encoder re-times the frames to 1/fps.
            stream.time_base = time_base
            stream.codec_context.time_base = time_base
            stream.codec_context.thread_count = int(threads)
            stream.codec_context.flags |= av.codec.context.Flags.bitexact
            q = DEFAULT_QUALITY[codec] if quality is None else int(quality)
            if codec == "mpeg4":
                # A fixed quantiser; PyAV drops global_quality (ffmpeg's -q:v) at open.
                stream.codec_context.qmin = q
                stream.codec_context.qmax = q
            else:
                opts = {"crf": str(q), "preset": speed_preset or DEFAULT_SPEED[codec]}
                if codec == "h264":
                    # With B-frames this libx264 build is not bit-reproducible run to
                    # run (seen with ffmpeg 8.1); phone encoders mostly write IPPP anyway.
                    opts["x264-params"] = "bframes=0"
                if codec == "hevc":
                    opts["x265-params"] = "log-level=error"
                stream.options = opts
        except Exception:
            self.container.close()
            raise
        self.stream = stream

    def write(self, i420: np.ndarray, pts: int) -> None:
        """Encode one frame, ``i420`` shape (height*3/2, width) uint8, at ``pts`` time-base ticks."""
        frame = av.VideoFrame.from_ndarray(i420, format="yuv420p")
        frame.pts = int(pts)
        frame.time_base = self.time_base
        for packet in self.stream.encode(frame):
            self.container.mux(packet)

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.container.close()
