"""Computed order tracking: order spectrum of a signal given a shaft angle.

The core entry point is :func:`order_spectrum` (what the REST service calls):

>>> shaft = shaft_from_speed(t_s, rev_per_s)               # or from IAS / tacho
>>> result = order_spectrum(x, fs_hz, shaft, OrderParams())  # OrderSpectrumResult

Pipeline: trim the signal to the span where the speed is known and positive
(stopped spans are skipped and reported, never extrapolated), resample each
such run at uniform shaft angle (:mod:`engine.orders.resample`), then average
windowed spectra of whole-revolution segments across all runs
(:mod:`engine.orders.spectrum`); optionally an rpm-order map, order tracks
and the time-synchronous average. Speed sources are in
:mod:`engine.orders.speed`, file readers in :mod:`engine.orders.io`.

Zero or negative speed: spans where the speed is at or below
``min_rev_per_s`` (default 2 % of the peak) are *skipped* and listed in
``meta.skipped_spans_s``; the spectrum averages segments of the remaining
runs. Only when nothing is left is the input rejected.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from engine.errors import BadParameter, InputError, SignalTooShort
from engine.orders.models import (
    IasSpeed,
    OrderMap,
    OrderParams,
    OrderSpectrumResult,
    OrderTracks,
    ProfileSpeed,
    TachoSpeed,
    Tsa,
)
from engine.orders.resample import AngleSignal, default_samples_per_rev, resample_to_angle
from engine.orders.speed import (
    ShaftAngle,
    SpeedCurve,
    shaft_from_pulses,
    shaft_from_speed,
    shaft_from_tacho,
    shaft_from_track_result,
    tacho_pulse_times,
)
from engine.orders.spectrum import (
    averaged_order_spectrum,
    order_tracks,
    rpm_order_map,
    segment_power,
    time_synchronous_average,
)

__all__ = [
    "OrderAnalysis",
    "ShaftAngle",
    "SpeedCurve",
    "analyse_orders",
    "order_spectrum",
    "positive_runs",
    "shaft_from_params",
    "shaft_from_pulses",
    "shaft_from_speed",
    "shaft_from_tacho",
    "shaft_from_track_result",
    "tacho_pulse_times",
    "resample_to_angle",
]

#: Default largest revolutions per segment (resolution 0.01 order).
DEFAULT_MAX_SEGMENT_REVS = 100
#: Highest usable order: this fraction of the time-domain Nyquist at top speed.
NYQUIST_FRACTION = 0.8
MIN_SAMPLES = 64


@dataclass
class OrderAnalysis:
    """Everything :func:`analyse_orders` computed: the result model and the
    angle-domain signals (one per positive-speed run)."""

    result: OrderSpectrumResult
    angle_signals: list[AngleSignal] = field(default_factory=list)


def _round_list(a, nd: int | None = 10) -> list[float]:
    """JSON-ready floats; ``nd`` decimals (None: full precision, for amplitudes)."""
    a = np.asarray(a, dtype=float)
    return (a if nd is None else np.round(a, nd)).tolist()


def positive_runs(
    shaft: ShaftAngle, ta_s: float, tb_s: float, min_rev_per_s: float | None = None
) -> tuple[list[tuple[float, float]], list[tuple[float, float]], float]:
    """Spans of [ta_s, tb_s] where the speed exceeds ``min_rev_per_s``.

    Returns
    -------
    runs : list of (t_start_s, t_end_s)
    skipped : list of (t_start_s, t_end_s)
        The complementary spans at or below the threshold.
    threshold : float
        The threshold used (default 2 % of the peak speed in the span).
    """
    n_grid = int(np.clip((tb_s - ta_s) * 400.0, 4001, 400001))
    t_g = np.linspace(ta_s, tb_s, n_grid)
    v_g = shaft.rev_per_s(t_g)
    peak = float(np.max(v_g))
    if peak <= 0:
        raise InputError("speed: not positive anywhere in the span shared with the signal")
    thr = 0.02 * peak if min_rev_per_s is None else float(min_rev_per_s)
    ok = v_g > thr
    edges = np.flatnonzero(np.diff(ok.astype(np.int8)))
    bounds = np.concatenate([[0], edges + 1, [n_grid]])
    runs, skipped = [], []
    for a, b in zip(bounds[:-1], bounds[1:]):
        span = (float(t_g[a]), float(t_g[b - 1]))
        if ok[a]:
            # keep one grid step away from a sub-threshold neighbour
            lo = t_g[a + 1] if a > 0 else t_g[a]
            hi = t_g[b - 2] if b < n_grid else t_g[b - 1]
            if hi > lo:
                runs.append((float(lo), float(hi)))
        else:
            skipped.append(span)
    return runs, skipped, thr


def analyse_orders(
    x,
    fs_hz: float,
    speed: ShaftAngle,
    params: OrderParams | None = None,
    *,
    t0_s: float = 0.0,
) -> OrderAnalysis:
    """Order spectrum (and map, tracks, TSA) of ``x`` given the shaft angle.

    Parameters
    ----------
    x : array_like, shape (n,)
        Signal (e.g. acceleration), sample i at ``t0_s + i / fs_hz`` s.
    fs_hz : float
        Sample rate (Hz).
    speed : ShaftAngle
        Shaft angle on the same clock, from any speed source.
    params : OrderParams
        ``fs``, ``column`` and ``speed`` are ignored here (the caller has
        already resolved them); ``ratio`` too (apply it when building the
        ShaftAngle).

    Returns
    -------
    OrderAnalysis
    """
    t_start = time.perf_counter()
    p = params or OrderParams()
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise InputError(f"signal: expected one channel, got shape {x.shape}")
    if x.size < MIN_SAMPLES:
        raise SignalTooShort(f"signal: too short ({x.size} samples, need >= {MIN_SAMPLES})")
    if not np.all(np.isfinite(x)):
        i = int(np.flatnonzero(~np.isfinite(x))[0])
        raise InputError(f"signal: contains NaN or infinity (first at sample {i})")
    fs_hz = float(fs_hz)
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise InputError(f"fs: must be a positive sample rate, got {fs_hz}")

    sig_span = (float(t0_s), float(t0_s + (x.size - 1) / fs_hz))
    spd_span = (speed.t_start_s, speed.t_end_s)
    ta, tb = max(sig_span[0], spd_span[0]), min(sig_span[1], spd_span[1])
    if not tb > ta:
        raise BadParameter(
            f"speed: its span {spd_span[0]:.6g}..{spd_span[1]:.6g} s does not overlap the signal "
            f"{sig_span[0]:.6g}..{sig_span[1]:.6g} s", param="time_offset_s"
        )
    runs, skipped, thr = positive_runs(speed, ta, tb, p.min_rev_per_s)
    if not runs:
        raise InputError(f"speed: never above {thr:.4g} rev/s in the span shared with the signal")

    # orders above the time-domain Nyquist at top speed cannot be measured
    v_max = max(float(np.max(speed.rev_per_s(np.linspace(a, b, 2001)))) for a, b in runs)
    o_lim = NYQUIST_FRACTION * 0.5 * fs_hz / v_max
    max_order = float(p.max_order)
    clamped = max_order > o_lim
    if clamped:
        max_order = float(np.floor(o_lim * 100) / 100)
    spr = default_samples_per_rev(max_order) if p.samples_per_rev is None else int(p.samples_per_rev)

    angle_signals: list[AngleSignal] = []
    too_short: list[tuple[float, float]] = []
    for a, b in runs:
        try:
            angle_signals.append(
                resample_to_angle(
                    x, fs_hz, speed, max_order=max_order, samples_per_rev=spr,
                    method=p.interpolation, t0_s=t0_s, span_s=(a, b),
                )
            )
        except SignalTooShort:
            too_short.append((a, b))
    if not angle_signals:
        raise SignalTooShort("signal: too short to analyse (less than one revolution where the speed is known)")

    longest = max(s.revolutions for s in angle_signals)
    if p.resolution is not None:
        r_req = int(np.ceil(1.0 / p.resolution - 1e-9))
    else:
        # ~8 segments at 50 % overlap; a multiple of 10 revolutions when
        # possible, so decimal orders (2.5, 7.3) fall on bins
        r_req = int(min(DEFAULT_MAX_SEGMENT_REVS, max(1, np.floor(longest / 4.5))))
        r_req = r_req - r_req % 10 if r_req >= 20 else r_req
    r_seg = int(max(1, min(r_req, np.floor(longest + 1e-9))))
    n_bins = int(np.floor(max_order * r_seg + 1e-9)) + 1
    pieces = [(s.x, s.t_s) for s in angle_signals]
    segs = segment_power(pieces, spr, r_seg, overlap=p.overlap, window_name=p.window, max_bins=n_bins)
    orders, amp = averaged_order_spectrum(segs, p.amplitude)

    res_map = None
    res_tracks = None
    if p.map or p.track_orders:
        r_map = int(max(1, min(np.ceil(1.0 / p.map_resolution - 1e-9), np.floor(longest + 1e-9))))
        n_bins_map = int(np.floor(max_order * r_map + 1e-9)) + 1
        msegs = segment_power(pieces, spr, r_map, overlap=p.overlap, window_name=p.window, max_bins=n_bins_map)
        m_orders, m_speed, m_amp = rpm_order_map(msegs, n_bins=p.map_bins, amplitude=p.amplitude)
        if p.map:
            res_map = OrderMap(
                orders=_round_list(m_orders), rev_per_s=_round_list(m_speed, 6),
                amplitude=[_round_list(row, None) for row in m_amp],
            )
        if p.track_orders:
            tr = order_tracks(m_orders, m_amp, p.track_orders)
            res_tracks = OrderTracks(
                orders=[float(o) for o in p.track_orders], rev_per_s=_round_list(m_speed, 6),
                amplitude=[_round_list(row, None) for row in tr],
            )
    res_tsa = None
    if p.tsa:
        best = max(angle_signals, key=lambda s: s.x.size)
        mean, n_revs = time_synchronous_average(best.x, spr, best.angle0_rev)
        res_tsa = Tsa(samples_per_rev=spr, revolutions=n_revs, x=_round_list(mean, None))

    revolutions = float(sum(s.revolutions for s in angle_signals))
    analysed = [[float(s.t_s[0]), float(s.t_s[-1])] for s in angle_signals]
    trimmed = bool(
        spd_span[0] > sig_span[0] + 0.5 / fs_hz or spd_span[1] < sig_span[1] - 0.5 / fs_hz or skipped or too_short
    )
    meta = {
        "fs_hz": fs_hz,
        "n_samples": int(x.size),
        "signal_span_s": list(sig_span),
        "speed_span_s": [float(spd_span[0]), float(spd_span[1])],
        "analysed_spans_s": analysed,
        "trimmed": trimmed,
        "trim_note": (
            "signal trimmed to where the speed is known and above min_rev_per_s (never extrapolated)"
            if trimmed else "whole signal analysed"
        ),
        "skipped_spans_s": [list(s) for s in skipped],
        "too_short_spans_s": [list(s) for s in too_short],
        "min_rev_per_s": thr,
        "rev_per_s_min": float(min(np.min(speed.rev_per_s(s.t_s)) for s in angle_signals)),
        "rev_per_s_max": float(max(np.max(speed.rev_per_s(s.t_s)) for s in angle_signals)),
        "max_order": max_order,
        "max_order_requested": float(p.max_order),
        "max_order_clamped": clamped,
        "interpolation": p.interpolation,
        "revolutions_per_segment": r_seg,
        "resolution_requested": p.resolution,
        "segments": int(segs.power.shape[0]),
        "overlap": p.overlap,
        "enbw_bins": segs.enbw_bins,
        "effective_resolution_orders": segs.enbw_bins / r_seg,
        "resample": [s.info for s in angle_signals],  # one entry per analysed run
        "speed": {"source": speed.source, **speed.info},
        "elapsed_s": round(time.perf_counter() - t_start, 6),
    }
    result = OrderSpectrumResult(
        orders=_round_list(orders),
        amplitude=_round_list(amp, None),
        amplitude_kind=p.amplitude,
        window=p.window,
        resolution_orders=1.0 / r_seg,
        samples_per_rev=spr,
        revolutions=revolutions,
        speed_source=speed.source,
        meta=meta,
        map=res_map,
        tracks=res_tracks,
        tsa=res_tsa,
    )
    return OrderAnalysis(result, angle_signals)


def order_spectrum(
    x,
    fs_hz: float,
    speed: ShaftAngle,
    params: OrderParams | None = None,
    *,
    t0_s: float = 0.0,
) -> OrderSpectrumResult:
    """Order spectrum of ``x`` (see :func:`analyse_orders`), the result model only."""
    return analyse_orders(x, fs_hz, speed, params, t0_s=t0_s).result


def shaft_from_params(
    params: OrderParams,
    *,
    data: np.ndarray | None = None,
    fs_hz: float | None = None,
    track_result=None,
) -> ShaftAngle:
    """Build the ShaftAngle described by ``params.speed`` (and ``params.ratio``).

    Parameters
    ----------
    params : OrderParams
    data : ndarray, shape (n,) or (n, channels), optional
        The signal file's samples; needed for a tacho column.
    fs_hz : float, optional
        Their sample rate.
    track_result : TrackResult | str | dict, optional
        For an IAS source: the loaded result (the service resolves
        ``job_id``; the CLI reads ``path``). When omitted and ``path`` is
        set, the file is read here.
    """
    spec = params.speed
    if spec is None:
        raise InputError("speed: no speed source given")
    if isinstance(spec, ProfileSpeed):
        return shaft_from_speed(
            spec.t_s, spec.speed_rev_per_s(), time_offset_s=spec.time_offset_s, ratio=params.ratio
        )
    if isinstance(spec, IasSpeed):
        if track_result is None:
            if spec.path is None:
                raise InputError(f"speed: video job {spec.job_id!r} must be resolved by the caller")
            try:
                with open(spec.path, "rb") as fh:
                    track_result = fh.read()
            except OSError as exc:
                raise InputError(f"speed result {spec.path}: cannot read ({exc.strerror})") from None
        return shaft_from_track_result(track_result, time_offset_s=spec.time_offset_s, ratio=params.ratio)
    if isinstance(spec, TachoSpeed):
        if data is None or fs_hz is None:
            raise InputError("speed: a tacho column needs the signal data and its sample rate")
        arr = np.asarray(data, dtype=float)
        arr = arr[:, None] if arr.ndim == 1 else arr
        if spec.tacho_column >= arr.shape[1]:
            raise InputError(f"tacho column {spec.tacho_column}: the file has {arr.shape[1]} column(s)")
        return shaft_from_tacho(
            arr[:, spec.tacho_column], fs_hz, spec.pulses_per_rev, trigger=spec.trigger,
            hysteresis=spec.hysteresis, smooth_pulses=spec.smooth_pulses, ratio=params.ratio,
        )
    raise InputError(f"speed: unknown source {type(spec).__name__}")  # pragma: no cover
