"""From a video file to a :class:`~engine.tacho.models.TrackResult`.

``track_video`` probes the file, places the ROI, tracks the frames in the
video's fixed chunk grid (:func:`chunk_bounds`: in order in this process, or
shared out on a process pool or an executor; the same chunks either way, so
1 and N workers give the same result), resolves the angle track and
estimates the IAS by both methods. Only paths and small per-frame records
cross process boundaries.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from .. import __version__
from ..errors import InputError, TrackingError
from .ias import angle_from_speed, ias_hilbert, ias_lowpassed, lowpass, resolve_angles
from ._processes import pool_context
from .chunks import FrameRecord, Progress, chunk_task, init_worker, track_range, warm_task
from .models import (
    FrameResult, Fitness, Hexagon, Ias, IasMethods, Logo, MethodSeries, Quality, Roi, TrackMeta, TrackParams,
    TrackResult,
)
from .evidence import MARK_HARMONICS, N_PEAKS, SIX_RADII
from .sixfold import fused, sixfold_angles
from .quality import (
    GOOD_VALID, MIN_VALID_RUN, alias_doubt, mark_realias, without_short_runs,
    ImageSpeed, above_floor, agreement, assess, image_rate, image_speed, precise, settled_mask, smoothing_bias,
    speed_noise, timing_ok, unbiased, unsupported_near,
)
from .roi import default_size, rotation_center
from .tracker import TrackerConfig
from .video import Crop, crop_for, probe


TWO_PI = 2.0 * np.pi
#: the readout time taken where readout_s is not given, in frame periods: the middle of what a rolling shutter
#: can take (0, a global shutter, to one frame period); a row ``y`` down is then off by at most that much of
#: ``y / height`` of a period, the uncertainty its sample is checked with (timing_ok)
ASSUMED_READOUT_PERIODS = 0.5


def assumed_readout_s(params: TrackParams, fps: float) -> float:
    """The readout time a track takes for the rows' delay: ``params.readout_s``, or, where it is not
    given, :data:`ASSUMED_READOUT_PERIODS` of the frame period (``fps``, frames/s)."""
    if params.readout_s > 0:
        return float(params.readout_s)
    return ASSUMED_READOUT_PERIODS / fps if fps > 0 else 0.0
LOGO_CONFIDENT_MARGIN = 0.002  # the tracker's own threshold for trusting the logo's sector
HILBERT_MAX_TURN_PER_FRAME = 0.25  # beyond it the wobble is not demodulated reliably
WARMUP_FRAMES = 24  # frames a chunk tracks before its first kept frame (enough for warm-start boxes to coincide)
# The chunk grid's pitch: a video is tracked in chunks of about this many frames (10 s at 30 fps)
# whatever the number of workers, so that 1 and N workers give the same frames (see chunk_bounds).
CHUNK_FRAMES = 300
MIN_CHUNK_FRAMES = 4 * WARMUP_FRAMES  # a video is split in two only when each half is at least this long


def tracker_config(params: TrackParams) -> TrackerConfig:
    return TrackerConfig(
        profile=params.profile, stages=params.stages, seed=params.seed,
        threshold="adaptive" if params.threshold == "auto" else params.threshold,
        sensitivity=params.sensitivity, polarity=params.polarity,
    )


#: auto: a hex track that confirms fewer of its samples than this is compared with the annulus' rotation
AUTO_FALLBACK_VALID = 0.25
CALIBRATION_SECONDS = 5.0  # the calibration frames are spread over the first seconds


def calibrated_config(path: str, crop: Crop, cfg: TrackerConfig, n_frames: int, fps: float, executor=None):
    """``cfg`` with each stage's search image chosen on a few frames (:mod:`engine.tacho.calibrate`).

    ``executor``: the tracking pool, which fits the candidates in parallel (the same result).
    """
    from .calibrate import N_FRAMES, calibrate
    from .video import iter_frames

    span = int(max(1, min(n_frames, round(CALIBRATION_SECONDS * fps))))
    step = max(1, span // N_FRAMES)
    frames = [fr.image for fr in iter_frames(path, crop=crop, stop=span, step=step)][:N_FRAMES]
    if not frames:
        return cfg, None
    calibration = calibrate(frames, crop.size, cfg, executor=executor)
    return calibration.config, calibration


class WorkerPool:
    """A started pool with its shared progress counter (see :func:`start_pool`).

    Its workers are forked from a server that has loaded the engine once
    (:func:`engine.tacho._processes.pool_context`). They start from a thread:
    the server's start-up does not hold up the caller, who places the ROI meanwhile.
    """

    def __init__(self, workers: int, path: str | None = None):
        ctx = pool_context()
        self.counter = ctx.Value("q", 0)
        self.workers = int(workers)
        self.executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                            initializer=init_worker, initargs=(self.counter,))
        self._starting = None
        if path is not None:
            def warm_all():
                try:
                    for _ in range(self.workers):
                        self.executor.submit(warm_task, path)
                except Exception:  # (a pool that cannot start: the caller's own first submit raises it)
                    pass

            self._starting = threading.Thread(target=warm_all, name="ordertrack-pool-start", daemon=True)
            self._starting.start()

    def shutdown(self) -> None:
        if self._starting is not None:
            self._starting.join()
        self.executor.shutdown(wait=True, cancel_futures=True)


def _config_dict(cfg: TrackerConfig) -> dict:
    return {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}


def _search_name(c: tuple[str, bool]) -> str:
    return c[0] + ("-inverted" if c[1] else "")


def chunk_bounds(n_frames: int, chunk_frames: int | None = None) -> list[tuple[int, int]]:
    """The video's chunk grid: contiguous ``[start, stop)`` ranges covering ``n_frames``.

    It depends on the frame count alone, never on the number of workers: the
    sequential run (workers=1), a process pool of any size and an executor
    track the very same chunks, each with the same ``WARMUP_FRAMES`` before
    it, so they return the same frames by construction, converged or lost.
    Chunks are about ``chunk_frames`` (default :data:`CHUNK_FRAMES`) long and
    equal; more than one come in an even number (so that 2 or 4 workers
    finish together), and a video of at least two :data:`MIN_CHUNK_FRAMES`
    is split in two at least.
    """
    k = CHUNK_FRAMES if chunk_frames is None else int(chunk_frames)
    n_frames = max(0, int(n_frames))
    n_chunks = max(1, int(round(n_frames / k)))
    if n_chunks == 1 and n_frames >= 2 * MIN_CHUNK_FRAMES:
        n_chunks = 2
    elif n_chunks > 1:
        n_chunks += n_chunks % 2
    n_chunks = max(1, min(n_chunks, n_frames))
    edges = np.linspace(0, n_frames, n_chunks + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _grid(n_frames: int, max_frames: int | None) -> list[tuple[int, int | None]]:
    """:func:`chunk_bounds`, the last chunk reading on to ``max_frames`` (None: the end of the file).

    ``n_frames`` comes from the container's frame count, which can be short
    of the truth; both paths then still track the same frames to the end.
    """
    bounds = chunk_bounds(n_frames) or [(0, 0)]
    a, _ = bounds[-1]
    return bounds[:-1] + [(a, max_frames)]


def track_chunks(
    path: str, crop: Crop, config: TrackerConfig, bounds: list[tuple[int, int | None]],
    progress: Progress | None = None, n_frames: int | None = None,
) -> list[FrameRecord]:
    """Track the chunks ``bounds`` in this process, in order: what each pool worker does with its own."""
    records: list[FrameRecord] = []
    total = -1 if n_frames is None else n_frames
    for a, b in bounds:
        before = len(records)

        def prog(done, _total, before=before):
            if progress is not None:
                progress(before + done, total)

        records += track_range(path, crop, config, a, b, WARMUP_FRAMES, progress=prog)
    return records


def track_frames_parallel(
    path: str, crop: Crop, config: TrackerConfig, n_frames: int, workers: int,
    progress: Progress | None = None, task=chunk_task, executor=None,
    pool: WorkerPool | None = None, bounds: list[tuple[int, int | None]] | None = None,
) -> list[FrameRecord]:
    """Track the chunks of the video's grid on a ``spawn`` process pool (or on ``executor``).

    The chunks are :func:`chunk_bounds` of ``n_frames`` (or ``bounds``), the
    same whatever ``workers`` is; the workers only share them out, each chunk
    to the next free worker. Each worker opens the file itself and seeks to
    its chunk; a chunk starts ``WARMUP_FRAMES`` early so its tracker is warm
    when its first kept frame comes. Only paths and small records cross the
    process boundary. When a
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

    if bounds is None:
        bounds = chunk_bounds(n_frames)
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
    max_frames: int | None = None, executor=None, calibration_executor=None,
) -> TrackResult:
    """Track a video file and estimate its IAS.

    Parameters
    ----------
    path : str
        Video file (mp4, mov, avi, mkv, ...).
    params : TrackParams
    workers : int
        Processes (or, with ``executor``, the executor's parallelism); 1 tracks in this process.
        The result does not depend on it: every value tracks the same chunks. For the polar
        method, the threads that decode and unwrap its frames (the same frames, the same
        result; with ``executor`` it stays one task).
    progress : callable(done, total), optional
    max_frames : int, optional
        Track only the first frames.
    executor : concurrent.futures.Executor, optional
        Runs the chunks (e.g. a Dask cluster's) instead of a private process pool: every
        chunk, a video of one chunk too, and the polar method's track as one task
        (:func:`polar_task`), so that the caller's own thread tracks no frame.
    calibration_executor : concurrent.futures.Executor, optional
        Runs calibration's candidate fits (default: the private pool, if there is one,
        else this thread). They carry ROI frames: meant for an executor on this
        machine, not for one whose tasks cross a network.
    """
    params = params or TrackParams()
    if params.method == "polar":
        return _polar(executor, path, params, max_frames, progress, workers=workers)
    t0 = time.perf_counter()
    info = probe(path)
    size = params.size or default_size(info.height)
    n_total = info.n_frames if max_frames is None else min(info.n_frames, max_frames)
    # the chunks depend on the video alone: 1 or N workers (or an executor) track the same ones
    bounds = _grid(n_total, max_frames)
    parallel = executor is not None or (len(bounds) > 1 and workers > 1)
    # the pool starts (and its workers import the engine) while the ROI is placed here
    pool = WorkerPool(min(workers, len(bounds)), path) if parallel and executor is None else None
    try:
        cx, cy, why = rotation_center(path, info, params.center_x, params.center_y)
    except BaseException:
        if pool is not None:
            pool.shutdown()
        raise
    unusable_because = [why] if why else []
    crop = crop_for(cx, cy, size, info.width, info.height)
    cfg = tracker_config(params)
    calibration = None
    if (params.threshold == "auto" and params.profile == "fast") or params.method == "auto":
        # (the paper profile stays the paper's method)
        try:
            cfg_cal, calibration = calibrated_config(path, crop, cfg, n_total, info.fps_nominal,
                                                     executor=calibration_executor if pool is None
                                                     else pool.executor)
        except BaseException:
            if pool is not None:
                pool.shutdown()
            raise
        if params.threshold == "auto" and params.profile == "fast":
            cfg = cfg_cal
        if params.method == "auto" and (calibration is None or not calibration.seen):
            if pool is not None:
                pool.shutdown()
            result = _polar(executor, path, params, max_frames, progress,
                            center=None if unusable_because else (cx, cy), workers=workers)
            result.meta.method_reason = "no hexagonal screw head seen in the first seconds: the annulus' rotation"
            return result
    if parallel:
        records = track_frames_parallel(path, crop, cfg, n_total, workers, progress, executor=executor, pool=pool,
                                        bounds=bounds)
    else:  # the same chunks, in order, here
        records = track_chunks(path, crop, cfg, bounds, progress, n_total)
    if len(records) < 3:
        raise InputError(f"{path}: only {len(records)} decodable frames; at least 3 are needed")
    result = assemble_result(records, info, crop, params, unusable_because)
    if params.method == "auto":
        result.meta.method_reason = "a hexagonal screw head was seen in the first seconds"
        q = result.meta.quality
        if not unusable_because and (q.verdict == "unusable" or q.valid_fraction < AUTO_FALLBACK_VALID):
            # the head was seen, but its track could not be confirmed, or hardly (seen: a hand-held camera,
            # whose shake the image's own rotation about the axis does not survive; a slow run-down whose
            # logo is never read): the annulus' rotation, which takes the shake out and needs no logo,
            # where it confirms more; else the hex result and its reasons
            alt = _polar(executor, path, params, max_frames, None, center=(cx, cy), workers=workers)
            aq = alt.meta.quality
            if aq.verdict != "unusable" and (q.verdict == "unusable" or aq.valid_fraction > q.valid_fraction):
                why = (f"unusable ({q.reasons[0] if q.reasons else 'no sample confirmed'})" if q.verdict == "unusable"
                       else f"confirmed in only {100 * q.valid_fraction:.0f} % of its samples "
                            f"(the annulus' in {100 * aq.valid_fraction:.0f} %)")
                alt.meta.method_reason = ("a hexagonal screw head was seen in the first seconds, but its track was "
                                          f"{why}: the annulus' rotation")
                alt.meta.elapsed_s = time.perf_counter() - t0
                return alt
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
    # the angle of a row is seen at that row's readout time (an assumed one where none is given)
    row_y = np.where(np.isfinite(inner_y), inner_y, oy)
    rows_px = np.nan_to_num(row_y, nan=info.height / 2)
    fs = 1.0 / float(np.median(np.diff(t))) if n > 1 else info.fps_nominal
    readout_s = assumed_readout_s(params, fs)
    t_angle = t + readout_s * rows_px / info.height
    flags: list[list[str]] = [[] for _ in range(n)]
    angle = np.full(n, nan)
    order, cutoff = params.lowpass_order, params.lowpass_cutoff
    hil = ias_hilbert(t, ox, oy)
    hil_f = lowpass(hil.rev_per_s, order, cutoff)
    hil_valid = hil.valid & np.isfinite(hil_f)
    angle_source = "hexagon fit"
    marks = mark_arrays(records)
    alias_moves = None
    if params.stages >= 2:
        # which 60 deg sector: the logo votes; between votes, the image's own
        # rotation (as reliable as a logo vote), else the centre wobble (weakly)
        img_rate = image_rate(t_angle, *rotation_peak_arrays(records))
        fallback = np.where(np.isfinite(img_rate), img_rate, np.where(hil_valid, hil_f * 2.0 * np.pi, np.nan))
        weight = np.where(np.isfinite(img_rate), 8.0, 1.0)

        def resolve(theta):
            return resolve_angles(t_angle, theta, raw, margin, fallback_speed=fallback, fallback_weight=weight)

        resolved = resolve(inner_theta)
        if params.profile == "fast":
            # the rotation mod 60 deg measured three ways: the fits, the grey
            # image's six-fold pattern, their weighted mean; the steadiest
            # speed wins (the paper profile keeps the paper's fits)
            for name, theta in _sixfold_candidates(records, inner_theta, crop.size):
                other = resolve(theta)
                if _median_noise(t_angle, other.angle_rad, order, cutoff) < \
                        _median_noise(t_angle, resolved.angle_rad, order, cutoff):
                    resolved, angle_source = other, name
        angle, flags = resolved.angle_rad, resolved.flags
        if params.profile == "fast" and marks is not None:
            # continuity follows whichever 60 deg alias looks smoothest (near 60 deg per frame, the
            # still-looking one); the rotor's once-per-turn pattern, summed over whole stretches, says which
            angle, alias_moves = mark_realias(angle, marks, MARK_HARMONICS)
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
    hil_own = hil_valid.copy()  # before the image vouches for it: the image can be aliased itself
    diff_valid = np.isfinite(diff)
    for k, fl in enumerate(flags):
        if "stage_failed" in fl:
            diff_valid[max(0, k - 1) : k + 2] = False
    # a speed is valid only where the image's own rotation confirms it, and
    # where it can be right to 2 % at all (engine.tacho.quality)
    check = crosscheck(records, t_angle, angle if params.stages >= 2 else None, hil_f, params)
    img = check.image
    track = diff if params.stages >= 2 else hil_f
    fin = np.isfinite(img.rev_per_s)
    top = float(np.nanpercentile(np.abs(img.rev_per_s[fin]), 95)) if fin.any() else 0.0
    edge = settled_mask(n, order)  # the filter's ends guess what comes before and after
    judgeable = edge & above_floor(track, img)  # near standstill, 2 % of almost nothing

    def agrees(v):
        # confirmed by the image's rotation about the fixed axis, or about each frame's seen centre
        # (a hand-held camera moves the axis on screen; both are the image's own, not the fits')
        ok = agreement(v, img, order)
        return ok if check.image_seen is None else ok | agreement(v, check.image_seen, order)

    image_ok = agrees(track) | ~judgeable
    diff_valid &= agrees(diff) & judgeable
    hil_valid &= agrees(hil_f) & judgeable
    bias_ok = np.ones(n, bool)
    noise_ok = np.ones(n, bool)
    if params.stages >= 2 and np.isfinite(angle).sum() > 3:
        # the low-pass itself bends the speed off where it changes fast (a run-up from standstill)
        bias_ok = unbiased(diff, smoothing_bias(t_angle, angle, order, cutoff), top)
        # without the readout time, the screw rows' delay after the timestamp is unknown: taken in the
        # middle of what it can be, it is off by up to half a period's share of the rows' depth
        if params.readout_s <= 0:
            bias_ok &= timing_ok(t_angle, diff, ASSUMED_READOUT_PERIODS / fs * (rows_px / info.height), top)
        # the track must be steady itself: the image's speed can carry a bias of
        # its own (an axis off, the static scene), so agreeing with it within
        # its noise does not make a noisy track right (seen: an image 2.3 % off
        # vouching for a noisy track); for the same reason the two are not fused
        noise_ok = precise(diff, speed_noise(t_angle, angle, order, cutoff, measured="angles"), top)
        diff_valid &= bias_ok & noise_ok
        hil_valid &= bias_ok
    sector_doubt = np.zeros(n, bool)
    if params.stages >= 2:
        # which alias of the speed (60 deg per frame apart) it is must be vouched for
        lag_all, _h = rotation_peak_arrays(records)
        alias_cols = np.array([r.rot_alias if len(r.rot_alias) == 6 else (nan,) * 6 for r in records], float)
        sector_doubt = alias_doubt(angle, diff, hil_f, hil_own, raw, check.logo_seen, lag_all[:, 0], alias_cols,
                                   order, marks=marks, harmonics=MARK_HARMONICS) & judgeable
        diff_valid &= ~sector_doubt
        # a sample that passes every check only for an instant, between failing ones, passed at the
        # margin of its checks' noise: it is no confirmed speed (seen: 2 samples 3 % off near a stop)
        diff_valid = without_short_runs(diff_valid, MIN_VALID_RUN)
    if params.stages >= 2:
        # (the Hilbert speed stays in the methods; a few times noisier, it is no
        # stand-in for a confirmed angle track)
        rec = np.where(diff_valid, diff, nan)
        recommended = "differencing, where the image's own rotation confirms it"
    else:
        rec = np.where(hil_valid, hil_f, nan)
        recommended = "hilbert"
    valid = np.isfinite(rec)
    img_valid = np.isfinite(img.rev_per_s) & judgeable & ~unsupported_near(img, order)
    quality = assess(valid, params.stages, check.outer_contrast, check.inner_contrast, check.image, image_ok,
                     logo_seen=check.logo_seen, bias_ok=bias_ok | ~judgeable, noise_ok=noise_ok | ~judgeable,
                     judgeable=judgeable)
    doubt = float(sector_doubt.mean()) if n else 0.0
    if doubt > 1.0 - GOOD_VALID:
        quality.reasons.append(
            f"the hexagon looks the same after every 60 deg: in {doubt * 100:.0f} % of the samples nothing tells "
            "the speed from its aliases (60 deg per frame apart): not the logo, the centre's wobble or the "
            "rotor's once-per-turn pattern, so they are marked invalid")
        if quality.verdict == "good":
            quality.verdict = "degraded"
    if unusable_because:
        quality.verdict, quality.valid_fraction = "unusable", 0.0
        quality.reasons = list(unusable_because) + [r for r in quality.reasons if r not in unusable_because]
    if quality.verdict == "unusable":  # nothing of it is to be trusted
        valid[:] = False
        diff_valid[:] = False
        hil_valid[:] = False
        img_valid[:] = False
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
            correlation=MethodSeries(rev_per_s=lst(img.rev_per_s), valid=[bool(v) for v in img_valid]),
        ),
        recommended=recommended,
    )
    meta = TrackMeta(
        n_frames=n, fps_nominal=info.fps_nominal, width=info.width, height=info.height,
        roi=Roi(center_x=crop.center[0], center_y=crop.center[1], size=crop.size),
        stages=params.stages, profile=params.profile, seed=params.seed, elapsed_s=0.0,
        readout_s=params.readout_s, readout_s_assumed=None if params.readout_s > 0 else readout_s,
        lowpass_order=order, lowpass_cutoff=cutoff,
        n_flagged=sum(1 for f in flags if f), engine_version=__version__, fs_hz=fs,
        hilbert_wobble_px=float(np.nanmedian(hil.amplitude_px)) if np.isfinite(hil.amplitude_px).any() else None,
        hilbert_noise_px=hil.noise_px if np.isfinite(hil.noise_px) else None,
        n_evals=int(sum(r.n_evals for r in records)),
        method="hex", quality=Quality(**quality.as_dict()), angle_source=angle_source if params.stages >= 2 else None,
        alias_moves=alias_moves,
    )
    return TrackResult(meta=meta, frames=frames, ias=ias)


