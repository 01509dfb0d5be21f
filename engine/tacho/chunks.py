"""What a pool worker runs: tracking one contiguous chunk of frames.

Kept apart from :mod:`engine.tacho.pipeline` so that a spawned worker imports only
the tracker and the video reader, not SciPy, pydantic and the IAS code the
parent needs afterwards: that import alone cost each worker over a second
of CPU, time the chunks then waited for.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .evidence import N_PEAKS, RotationEvidence, SixfoldSampler, hexagon_seen
from .tracker import FrameTracker, TrackerConfig
from .video import Crop, iter_frames

Progress = Callable[[int, int], None]


def frame_rng(seed: int, index: int) -> np.random.Generator:
    """Each frame's random stream depends only on (seed, frame index)."""
    return np.random.default_rng([seed, index])


@dataclass
class FrameRecord:
    """What a worker sends back per frame (ROI coordinates already shifted)."""

    index: int
    t_s: float
    outer: tuple | None
    inner: tuple | None
    logo: tuple | None
    fitness: tuple
    raw_angle: float | None
    n_evals: int
    # evidence without a hexagon model (engine.tacho.evidence): how hexagonal
    # the image's edges are along the fitted outer / inner outlines, and the image's rotation peaks from
    # the previous frame (rad, normalised heights; N_PEAKS each)
    hex_contrast: tuple = (None, None)
    rot_lag: tuple = ()
    rot_height: tuple = ()
    # the same about the centre this frame's fit saw (a shaking camera moves the axis on screen)
    rot_lag_seen: tuple = ()
    rot_height_seen: tuple = ()
    # the non-six-fold pattern's correlation at the best lag + j * 60 deg, j = 0..5 (tells hexagon aliases apart)
    rot_alias: tuple = ()
    # the six-fold angular harmonics of the ROI about the axis (SixfoldSampler; None: not sampled)
    six: np.ndarray | None = None
    # the moving pattern's non-six-fold harmonics (evidence.MARK_HARMONICS per radius; None: not sampled)
    marks: np.ndarray | None = None


def _record(index: int, t_s: float, fit, crop: Crop, gray=None) -> FrameRecord:
    def hx(h):
        return None if h is None else (h.x + crop.x0, h.y + crop.y0, h.r, h.theta)

    lg = fit.logo
    logo = None if lg is None else (lg.axis, lg.s, lg.w, lg.wr, lg.r, lg.dtheta)
    fitness = (
        None if fit.outer is None else fit.outer.fitness,
        None if fit.inner is None else fit.inner.fitness,
        None if lg is None else lg.fitness,
        None if lg is None else lg.margin,
    )
    contrast = (None, None)
    if gray is not None:
        # a hexagon by the shape of its strongest edges, or by where its edges lie (circles removed)
        contrast = tuple(None if h is None else hexagon_seen(gray, (h.x, h.y, h.r, h.theta))
                         for h in (fit.outer, fit.inner))
    return FrameRecord(index, t_s, hx(fit.outer), hx(fit.inner), logo, fitness, fit.raw_angle_rad, fit.n_evals,
                       hex_contrast=contrast)


def _seen_axis(fit) -> tuple[float, float] | None:
    """Where the frame's fit put the axis (crop px): the nut's centre, else the head's, else None."""
    for h in (fit.outer, fit.inner):
        if h is not None and np.isfinite(h.x) and np.isfinite(h.y):
            return float(h.x), float(h.y)
    return None


def track_range(
    path: str, crop: Crop, config: TrackerConfig, start: int = 0, stop: int | None = None,
    warmup: int = 0, progress: Progress | None = None, decode_threads: int = 0,
) -> list[FrameRecord]:
    """Track frames ``[start, stop)``; the ``warmup`` frames before ``start`` only prime the tracker."""
    tracker = FrameTracker(crop.size, config)
    rotation = RotationEvidence(crop.size, center=config.axis)
    sixfold = SixfoldSampler(crop.size, center=config.axis)
    first = max(0, start - warmup)
    out: list[FrameRecord] = []
    for fr in iter_frames(path, crop=crop, start=first, stop=stop, decode_threads=decode_threads):
        fit = tracker.update(fr.t_s, fr.image, frame_rng(config.seed, fr.index), index=fr.index)
        if fr.index >= start - 1:  # the kept frames and the one before the first
            rotation.add(fr.index, fr.image, _seen_axis(fit))
        if fr.index >= start:
            out.append(_record(fr.index, fr.t_s, fit, crop, fr.image))
            out[-1].six = sixfold.sample(fr.image)
            if progress is not None:
                progress(len(out), -1)
    peaks = rotation.finish()
    nan = (float("nan"),) * N_PEAKS
    for rec in out:
        lag, height, alias, marks, lag_seen, height_seen = peaks.get(
            rec.index, (nan, nan, (float("nan"),) * 6, None, nan, nan))
        rec.rot_lag, rec.rot_height = tuple(map(float, lag)), tuple(map(float, height))
        rec.rot_lag_seen, rec.rot_height_seen = tuple(map(float, lag_seen)), tuple(map(float, height_seen))
        rec.rot_alias = tuple(map(float, alias))
        rec.marks = marks
    return out


_PROGRESS = None  # a worker's shared frame counter (set by the pool initializer)


def init_worker(counter) -> None:
    global _PROGRESS
    _PROGRESS = counter


def count_frame(done: int, _total: int) -> None:
    """A progress callback that adds one frame to the worker's shared counter (see :func:`init_worker`):
    what a pool task passes as its ``progress``."""
    if _PROGRESS is not None:
        with _PROGRESS.get_lock():
            _PROGRESS.value += 1


def chunk_task(path: str, crop: tuple, config: dict, start: int, stop: int, warmup: int) -> list[FrameRecord]:
    # top-level so that a spawned worker can unpickle it; one decoder thread:
    # the workers are the parallelism
    cfg = TrackerConfig(**config)
    return track_range(path, Crop(*crop), cfg, start, stop, warmup, progress=count_frame, decode_threads=1)


def warm_task(path: str) -> int:
    """Runs first on each pool worker, while the parent still places the ROI.

    Importing the engine (and loading its compiled kernels) and reading the
    file's timestamps cost a worker most of a second; done now,
    they overlap the parent's work instead of delaying the chunks.
    """
    from .kernels import warm
    from .video import packet_timestamps

    warm()
    try:
        packet_timestamps(path)
    except Exception:  # the chunks report a bad file themselves
        pass
    return os.getpid()
