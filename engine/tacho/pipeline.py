"""From a video file to a :class:`~engine.tacho.models.TrackResult`.

``track_video`` probes the file, places the ROI, tracks the frames (in one
process, or in contiguous chunks on a process pool), resolves the angle track
and estimates the IAS by both methods. Only paths and small per-frame records
cross process boundaries.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from .. import __version__
from ..errors import InputError, NoRotation, TrackingError
from .ias import angle_from_speed, ias_hilbert, ias_lowpassed, lowpass, resolve_angles
from .chunks import FrameRecord, Progress, _chunk_task, _init_worker, _warm_task, frame_rng, track_range  # noqa: F401
from .models import (
    FrameResult, Fitness, Hexagon, Ias, IasMethods, Logo, MethodSeries, Quality, Roi, TrackMeta, TrackParams,
    TrackResult,
)
from .evidence import N_PEAKS
from .quality import ImageSpeed, agreement, assess, image_speed, smoothing_bias, unbiased
from .roi import auto_center, default_size
from .tracker import TrackerConfig
from .video import Crop, crop_for, probe


TWO_PI = 2.0 * np.pi
LOGO_CONFIDENT_MARGIN = 0.002  # the tracker's own threshold for trusting the logo's sector
HILBERT_MAX_TURN_PER_FRAME = 0.25  # beyond it the wobble is not demodulated reliably
WARMUP_FRAMES = 24  # frames a chunk tracks before its first kept frame (enough for warm-start boxes to coincide)


def tracker_config(params: TrackParams) -> TrackerConfig:
    return TrackerConfig(
        profile=params.profile, stages=params.stages, seed=params.seed,
        threshold="adaptive" if params.threshold == "auto" else params.threshold,
        sensitivity=params.sensitivity, polarity=params.polarity,
    )


CALIBRATION_SECONDS = 3.0  # the calibration frames are spread over the first seconds


def calibrated_config(path: str, crop: Crop, cfg: TrackerConfig, n_frames: int, fps: float):
    """``cfg`` with each stage's search image chosen on a few frames (:mod:`engine.tacho.calibrate`)."""
    from .calibrate import N_FRAMES, calibrate
    from .video import iter_frames

    span = int(max(1, min(n_frames, round(CALIBRATION_SECONDS * fps))))
    step = max(1, span // N_FRAMES)
    frames = [fr.image for fr in iter_frames(path, crop=crop, stop=span, step=step)][:N_FRAMES]
    if not frames:
        return cfg, None
    calibration = calibrate(frames, crop.size, cfg)
    return calibration.config, calibration


class WorkerPool:
    """A started ``spawn`` pool with its shared progress counter (see :func:`start_pool`)."""

    def __init__(self, workers: int, path: str | None = None):
        ctx = mp.get_context("spawn")
        self.counter = ctx.Value("q", 0)
        self.workers = int(workers)
        self.executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                            initializer=_init_worker, initargs=(self.counter,))
        if path is not None:
            for _ in range(self.workers):
                self.executor.submit(_warm_task, path)

    def shutdown(self) -> None:
        self.executor.shutdown(wait=True, cancel_futures=True)


def _config_dict(cfg: TrackerConfig) -> dict:
    return {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}


def _search_name(c: tuple[str, bool]) -> str:
    return c[0] + ("-inverted" if c[1] else "")


