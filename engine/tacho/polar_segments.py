"""What a polar worker process runs: decoding and unwrapping contiguous segments of frames.

The ``polar`` method with ``workers >= 2`` (:func:`engine.tacho.polar.track_polar`)
shares the decoding out: each worker process takes the next segment of frames
from a queue, decodes it with a single-threaded decoder (two such decoders do
more frames per CPU second than one multi-threaded one), unwraps each frame's
annulus into its polar image and appends the images to the segment's own file.
The parent (:mod:`engine.tacho._polar_parallel`) reads them back block by block, in frame order, and measures them
exactly as it measures the frames it decodes itself.

Kept apart from :mod:`engine.tacho.polar` so that a spawned worker imports only
numpy, OpenCV and the video reader (as :mod:`engine.tacho.chunks` does for the
hex path), not SciPy and the IAS code.

Messages to the parent, on the ``out`` queue (``seg`` is the segment's number):

* ``("ready", pid)`` once, when the worker has imported and read the file's timestamps;
* ``("seam", seg, check)``: the frame before the segment (:func:`frame_check`, None
  for a segment starting at 0 or one that got no frame at all), decoded after the
  seek: it must equal the previous segment's last frame;
* ``("piece", seg, index, t_s, offset_bytes)`` for each run of the segment's frames
  within one block (``index`` int64, ``t_s`` float64, the images at
  ``offset_bytes`` in the segment's file, float32, C order);
* ``("end", seg, n_frames, check)``: the segment is done (``n_frames`` fewer than
  asked: the stream ended), ``check`` of its last frame (None without any);
* ``("error", seg, exc)``: the exception that stopped the worker.
"""

from __future__ import annotations

import os
import pickle
import zlib

import cv2
import numpy as np

from .evidence import AnnulusSampler
from .video import Crop, iter_frames, packet_timestamps


def frame_check(index: int, t_s: float, image: np.ndarray) -> tuple[int, float, int]:
    """What identifies a decoded frame across processes: its index, timestamp and a CRC-32 of its pixels."""
    return int(index), float(t_s), zlib.crc32(np.ascontiguousarray(image).data)


def _sampler(spec, n_bins: int, center: tuple[float, float]):
    """``spec`` ``(radii, weighted)``: the sampler, and whether its row weights are applied."""
    radii, weighted = spec
    return AnnulusSampler(np.asarray(radii, dtype=np.float64), n_bins, center), bool(weighted)


def _unwrap(sampler: AnnulusSampler, weighted: bool, gray: np.ndarray) -> np.ndarray:
    if weighted:
        return sampler.sample(gray)
    # the rows are chosen later (by the parent, from the first block): the bare samples, which
    # the parent then takes its rows of and weights exactly as AnnulusSampler.sample would
    return cv2.remap(gray, sampler.map_x, sampler.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def run_segment(path: str, task: dict, timestamps, out, halt=None) -> None:
    """Decode and unwrap frames ``[task["start"], task["stop"])`` into ``task["file"]`` (see the module's doc).

    ``task``: ``seg``, ``start``, ``stop``, ``file``, ``crop`` (x0, y0, size),
    ``center`` (crop px), ``n_bins``, ``block_frames``, ``split`` (the first
    frame sampled with ``after`` instead of ``before``) and ``before`` /
    ``after`` (``(radii, weighted)`` each). ``halt``: an event that ends it early (silently).
    """
    seg, start, stop = task["seg"], int(task["start"]), int(task["stop"])
    block = int(task["block_frames"])
    split = int(task["split"])
    center, n_bins = tuple(task["center"]), int(task["n_bins"])
    samplers = {}
    first = max(0, start - 1)  # one frame early: the parent checks the seam with it
    index: list[int] = []
    times: list[float] = []
    offset = piece_offset = 0
    last = None
    n_done = 0
    # (the file exists before any message: the parent opens it once the seam is in)
    fd = os.open(task["file"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    seam_sent = start == 0
    if seam_sent:
        out.put(("seam", seg, None))
    try:
        for fr in iter_frames(path, Crop(*task["crop"]), start=first, stop=stop, luma_plane=True, decode_threads=1,
                              timestamps=timestamps):
            if halt is not None and halt.is_set():
                return
            if fr.index < start:
                out.put(("seam", seg, frame_check(fr.index, fr.t_s, fr.image)))
                seam_sent = True
                continue
            if not seam_sent:  # (the seek landed past the frame before: the parent falls back)
                out.put(("seam", seg, None))
                seam_sent = True
            which = "after" if fr.index >= split else "before"
            if which not in samplers:
                samplers[which] = _sampler(task[which], n_bins, center)
            p = np.ascontiguousarray(_unwrap(*samplers[which], fr.image), dtype=np.float32)
            view = memoryview(p).cast("B")
            while view:
                view = view[os.write(fd, view):]
            offset += p.nbytes
            index.append(fr.index)
            times.append(fr.t_s)
            last = (fr.index, fr.t_s, fr.image)
            n_done += 1
            if (fr.index + 1) % block == 0 or fr.index == split - 1:
                # a block (or the sampler) ends here: hand the run over
                out.put(("piece", seg, np.asarray(index, np.int64), np.asarray(times, np.float64), piece_offset))
                index, times, piece_offset = [], [], offset
    finally:
        os.close(fd)
    if not seam_sent:
        out.put(("seam", seg, None))
    if index:
        out.put(("piece", seg, np.asarray(index, np.int64), np.asarray(times, np.float64), piece_offset))
    out.put(("end", seg, n_done, None if last is None else frame_check(*last)))


def worker_main(path: str, tasks, out, stop=None) -> None:
    """A worker process: segments from ``tasks`` until a None (see :func:`run_segment`).

    ``stop`` (a :class:`threading.Event`): this is a thread of the parent's instead, which
    leaves the process' OpenCV threads as they are and ends at the next frame once it is set.
    """
    if stop is None:
        cv2.setNumThreads(1)  # the processes are the parallelism (remap's threads only contend)
    seg = None
    try:
        timestamps = packet_timestamps(path)  # once: every segment's seek checks against them
        out.put(("ready", os.getpid()))
        while True:
            task = tasks.get()
            if task is None or (stop is not None and stop.is_set()):
                return
            seg = task["seg"]
            run_segment(path, task, timestamps, out, stop)
    except BaseException as exc:  # handed to the parent, which raises it
        try:
            pickle.loads(pickle.dumps(exc))  # (the queue pickles in a thread of its own, which would drop it)
        except Exception:  # an exception that does not pickle: its text
            exc = RuntimeError(f"{type(exc).__name__}: {exc}")
        out.put(("error", seg, exc))