def _sixfold_candidates(records: list[FrameRecord], inner_theta: np.ndarray, size: int) -> list[tuple[str, np.ndarray]]:
    """The head's rotation mod 60 deg from the six-fold pattern, and its mean with the fits'."""
    six = [r.six for r in records]
    r_head = np.array([np.nan if r.inner is None else r.inner[2] for r in records])
    if not any(s is not None for s in six) or not np.isfinite(r_head).any():
        return []
    index = np.array([r.index for r in records])
    theta6 = sixfold_angles(index, six, inner_theta, float(np.nanmedian(r_head)), SIX_RADII * size / 2.0)
    if not np.isfinite(theta6).sum() >= 8:
        return []
    return [("six-fold pattern", np.where(np.isfinite(theta6), theta6, inner_theta)),
            ("hexagon fit and six-fold pattern", fused(inner_theta, theta6))]


def mark_arrays(records: list[FrameRecord]) -> np.ndarray | None:
    """The records' moving patterns at ``MARK_HARMONICS``, ``(n, n_radii, M)`` (NaN: not sampled); None if none."""
    shape = next((r.marks.shape for r in records if r.marks is not None), None)
    if shape is None:
        return None
    blank = np.full(shape, np.nan, np.complex64)
    return np.stack([blank if r.marks is None or r.marks.shape != shape else r.marks for r in records])