def chunk_bounds(n_frames: int, n_chunks: int) -> list[tuple[int, int]]:
    """Contiguous ``[start, stop)`` ranges covering ``n_frames``."""
    n_chunks = max(1, min(n_chunks, n_frames))
    edges = np.linspace(0, n_frames, n_chunks + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def track_frames_parallel(
    path: str, crop: Crop, config: TrackerConfig, n_frames: int, workers: int,
    progress: Progress | None = None, chunks_per_worker: int = 1, task=_chunk_task, executor=None,
    pool: WorkerPool | None = None,
) -> list[FrameRecord]:
    """Track contiguous chunks on a ``spawn`` process pool (or on ``executor``).

    Each worker opens the file itself and seeks to its chunk; a chunk starts
    ``WARMUP_FRAMES`` early so its tracker is warm when its first kept frame
    comes. Only paths and small records cross the process boundary. When a
    worker dies (killed, out of memory) the unfinished chunks are retried
    once on a fresh pool; a second death fails the run with a clear error.
    ``task`` is the chunk function (a test hook; it must be top level).

    ``executor`` (any :class:`concurrent.futures.Executor`, e.g. a Dask
    ``Client.get_executor()``) runs the chunks instead of a private pool: the
    chunks' frames are identical, progress counts the frames of finished
    chunks, the executor's own retries handle a lost worker, and an exception
    (a ``Cancelled`` raised by ``progress`` included) cancels the chunks not
    yet done.

    ``pool``: an already started :class:`WorkerPool` for the first attempt
    (it is shut down here); a retry always gets a fresh pool.
    """
    import threading

    bounds = chunk_bounds(n_frames, workers * chunks_per_worker)
    if executor is not None:
        return _chunks_on(executor, bounds, path, crop, config, n_frames, progress, task)
    results: dict[tuple[int, int], list[FrameRecord]] = {}
    done_before = 0
    for attempt in range(2):
        todo = [b for b in bounds if b not in results]
        if not todo:
            break
        if attempt > 0 or pool is None:
            pool = WorkerPool(min(workers, len(todo)))
        counter = pool.counter
        counter.value = 0
        stop_poll = threading.Event()

        def poll():
            while not stop_poll.wait(0.25):
                if progress is not None:
                    progress(min(n_frames, done_before + counter.value), n_frames)

        poller = threading.Thread(target=poll, daemon=True)
        poller.start()
        try:
            futs = {pool.executor.submit(task, path, (crop.x0, crop.y0, crop.size), _config_dict(config),
                                         a, b, WARMUP_FRAMES): (a, b) for a, b in todo}
            for fut in as_completed(futs):
                results[futs[fut]] = fut.result()
        except BrokenProcessPool:
            if attempt == 1:
                raise TrackingError(f"{path}: a tracking worker died twice (killed or out of memory)") from None
        finally:
            stop_poll.set()
            poller.join()
            pool.shutdown()
            done_before = sum(len(r) for r in results.values())
    if progress is not None:
        progress(done_before, n_frames)
    return [r for b in bounds for r in results[b]]


def _chunks_on(executor, bounds, path, crop, config, n_frames, progress, task) -> list[FrameRecord]:
    futs = {executor.submit(task, path, (crop.x0, crop.y0, crop.size), _config_dict(config),
                            a, b, WARMUP_FRAMES): (a, b) for a, b in bounds}
    results: dict[tuple[int, int], list[FrameRecord]] = {}
    try:
        for fut in as_completed(futs):
            results[futs[fut]] = fut.result()
            if progress is not None:
                progress(sum(len(r) for r in results.values()), n_frames)
    finally:
        for fut in futs:
            fut.cancel()
    return [r for b in bounds for r in results[b]]


def track_video(
    path: str, params: TrackParams | None = None, workers: int = 1, progress: Progress | None = None,
    max_frames: int | None = None, executor=None,
) -> TrackResult:
    """Track a video file and estimate its IAS.

    Parameters
    ----------
    path : str
        Video file (mp4, mov, avi, mkv, ...).
    params : TrackParams
    workers : int
        Processes (or, with ``executor``, the executor's parallelism); 1 tracks in this process.
    progress : callable(done, total), optional
    max_frames : int, optional
        Track only the first frames.
    executor : concurrent.futures.Executor, optional
        Runs the chunks (e.g. a Dask cluster's) instead of a private process pool.
    """
    params = params or TrackParams()
    t0 = time.perf_counter()
    info = probe(path)
    size = params.size or default_size(info.height)
    n_total = info.n_frames if max_frames is None else min(info.n_frames, max_frames)
    if executor is not None:  # as many chunks as the executor asks for, each at least 4 warm-ups long
        workers = min(workers, n_total // (4 * WARMUP_FRAMES))
    parallel = workers > 1 and n_total >= 4 * WARMUP_FRAMES * workers
    # the pool starts (and its workers import the engine) while the ROI is placed here
    pool = WorkerPool(workers, path) if parallel and executor is None else None
    unusable_because: list[str] = []
    try:
        if params.center_x is None:
            try:
                cx, cy = auto_center(path)
            except NoRotation:
                # still a result, with the verdict that says why (a black or
                # still video): tracked about the frame centre, nothing valid
                if info.n_frames < 2:
                    raise
                cx, cy = (info.width - 1) / 2.0, (info.height - 1) / 2.0
                unusable_because.append("nothing turns in the first seconds: no rotation centre found (give the centre of the screw head)")
        else:
            cx, cy = params.center_x, params.center_y
            if not (0 <= cx < info.width and 0 <= cy < info.height):
                raise InputError(f"center {cx:g},{cy:g} lies outside the {info.width}x{info.height} frame")
    except BaseException:
        if pool is not None:
            pool.shutdown()
        raise
    crop = crop_for(cx, cy, size, info.width, info.height)
    cfg = tracker_config(params)
    calibration = None
    if params.threshold == "auto" and params.profile == "fast":  # the paper profile stays the paper's method
        try:
            cfg, calibration = calibrated_config(path, crop, cfg, n_total, info.fps_nominal)
        except BaseException:
            if pool is not None:
                pool.shutdown()
            raise
    if parallel:
        records = track_frames_parallel(path, crop, cfg, n_total, workers, progress, executor=executor, pool=pool)
    else:
        def prog(done, _):
            if progress is not None:
                progress(done, n_total)
        records = track_range(path, crop, cfg, 0, max_frames, progress=prog)
    if len(records) < 3:
        raise InputError(f"{path}: only {len(records)} decodable frames; at least 3 are needed")
    result = assemble_result(records, info, crop, params, unusable_because)
    if calibration is not None:
        result.meta.search = {"outer": _search_name(calibration.outer), "inner": _search_name(calibration.inner),
                              "outer_contrast": calibration.outer_contrast,
                              "inner_contrast": calibration.inner_contrast, "head_only": calibration.head_only,
                              "head_contrast": calibration.head_contrast}
    result.meta.elapsed_s = time.perf_counter() - t0
    result.meta.video = os.path.basename(path)
    return result


def assemble_result(records: list[FrameRecord], info, crop: Crop, params: TrackParams,
                    unusable_because: list[str] | None = None) -> TrackResult:
    """Resolve the angle track and both IAS estimates from per-frame records.

    ``unusable_because``: reasons known before tracking that make the result
    unusable whatever the fits say (e.g. no rotation centre was found).
    """
    n = len(records)
    t = np.array([r.t_s for r in records])
    nan = np.nan
    inner_theta = np.array([nan if r.inner is None else r.inner[3] for r in records])
    inner_y = np.array([nan if r.inner is None else r.inner[1] for r in records])
    ox = np.array([nan if r.outer is None else r.outer[0] for r in records])
    oy = np.array([nan if r.outer is None else r.outer[1] for r in records])
    raw = np.array([nan if r.raw_angle is None else r.raw_angle for r in records])
    margin = np.array([nan if r.fitness[3] is None else r.fitness[3] for r in records])
    if params.stages == 2:
        margin = np.ones(n)  # no logo: the angle is the predicted sector, no votes to weigh
    # the angle of a row is seen at that row's readout time
    row_y = np.where(np.isfinite(inner_y), inner_y, oy)
    t_angle = t + params.readout_s * np.nan_to_num(row_y, nan=info.height / 2) / info.height
    flags: list[list[str]] = [[] for _ in range(n)]
    angle = np.full(n, nan)
    fs = 1.0 / float(np.median(np.diff(t))) if n > 1 else info.fps_nominal
    order, cutoff = params.lowpass_order, params.lowpass_cutoff
    hil = ias_hilbert(t, ox, oy)
    hil_f = lowpass(hil.rev_per_s, order, cutoff)
    hil_valid = hil.valid & np.isfinite(hil_f)
    if params.stages >= 2:
        fallback = np.where(hil_valid, hil_f * 2.0 * np.pi, np.nan)
        resolved = resolve_angles(t_angle, inner_theta, raw, margin, fallback_speed=fallback)
        angle, flags = resolved.angle_rad, resolved.flags
    diff = ias_lowpassed(t_angle, angle, order, cutoff) if params.stages >= 2 else np.full(n, nan)
    # a running-mean window of about two revolutions: it sets the low-speed
    # validity, and (stage 1) the first demodulation whose speed gives the phase
    speed = np.where(np.isfinite(diff), diff, hil_f)
    with np.errstate(divide="ignore", invalid="ignore"):
        window = np.where(np.abs(speed) > 0, np.round(2.0 * fs / np.abs(speed)), 51)
    window = np.clip(np.nan_to_num(window, nan=51), 9, 51).astype(int) | 1
    # third: remove the mean over exactly one revolution of the best angle
    # known, so that it stays clean while the shaft speeds up or slows down
    # (a fixed window then holds a fraction of a turn too many or too few:
    # 1.3 -> 0.8 % RMS on a 60 fps stop-start). With stage 1 alone the angle
    # is the integral of the second pass's filtered speed: its raw phase is
    # too noisy near stops to count revolutions by.
    if params.stages >= 2 and np.isfinite(angle).sum() >= 8:
        phase = angle
    else:
        hil = ias_hilbert(t, ox, oy, mean_window=window)
        phase = angle_from_speed(t, lowpass(hil.rev_per_s, order, cutoff))
    hil = ias_hilbert(t, ox, oy, mean_window=window, phase_rad=phase)
    hil_f = lowpass(hil.rev_per_s, order, cutoff)
    hil_valid = hil.valid & np.isfinite(hil_f)
    # the quarter-turn limit judged on the better speed: an aliased wobble
    # reads slow, and must not vouch for itself
    hil_valid &= ~(np.abs(np.nan_to_num(diff, nan=0.0)) > HILBERT_MAX_TURN_PER_FRAME * fs)
    diff_valid = np.isfinite(diff)
    for k, fl in enumerate(flags):
        if "stage_failed" in fl:
            diff_valid[max(0, k - 1) : k + 2] = False
    # a speed is valid only where the image's own rotation confirms it
    check = crosscheck(records, t_angle, angle if params.stages >= 2 else None, hil_f, params)
    image_ok = agreement(diff if params.stages >= 2 else hil_f, check.image, order)
    diff_valid &= agreement(diff, check.image, order)
    hil_valid &= agreement(hil_f, check.image, order)
    # and where the low-pass itself does not bend the speed off (run-up from standstill)
    bias_ok = np.ones(n, bool)
    if params.stages >= 2 and np.isfinite(angle).sum() > 3:
        top = float(np.nanpercentile(np.abs(diff), 95)) if np.isfinite(diff).any() else 0.0
        bias_ok = unbiased(diff, smoothing_bias(t_angle, angle, order, cutoff), top)
        diff_valid &= bias_ok
        hil_valid &= bias_ok
    if params.stages >= 2:
        rec = np.where(diff_valid, diff, np.where(hil_valid, hil_f, nan))
        recommended = "differencing (hilbert where differencing is invalid)"
    else:
        rec = np.where(hil_valid, hil_f, nan)
        recommended = "hilbert"
    valid = np.isfinite(rec)
    quality = assess(valid, params.stages, check.outer_contrast, check.inner_contrast, check.image, image_ok,
                     logo_seen=check.logo_seen, bias_ok=bias_ok)
    if unusable_because:
        quality.verdict, quality.valid_fraction = "unusable", 0.0
        quality.reasons = list(unusable_because) + [r for r in quality.reasons if r not in unusable_because]
    if quality.verdict == "unusable":  # nothing of it is to be trusted
        valid[:] = False
        diff_valid[:] = False
        hil_valid[:] = False
        rec[:] = nan

    def lst(a):
        return [None if not np.isfinite(v) else float(v) for v in a]

    frames = []
    for k, r in enumerate(records):
        fo, fi, fl_, mg = r.fitness
        frames.append(FrameResult(
            index=r.index, t_s=float(r.t_s), angle_rad=None if not np.isfinite(angle[k]) else float(angle[k]),
            raw_angle_rad=r.raw_angle, t_angle_s=float(t_angle[k]),
            outer=None if r.outer is None else Hexagon(x=r.outer[0], y=r.outer[1], r=r.outer[2], theta=r.outer[3]),
            inner=None if r.inner is None else Hexagon(x=r.inner[0], y=r.inner[1], r=r.inner[2], theta=r.inner[3]),
            logo=None if r.logo is None else Logo(axis=r.logo[0], s=r.logo[1], w=r.logo[2], wr=r.logo[3],
                                                  r=r.logo[4], dtheta=r.logo[5]),
            fitness=Fitness(outer=fo, inner=fi, logo=fl_, logo_margin=mg),
            flags=flags[k],
        ))
    ias = Ias(
        t_s=[float(v) for v in t_angle], rev_per_s=lst(rec), rpm=lst(rec * 60.0), valid=[bool(v) for v in valid],
        methods=IasMethods(
            differencing=MethodSeries(rev_per_s=lst(diff), valid=[bool(v) for v in diff_valid]),
            hilbert=MethodSeries(rev_per_s=lst(hil_f), valid=[bool(v) for v in hil_valid]),
        ),
        recommended=recommended,
    )
    meta = TrackMeta(
        n_frames=n, fps_nominal=info.fps_nominal, width=info.width, height=info.height,
        roi=Roi(center_x=crop.center[0], center_y=crop.center[1], size=crop.size),
        stages=params.stages, profile=params.profile, seed=params.seed, elapsed_s=0.0,
        readout_s=params.readout_s, lowpass_order=order, lowpass_cutoff=cutoff,
        n_flagged=sum(1 for f in flags if f), engine_version=__version__, fs_hz=fs,
        hilbert_wobble_px=float(np.nanmedian(hil.amplitude_px)) if np.isfinite(hil.amplitude_px).any() else None,
        hilbert_noise_px=hil.noise_px if np.isfinite(hil.noise_px) else None,
        n_evals=int(sum(r.n_evals for r in records)),
        method="hex", quality=Quality(**quality.as_dict()),
    )
    return TrackResult(meta=meta, frames=frames, ias=ias)


@dataclass
class CrossCheck:
    """Per-frame evidence of a track gathered for :func:`engine.tacho.quality.assess`."""

    image: ImageSpeed
    outer_contrast: np.ndarray
    inner_contrast: np.ndarray
    logo_seen: np.ndarray | None


def crosscheck(records: list[FrameRecord], t_angle: np.ndarray, angle: np.ndarray | None, hil_rev_per_s: np.ndarray,
               params: TrackParams) -> CrossCheck:
    """The image's own speed along the track, and the fitted outlines' hexagon contrast.

    ``angle`` (rad, the resolved track; None with stage 1 alone, where the
    Hilbert speed gives the increments to follow) picks, of the rotations the
    image supports between two frames, the one the track claims.
    """
    nan = np.nan
    n = len(records)
    lag = np.array([r.rot_lag if len(r.rot_lag) == N_PEAKS else (nan,) * N_PEAKS for r in records], dtype=float)
    height = np.array([r.rot_height if len(r.rot_height) == N_PEAKS else (nan,) * N_PEAKS for r in records],
                      dtype=float)
    inc = np.full(n, nan)
    if angle is not None:
        inc[1:] = np.diff(angle)
    else:
        inc[1:] = TWO_PI * hil_rev_per_s[1:] * np.diff(t_angle)
    image = image_speed(t_angle, inc, lag, height, params.lowpass_order, params.lowpass_cutoff)
    contrast = np.array([[nan if c is None else c for c in r.hex_contrast] for r in records], dtype=float)
    logo_seen = None
    if params.stages >= 3:
        margin = np.array([nan if r.fitness[3] is None else r.fitness[3] for r in records])
        logo_seen = np.nan_to_num(margin, nan=0.0) > LOGO_CONFIDENT_MARGIN
    return CrossCheck(image=image, outer_contrast=contrast[:, 0], inner_contrast=contrast[:, 1], logo_seen=logo_seen)