def _median_noise(t_s: np.ndarray, angle_rad: np.ndarray, order: int, cutoff: float) -> float:
    noise = speed_noise(t_s, angle_rad, order, cutoff, measured="angles")
    return float(np.nanmedian(noise)) if np.isfinite(noise).any() else np.inf


def rotation_peak_arrays(records: list[FrameRecord], seen: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The image's rotation peaks of the records as ``(lag_rad, height)``, each ``(n, N_PEAKS)``; ``seen``:
    those measured about each frame's seen centre."""
    nan = (np.nan,) * N_PEAKS
    lags = [r.rot_lag_seen if seen else r.rot_lag for r in records]
    heights = [r.rot_height_seen if seen else r.rot_height for r in records]
    lag = np.array([x if len(x) == N_PEAKS else nan for x in lags], dtype=float)
    height = np.array([x if len(x) == N_PEAKS else nan for x in heights], dtype=float)
    return lag, height


@dataclass
class CrossCheck:
    """Per-frame evidence of a track gathered for :func:`engine.tacho.quality.assess`."""

    image: ImageSpeed
    outer_contrast: np.ndarray
    inner_contrast: np.ndarray
    logo_seen: np.ndarray | None
    # the same image speed measured about each frame's seen centre (None: no frame had one)
    image_seen: ImageSpeed | None = None


def crosscheck(records: list[FrameRecord], t_angle: np.ndarray, angle: np.ndarray | None, hil_rev_per_s: np.ndarray,
               params: TrackParams) -> CrossCheck:
    """The image's own speed along the track, and the fitted outlines' hexagon contrast.

    ``angle`` (rad, the resolved track; None with stage 1 alone, where the
    Hilbert speed gives the increments to follow) picks, of the rotations the
    image supports between two frames, the one the track claims.
    """
    nan = np.nan
    n = len(records)
    lag, height = rotation_peak_arrays(records)
    inc = np.full(n, nan)
    if angle is not None:
        inc[1:] = np.diff(angle)
    else:
        inc[1:] = TWO_PI * hil_rev_per_s[1:] * np.diff(t_angle)
    image = image_speed(t_angle, inc, lag, height, params.lowpass_order, params.lowpass_cutoff)
    # (where no frame's fit saw a centre these are the fixed axis' peaks again: confirming by either is the same)
    lag_s, height_s = rotation_peak_arrays(records, seen=True)
    image_seen = image_speed(t_angle, inc, lag_s, height_s, params.lowpass_order, params.lowpass_cutoff) \
        if np.isfinite(height_s).any() else None
    contrast = np.array([[nan if c is None else c for c in r.hex_contrast] for r in records], dtype=float)
    logo_seen = None
    if params.stages >= 3:
        margin = np.array([nan if r.fitness[3] is None else r.fitness[3] for r in records])
        logo_seen = np.nan_to_num(margin, nan=0.0) > LOGO_CONFIDENT_MARGIN
    return CrossCheck(image=image, outer_contrast=contrast[:, 0], inner_contrast=contrast[:, 1], logo_seen=logo_seen,
                      image_seen=image_seen)


def polar_task(path: str, params: TrackParams, max_frames: int | None = None,
               center: tuple[float, float] | None = None) -> TrackResult:
    """:func:`track_polar_result` as one executor task (top level, so that a spawned worker can
    unpickle it); its frames count into the worker's frame counter as a chunk's do."""
    from .chunks import count_frame

    return track_polar_result(path, params, max_frames=max_frames, progress=count_frame, center=center)


def _polar(executor, path: str, params: TrackParams, max_frames: int | None, progress: Progress | None,
           center: tuple[float, float] | None = None, workers: int = 1) -> TrackResult:
    """The polar method here (its frames decoded by ``workers`` threads), or (with ``executor``) as one
    task there: the same function, the same result."""
    if executor is None:
        return track_polar_result(path, params, max_frames=max_frames, progress=progress, center=center,
                                  workers=workers)
    fut = executor.submit(polar_task, path, params, max_frames, center)
    try:
        result = fut.result()
    finally:
        fut.cancel()
    if progress is not None:
        progress(result.meta.n_frames, result.meta.n_frames)
    return result


def track_polar_result(path: str, params: TrackParams, max_frames: int | None = None,
                       progress: Progress | None = None, center: tuple[float, float] | None = None,
                       workers: int = 1) -> TrackResult:
    """The ``polar`` method (:func:`engine.tacho.polar.track_polar`) as a :class:`TrackResult`.

    ``workers``: threads that decode the frames (:func:`~engine.tacho.polar.track_polar`'s
    ``workers``; the result does not depend on it).
    """
    from .polar import track_polar

    if center is None and params.center_x is not None:
        center = (params.center_x, params.center_y)
    info = probe(path)
    pr = None
    rng = None if params.rpm_min is None else (float(params.rpm_min), float(params.rpm_max))
    # no readout time given: the one taken (see assumed_readout_s) times the centre rows and undoes the
    # rolling shutter's shear (rotors 2600-2619 without it: the resolved draws' median IAS RMS 0.086 % with
    # the times alone, 0.033 % with the shear undone too; no lie either way)
    readout_s = assumed_readout_s(params, info.fps_nominal)
    # a range of magnitudes (both ends >= 0) allows either direction, in one pass
    pr = track_polar(path, center_x=None if center is None else center[0],
                     center_y=None if center is None else center[1], symmetry=params.symmetry, rpm_range=rng,
                     either_direction=rng is not None and rng[0] >= 0, readout_s=readout_s,
                     lowpass_order=params.lowpass_order, lowpass_cutoff=params.lowpass_cutoff,
                     max_frames=max_frames, progress=progress, workers=workers)
    n = len(pr.t_s)
    valid = np.asarray(pr.valid, bool).copy()
    if params.readout_s <= 0 and valid.any():
        # as for hex: without the readout time the rows' delay is unknown while the speed changes
        top = float(np.nanpercentile(np.abs(pr.rev_per_s[valid]), 95))
        depth = float(pr.center_y) / max(info.height, 1)
        valid &= timing_ok(pr.t_s, pr.rev_per_s, ASSUMED_READOUT_PERIODS / max(float(pr.fps), 1e-9) * depth, top)
        valid = without_short_runs(valid, MIN_VALID_RUN)
    pr.valid = valid

    def num(v):
        return None if v is None or not np.isfinite(v) else float(v)

    t_frames = pr.t_s - readout_s * pr.center_y / max(info.height, 1)
    frames = [FrameResult(index=int(pr.frame[k]), t_s=float(t_frames[k]), angle_rad=num(pr.angle_rad[k]),
                          t_angle_s=float(pr.t_s[k])) for k in range(n)]
    v = np.where(pr.valid, pr.rev_per_s, np.nan)
    rec = [num(x) for x in v]
    q = pr.quality
    if q.verdict != "unusable":
        q.valid_fraction = float(valid.mean()) if n else 0.0
    ias = Ias(
        t_s=[float(x) for x in pr.t_s], rev_per_s=rec, rpm=[None if x is None else 60.0 * x for x in rec],
        valid=[bool(x) for x in pr.valid],
        methods=IasMethods(
            differencing=MethodSeries(rev_per_s=[num(x) for x in pr.rev_per_s], valid=[bool(x) for x in pr.valid]),
            hilbert=MethodSeries(rev_per_s=[None] * n, valid=[False] * n),
        ),
        recommended="polar: differencing of the annulus' rotation",
    )
    r1, r2 = pr.radii_px
    meta = TrackMeta(
        n_frames=n, fps_nominal=info.fps_nominal, width=info.width, height=info.height,
        roi=Roi(center_x=float(pr.center_x), center_y=float(pr.center_y), size=int(2 * round(r2) + 1)),
        stages=params.stages, profile=params.profile, seed=params.seed, elapsed_s=float(pr.elapsed_s),
        video=os.path.basename(path), readout_s=params.readout_s,
        readout_s_assumed=None if params.readout_s > 0 else readout_s,
        lowpass_order=params.lowpass_order,
        lowpass_cutoff=params.lowpass_cutoff, engine_version=__version__, fs_hz=float(pr.fps),
        method="polar", quality=Quality(**q.as_dict()),
        ambiguity={"symmetry": int(pr.symmetry), "candidates_rpm": [float(c) for c in pr.candidates_rpm],
                   "candidates_t_s": None if pr.candidates_t_s is None else [float(x) for x in pr.candidates_t_s]}
        if pr.ambiguous else None,
        polar=pr.meta_polar(),
    )
    return TrackResult(meta=meta, frames=frames, ias=ias)
