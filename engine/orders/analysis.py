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

Phase: ``phase_deg`` (per order bin, and in the order tracks) is the cosine
phase relative to shaft angle 0 of the speed source (``meta.phase_reference``
says which instant that is), from the coherent (complex) average of the
segments (:mod:`engine.orders.spectrum`).

``max_order`` above what ``fs`` allows at the top speed (``NYQUIST_FRACTION``
of the Nyquist frequency) is clamped: ``max_order_used`` says to what, and
``warnings`` carries a line naming max_order.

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
from engine.orders.conditioning import amplitude_unit, condition_signal, to_db
from engine.orders.models import (
    FixedLine,
    FrequencyMap,
    IasSpeed,
    OrderMap,
    OrderParams,
    OrderSpectrumResult,
    OrderTracks,
    OrderTracksVsTime,
    ProfileSpeed,
    PulseTimesSpeed,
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
    CHUNK_SAMPLES,
    averaged_order_spectrum,
    coherent_order_spectrum,
    MAX_SPEED_BINS,
    MAX_TIME_WINDOWS,
    fixed_frequency_lines,
    line_apart_hz,
    step_bin_count,
    speed_binned_power,
    time_segment_power,
    main_lobe_half_width_bins,
    order_track_phases,
    order_tracks,
    order_tracks_vs_time,
    rpm_order_map,
    scale_power,
    segment_power,
    time_synchronous_average,
    track_bins,
    enbw_bins,
    window,
)

__all__ = [
    "OrderAnalysis",
    "analysis_memory",
    "check_analysis_memory",
    "check_steps",
    "ignored_options",
    "estimate_analysis_bytes",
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
#: Default rpm-frequency map resolution: this many / the longest analysed span's duration, Hz.
FREQ_MAP_SEGMENTS = 16
#: Highest usable order: this fraction of the time-domain Nyquist at top speed.
NYQUIST_FRACTION = 0.8
MIN_SAMPLES = 64
#: What shaft angle 0 (the zero of every phase) is, by speed source.
_PHASE_REFERENCE = {
    "profile": "shaft angle 0 rev = the rpm profile's first time (after time_offset_s); cosine phase",
    "tacho": "shaft angle 0 rev = the first tacho pulse (its trigger crossing); cosine phase",
    "ias": "shaft angle 0 rev = the video's angle zero (its frames' angle_rad; else its first valid speed sample), "
           "after time_offset_s; cosine phase",
}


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


def _phase_list(a) -> list[float | None]:
    """JSON-ready phases, degrees (6 decimals); NaN (undefined) becomes None, JSON null."""
    a = np.round(np.asarray(a, dtype=float), 6)
    return [None if v != v else v for v in a.tolist()]


# --- memory ------------------------------------------------------------------------------
#: Bytes per value of a result list (a Python float in a list, its JSON text, the array it came from).
_LIST_VALUE_BYTES = 64
#: Bytes per angle-domain sample: the resampled signal and its times (8 + 8), their
#: concatenation copies and the decimator's output.
_ANGLE_SAMPLE_BYTES = 48
#: Bytes per sample of all segments: the segment copy, the windowed copy, the half-length
#: complex spectrum and the power (8 + 8 + 8 + 4).
_SEGMENT_SAMPLE_BYTES = 28
#: The speed grids whatever the sizes (positive_runs' and the resampler's, a few arrays each).
_GRID_BYTES = 24 << 20


def analysis_memory(
    params: OrderParams,
    *,
    n_samples: int,
    fs_hz: float,
    revolutions: float,
    max_rev_per_s: float | None = None,
    channels: int = 1,
) -> dict[str, int]:
    """Estimated peak memory of :func:`analyse_orders`, bytes, by the parameter that drives it.

    Computed from sizes alone, before anything is allocated: ``n_samples``
    (per channel) of a ``channels``-column signal at ``fs_hz``, the
    ``revolutions`` of the analysed shaft over the span analysed and its top
    speed ``max_rev_per_s`` (for the clamp of ``max_order`` to what ``fs``
    allows; None: not clamped). Keys: ``"signal"`` (the samples themselves),
    ``"samples_per_rev"`` or ``"max_order"`` (whichever sets the angle-domain
    rate: the angle-domain signal, its segments and the map's, the TSA),
    ``"overlap"`` (the segments beyond a 50 % overlap), ``"resolution"`` (the
    spectrum's bins), ``"map_resolution"`` and ``"map_bins"`` (the map and
    order tracks; ``"map_rpm_step"`` instead of ``"map_bins"`` when that sets the speed bins),
    ``"freq_resolution_hz"`` (the rpm-frequency map) and
    ``"waveform_orders"`` (the order waveforms). :func:`estimate_analysis_bytes` is their sum. The map's share
    is an upper bound (as if the speed filled every one of its speed bins).
    """
    p = params
    n = max(0, int(n_samples))
    revs = max(0.0, float(revolutions))
    max_order = float(p.max_order)
    if max_rev_per_s is not None and max_rev_per_s > 0 and fs_hz > 0:
        max_order = min(max_order, max(0.01, np.floor(NYQUIST_FRACTION * 0.5 * fs_hz / max_rev_per_s * 100) / 100))
    spr = default_samples_per_rev(max_order) if p.samples_per_rev is None else int(p.samples_per_rev)
    n_ang = revs * spr
    rate_param = "max_order" if p.samples_per_rev is None else "samples_per_rev"

    # the spectrum's segments (as analyse_orders picks their length)
    if p.resolution is not None:
        r_req = float(np.ceil(1.0 / p.resolution - 1e-9))
    else:
        r_req = min(DEFAULT_MAX_SEGMENT_REVS, max(1.0, np.floor(revs / 4.5)))
    r_seg = max(1.0, min(r_req, np.floor(revs + 1e-9)))

    def seg_factor(r: float) -> float:  # sum of segment lengths / angle-domain length
        hop = max(1, int(round(r * (1.0 - p.overlap))))
        return r / hop

    def seg_factor_half(r: float) -> float:  # the same at a 50 % overlap
        return r / max(1, int(round(r * 0.5)))

    # the signal as read and as floats, and the fixed-size speed grids (positive_runs, the resampler)
    terms = {"signal": n * (channels + 3) * 8 + _GRID_BYTES, rate_param: 0, "overlap": 0, "resolution": 0,
             "map_resolution": 0, "map_bins": 0}
    terms[rate_param] += int(n_ang * _ANGLE_SAMPLE_BYTES + min(n_ang, 4 * n) * 16)
    f_half, f_all = seg_factor_half(r_seg), seg_factor(r_seg)
    terms[rate_param] += int(n_ang * min(f_half, f_all) * _SEGMENT_SAMPLE_BYTES)
    terms["overlap"] += int(n_ang * max(0.0, f_all - f_half) * _SEGMENT_SAMPLE_BYTES)
    n_bins = np.floor(max_order * r_seg + 1e-9) + 1
    terms["resolution"] += int(n_bins * 2 * _LIST_VALUE_BYTES)
    # the maps' speed bins (columns): map_bins, or as many as map_rpm_step makes over 0..the top speed
    # (at most MAX_SPEED_BINS: check_steps refuses more), never more than there are segments
    cols_key = "map_bins" if p.map_rpm_step is None else "map_rpm_step"

    def speed_cols(n_seg: float) -> float:
        if p.map_rpm_step is None:
            return float(p.map_bins)
        top = step_bin_count(0.0, 60.0 * max_rev_per_s, p.map_rpm_step) if max_rev_per_s else MAX_SPEED_BINS
        return float(max(1.0, min(top, n_seg, MAX_SPEED_BINS)))

    if p.map or p.track_orders:
        r_map = max(1.0, min(np.ceil(1.0 / p.map_resolution - 1e-9), np.floor(revs + 1e-9)))
        fm_half, fm_all = seg_factor_half(r_map), seg_factor(r_map)
        terms[rate_param] += int(n_ang * min(fm_half, fm_all) * _SEGMENT_SAMPLE_BYTES)
        terms["overlap"] += int(n_ang * max(0.0, fm_all - fm_half) * _SEGMENT_SAMPLE_BYTES)
        n_bins_map = np.floor(max_order * r_map + 1e-9) + 1
        n_seg_map = revs / max(1, int(round(r_map * (1.0 - p.overlap)))) + 1
        cols = speed_cols(n_seg_map)
        # the map (orders x speed bins) and the order tracks (tracked orders x speed bins, amplitude
        # and phase); the mean (or peak) per speed bin and map bin, 8 bytes a cell while combined
        cells = ((n_bins_map if p.map else 0) + 2 * len(p.track_orders or ())) * cols
        key = "map_resolution" if n_bins_map > cols else cols_key
        terms[key] = terms.get(key, 0) + int(cells * (_LIST_VALUE_BYTES + 8) + cols * n_bins_map * 8
                                             + n_bins_map * _LIST_VALUE_BYTES)
        if p.track_orders:
            # the tracks versus time: per map segment, amplitude and phase of each order (and the
            # complex amplitudes of its bins, 16 bytes each), plus t_s and rev_per_s
            per_seg = 2 * len(p.track_orders) * (_LIST_VALUE_BYTES + 8) + 3 * len(p.track_orders) * 16
            terms["map_resolution"] += int(n_seg_map * (per_seg + 2 * _LIST_VALUE_BYTES))
    if p.tsa:
        terms[rate_param] += int(n_ang * 8 + spr * _LIST_VALUE_BYTES)
    if (p.freq_map or p.fixed_hz) and fs_hz > 0 and n:
        # the rpm-frequency map: every segment's power up to f_max (8 bytes a bin), the map's cells
        duration_s = n / fs_hz
        df = p.freq_resolution_hz or FREQ_MAP_SEGMENTS / duration_s
        f_top = max_order * max_rev_per_s if max_rev_per_s else NYQUIST_FRACTION * 0.5 * fs_hz
        if p.fixed_hz:
            f_top = max(f_top, 1.25 * max(p.fixed_hz))
        n_freq = min(0.5 * fs_hz, p.freq_max_hz or f_top) / df + 1
        n_seg = n / max(1.0, (fs_hz / df) * (1.0 - p.overlap)) + 1
        # the map's cells: its speed bins (map_bins or map_rpm_step's) x its frequencies, combined (8
        # bytes) and listed
        terms["freq_resolution_hz"] = int(n_seg * n_freq * 8 + n_freq * speed_cols(n_seg) * (_LIST_VALUE_BYTES + 16)
                                          + min(n, CHUNK_SAMPLES) * _SEGMENT_SAMPLE_BYTES)
    if p.waveform_orders:
        # per order: the demodulated angle signal and its filtered copy (complex), the waveform (8
        # bytes a sample) and its table row
        terms["waveform_orders"] = int(len(p.waveform_orders) * (n_ang * 48 + n * (8 + 16)))
    return {k: int(v) for k, v in terms.items() if v}


def estimate_analysis_bytes(params: OrderParams, **sizes) -> int:
    """Estimated peak memory of :func:`analyse_orders`, bytes (the sum of :func:`analysis_memory`;
    same keyword arguments)."""
    return int(sum(analysis_memory(params, **sizes).values()))


def check_analysis_memory(params: OrderParams, max_bytes: int | None, **sizes) -> int:
    """The estimate (bytes) when it is within ``max_bytes`` (None: no budget); else
    :class:`~engine.errors.BadParameter` naming the parameter that needs the most of it."""
    terms = analysis_memory(params, **sizes)
    total = int(sum(terms.values()))
    if max_bytes is None or total <= max_bytes:
        return total
    param, part = max(terms.items(), key=lambda kv: kv[1])
    mib = lambda b: f"{b / 2**20:,.0f} MiB"  # noqa: E731
    what = {
        "signal": "the signal itself is too long: analyse a shorter part of it",
        "samples_per_rev": f"samples_per_rev {params.samples_per_rev} over {sizes.get('revolutions', 0):,.0f} "
                           "revolutions: lower samples_per_rev",
        "max_order": f"max_order {params.max_order:g} sets {default_samples_per_rev(params.max_order)} samples per "
                     f"revolution over {sizes.get('revolutions', 0):,.0f} revolutions: lower max_order",
        "overlap": f"overlap {params.overlap:g} repeats every sample in many segments: lower overlap",
        "resolution": f"resolution {params.resolution} makes very many order bins: raise resolution",
        "map_resolution": f"map_resolution {params.map_resolution:g} makes very many map bins: raise map_resolution",
        "map_bins": f"map_bins {params.map_bins} x the map's orders: lower map_bins or max_order",
        "map_rpm_step": f"map_rpm_step {params.map_rpm_step} makes very many speed bins x the map's orders: raise "
                        "map_rpm_step or lower max_order",
        "freq_resolution_hz": f"freq_resolution_hz {params.freq_resolution_hz} makes very many bins on the "
                              "rpm-frequency map: raise freq_resolution_hz or lower freq_max_hz",
        "waveform_orders": f"{len(params.waveform_orders or ())} waveform orders over the whole signal: fewer "
                           "waveform_orders",
    }[param]
    raise BadParameter(
        f"{param}: the analysis would need about {mib(total)} of memory, over the budget of {mib(max_bytes)} "
        f"({what}; {mib(part)} of it)", param=param)


def check_steps(params: OrderParams, *, rev_per_s: tuple[float, float] | None = None,
                span_s: float | None = None) -> None:
    """:class:`~engine.errors.BadParameter` naming ``map_rpm_step`` or ``track_time_step_s`` when
    it is too fine for what it divides: more than MAX_SPEED_BINS speed bins over the speeds
    ``rev_per_s`` (lowest, highest; rev/s of the analysed shaft), or more than MAX_TIME_WINDOWS
    windows over ``span_s`` seconds. Only a step that is used is checked (the rpm step by the
    maps and tracks, the time step by the tracks); a range not given is not checked."""
    p = params
    if p.map_rpm_step is not None and rev_per_s is not None and (p.map or p.track_orders or p.freq_map
                                                                  or p.fixed_hz):
        lo, hi = (max(0.0, float(v)) for v in rev_per_s)
        n = step_bin_count(60.0 * lo, 60.0 * hi, p.map_rpm_step)
        if n > MAX_SPEED_BINS:
            least = _ceil_sig(60.0 * (hi - lo) / (MAX_SPEED_BINS - 2))  # bins on multiples: range / step + 2 at most
            raise BadParameter(
                f"map_rpm_step: {p.map_rpm_step:g} rpm makes {n:,.0f} speed bins over {60 * lo:.6g}..{60 * hi:.6g} "
                f"rpm, more than {MAX_SPEED_BINS}: raise it (to {least:g} rpm or more)", param="map_rpm_step")
    if p.track_time_step_s is not None and span_s is not None and p.track_orders:
        n = step_bin_count(0.0, max(0.0, float(span_s)), p.track_time_step_s, origin=0.0)
        if n > MAX_TIME_WINDOWS:
            raise BadParameter(
                f"track_time_step_s: {p.track_time_step_s:g} s makes {n:,.0f} time windows over {float(span_s):.6g} s, "
                f"more than {MAX_TIME_WINDOWS:,}: raise it (to {_ceil_sig(float(span_s) / (MAX_TIME_WINDOWS - 1)):g} s "
                "or more)", param="track_time_step_s")


def _ceil_sig(x: float, digits: int = 3) -> float:
    """``x`` rounded up to ``digits`` significant digits (a least value that still works)."""
    if not (x > 0 and np.isfinite(x)):
        return float(x)
    e = 10.0 ** (np.floor(np.log10(x)) - digits + 1)
    return float(np.ceil(x / e * (1 - 1e-12)) * e)


def ignored_options(params: OrderParams) -> list[str]:
    """One warning line per option given without the part of the analysis it modifies (it is
    then ignored): freq_max_hz and freq_resolution_hz without the rpm-frequency map,
    map_rpm_step and average peak-hold without a map or tracks, track_time_step_s without
    tracks. Each line starts with the parameter's name."""
    p = params
    freq = p.freq_map or bool(p.fixed_hz)
    binned = p.map or bool(p.track_orders) or freq
    out = []
    for name in ("freq_max_hz", "freq_resolution_hz"):
        if getattr(p, name) is not None and not freq:
            out.append(f"{name}: ignored: it sets the rpm-frequency map, which was not asked for (freq_map or fixed_hz)")
    if p.map_rpm_step is not None and not binned:
        out.append("map_rpm_step: ignored: it sets the speed bins of the maps and of the tracks vs speed, none of "
                   "which was asked for (map, freq_map, fixed_hz or track_orders)")
    if p.average != "rms" and not binned:
        out.append(f"average: {p.average} ignored: it combines the segments of the maps and the tracks, none of which "
                   "was asked for (map, freq_map, fixed_hz or track_orders); the order spectrum is always the rms "
                   "(Welch) average")
    if p.track_time_step_s is not None and not p.track_orders:
        out.append("track_time_step_s: ignored: it sets the time windows of the order tracks, which were not asked "
                   "for (track_orders)")
    return out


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
    max_bytes: int | None = None,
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
    max_bytes : int, optional
        Memory budget: when :func:`estimate_analysis_bytes` says the analysis
        needs more, :class:`~engine.errors.BadParameter` names the parameter
        to change, before anything large is allocated.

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
    # calibration, detrend, high-pass: on the whole record, before the speed trims it (the
    # zero-phase filter's ends are then outside what is analysed, where the record allows)
    x, conditioning = condition_signal(x, fs_hz, sensitivity=p.sensitivity, detrend=p.detrend,
                                       highpass_hz=p.highpass_hz)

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
    warnings: list[str] = []
    if clamped:
        max_order = float(np.floor(o_lim * 100) / 100)
        warnings.append(
            f"max_order {p.max_order:g} is above what fs {fs_hz:g} Hz allows at the top speed {v_max:.4g} rev/s "
            f"({NYQUIST_FRACTION:g} x Nyquist / speed = {o_lim:.4g}); max_order_used {max_order:g}"
        )
    warnings += ignored_options(p)
    top_hz = max_order * v_max
    if p.highpass_hz is not None and p.highpass_hz >= top_hz:
        warnings.append(f"highpass_hz: {p.highpass_hz:g} Hz is above every analysed order's frequency (max_order_used "
                        f"{max_order:g} x the top speed {v_max:.4g} rev/s = {top_hz:.4g} Hz): the high-pass takes "
                        "them all out (-6 dB at the cut-off, -48 dB an octave below)")
    spr = default_samples_per_rev(max_order) if p.samples_per_rev is None else int(p.samples_per_rev)
    # a step too fine for the speeds / time it divides: named before anything is allocated
    v_min = min(float(np.min(speed.rev_per_s(np.linspace(a, b, 2001)))) for a, b in runs)
    check_steps(p, rev_per_s=(v_min, v_max), span_s=runs[-1][1] - runs[0][0])
    if max_bytes is not None:  # before the angle-domain signals are allocated
        revs = sum(float(speed.angle_rev(np.array([b]))[0] - speed.angle_rev(np.array([a]))[0]) for a, b in runs)
        check_analysis_memory(p, max_bytes, n_samples=x.size, fs_hz=fs_hz, revolutions=revs, max_rev_per_s=v_max)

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
    # the angle of each run's first sample: phases are referred to shaft angle 0, so runs (and
    # segments) average coherently
    pieces = [(s.x, s.t_s, s.angle0_rev) for s in angle_signals]
    segs = segment_power(pieces, spr, r_seg, overlap=p.overlap, window_name=p.window, max_bins=n_bins)
    orders, amp = averaged_order_spectrum(segs, p.amplitude)
    _, phase, _ = coherent_order_spectrum(segs)

    # the map's speed bins: an rpm window, or map_bins equal bins
    step = None if p.map_rpm_step is None else p.map_rpm_step / 60.0
    db = p.db_ref is not None

    def amp_out(a):
        """Amplitudes as the result states them: linear, or dB re db_ref (after every average)."""
        return to_db(a, p.db_ref, p.amplitude) if db else a

    res_map = None
    res_tracks = None
    freq_info: dict = {}
    if p.map or p.track_orders:
        r_map = int(max(1, min(np.ceil(1.0 / p.map_resolution - 1e-9), np.floor(longest + 1e-9))))
        n_bins_map = int(np.floor(max_order * r_map + 1e-9)) + 1
        keep = None
        if p.track_orders:  # the tracks' bins keep their complex amplitude in every segment
            m_orders_all = np.arange(n_bins_map) / r_map
            keep = np.concatenate(track_bins(m_orders_all, p.track_orders))
        msegs = segment_power(pieces, spr, r_map, overlap=p.overlap, window_name=p.window, max_bins=n_bins_map,
                              keep_bins=keep)
        m_orders, m_speed, m_amp = rpm_order_map(msegs, n_bins=p.map_bins, amplitude=p.amplitude,
                                                 average=p.average, step_rev_per_s=step)
        if p.map:
            res_map = OrderMap(
                orders=_round_list(m_orders), rev_per_s=_round_list(m_speed, 6),
                amplitude=[_round_list(amp_out(row), None) for row in m_amp],
            )
        if p.track_orders:
            tr = order_tracks(m_orders, m_amp, p.track_orders)
            tr_phase = order_track_phases(msegs, p.track_orders, n_bins=p.map_bins, average=p.average,
                                          step_rev_per_s=step)
            t_s, v_t, amp_t, phase_t = order_tracks_vs_time(msegs, p.track_orders, amplitude=p.amplitude,
                                                            average=p.average, time_step_s=p.track_time_step_s)
            res_tracks = OrderTracks(
                orders=[float(o) for o in p.track_orders], rev_per_s=_round_list(m_speed, 6),
                amplitude=[_round_list(amp_out(row), None) for row in tr],
                phase_deg=[_phase_list(row) for row in tr_phase],
                vs_time=OrderTracksVsTime(
                    t_s=_round_list(t_s, 9), rev_per_s=_round_list(v_t, 6),
                    amplitude=[_round_list(amp_out(row), None) for row in amp_t],
                    phase_deg=[_phase_list(row) for row in phase_t],
                ),
            )
    res_freq = None
    if p.freq_map or p.fixed_hz:
        res_freq, freq_info, freq_warnings = _frequency_map(x, fs_hz, t0_s, speed, angle_signals, p, max_order,
                                                            v_max, step, amp_out)
        warnings += freq_warnings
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
        "main_lobe_half_width_bins": main_lobe_half_width_bins(p.window),
        "phase_reference": speed.info.get("phase_reference")
        or _PHASE_REFERENCE.get(speed.source, "shaft angle 0 rev of the speed source"),
        "conditioning": conditioning,
        "average": p.average,
        **({"map_rpm_step": p.map_rpm_step} if p.map_rpm_step is not None else {}),
        **({"track_time_step_s": p.track_time_step_s} if p.track_time_step_s is not None else {}),
        **({"freq_map": freq_info} if freq_info else {}),
        "resample": [s.info for s in angle_signals],  # one entry per analysed run
        "speed": {"source": speed.source, **{k: v for k, v in speed.info.items() if k != "phase_reference"}},
        "elapsed_s": round(time.perf_counter() - t_start, 6),
    }
    result = OrderSpectrumResult(
        orders=_round_list(orders),
        amplitude=_round_list(amp_out(amp), None),
        amplitude_kind=p.amplitude,
        units=conditioning.get("units"),
        amplitude_scale="db" if db else "linear",
        db_ref=p.db_ref,
        amplitude_unit=amplitude_unit(p.amplitude, conditioning.get("units"), p.db_ref),
        window=p.window,
        resolution_orders=1.0 / r_seg,
        samples_per_rev=spr,
        revolutions=revolutions,
        speed_source=speed.source,
        meta=meta,
        phase_deg=_phase_list(phase),
        max_order_used=max_order,
        warnings=warnings,
        map=res_map,
        freq_map=res_freq,
        tracks=res_tracks,
        tsa=res_tsa,
    )
    return OrderAnalysis(result, angle_signals)


def _frequency_map(x, fs_hz, t0_s, shaft, angle_signals, p: OrderParams, max_order, v_max, step, amp_out):
    """The rpm-frequency (Campbell) map of the analysed spans: windowed spectra of time segments,
    each at its mean speed (revolutions / duration), combined in the order map's speed bins;
    and the fixed-frequency lines on it. Returns (FrequencyMap, meta, warnings)."""
    spans = [(float(s.t_s[0]), float(s.t_s[-1])) for s in angle_signals]
    longest_s = max(b - a for a, b in spans)
    res_req = p.freq_resolution_hz or FREQ_MAP_SEGMENTS / longest_s
    n_fft = int(round(fs_hz / res_req))
    longest_n = int(np.floor(longest_s * fs_hz)) + 1
    if n_fft > longest_n:
        raise BadParameter(f"freq_resolution_hz: {res_req:g} Hz needs segments of {n_fft / fs_hz:.4g} s, longer "
                           f"than the longest analysed span ({longest_s:.4g} s): raise it", param="freq_resolution_hz")
    if n_fft < 8:
        raise BadParameter(f"freq_resolution_hz: {res_req:g} Hz leaves segments of {n_fft} samples at fs "
                           f"{fs_hz:g} Hz: lower it", param="freq_resolution_hz")
    df = fs_hz / n_fft
    f_top = max_order * v_max
    if p.fixed_hz:
        f_top = max(f_top, 1.25 * max(p.fixed_hz))
    f_max = min(0.5 * fs_hz, p.freq_max_hz or f_top)
    n_bins = int(np.floor(f_max / df + 1e-9)) + 1
    hop = max(1, int(round(n_fft * (1.0 - p.overlap))))
    starts, speeds = [], []
    for a, b in spans:
        i_a = int(np.ceil((a - t0_s) * fs_hz - 1e-9))
        i_b = min(x.size - 1, int(np.floor((b - t0_s) * fs_hz + 1e-9)))
        st = np.arange(i_a, i_b - n_fft + 2, hop)
        if not st.size:
            continue
        ta, tb = t0_s + st / fs_hz, t0_s + (st + n_fft - 1) / fs_hz
        starts.append(st)
        speeds.append((shaft.angle_rev(tb) - shaft.angle_rev(ta)) / (tb - ta))
    starts, speeds = np.concatenate(starts), np.concatenate(speeds)
    power = time_segment_power(x, fs_hz, n_fft, starts, window_name=p.window, max_bins=n_bins)
    v, pm = speed_binned_power(power, speeds, n_bins=p.map_bins, average=p.average, step_rev_per_s=step)
    freq = np.arange(n_bins) * df
    lobe = main_lobe_half_width_bins(p.window)
    # below f_apart an order's peak moves less than four line tolerances (one main-lobe width for
    # hann and flattop) over the speeds: the map cannot tell it from a fixed line there; above it a
    # ridge is a line only if its peak stays put in the speed bins (fixed_frequency_lines)
    v_lo, v_hi = float(np.min(v)), float(np.max(v))
    f_apart = line_apart_hz(df, lobe, v_lo, v_hi)
    lines = fixed_frequency_lines(freq, pm, p.fixed_hz or (), lobe_half_width_bins=lobe, min_auto_hz=f_apart,
                                  rev_per_s=v)
    amp = scale_power(pm, p.amplitude)  # (b, k)
    fixed = [FixedLine(stated_hz=ln["stated_hz"], freq_hz=ln["freq_hz"],
                       prominence_db=None if ln["prominence_db"] is None else round(ln["prominence_db"], 3),
                       amplitude=[] if ln["bin"] is None else _round_list(amp_out(amp[:, ln["bin"]]), None))
             for ln in lines]
    warnings = [f"freq_map: fixed_hz {f:g} Hz is above the map's highest frequency {freq[-1]:g} Hz (check freq_max_hz "
                f"and fs)" for f in (p.fixed_hz or ()) if f > freq[-1]]
    for ln in lines:
        f = ln["freq_hz"] or ln["stated_hz"]
        if ln["moves_with_speed"]:
            warnings.append(f"freq_map: the ridge near fixed_hz {ln['stated_hz']:g} Hz moves with the speed, as an "
                            "order does: no fixed line there")
        elif ln["stated_hz"] is not None and f < f_apart:
            warnings.append(f"freq_map: the speed varies too little ({60 * v_lo:.4g}..{60 * v_hi:.4g} rpm) for a "
                            f"line at {f:.4g} Hz to be told from an order on the rpm-frequency map (from "
                            f"{f_apart:.4g} Hz it can)")
    fmap = FrequencyMap(freq_hz=_round_list(freq), rev_per_s=_round_list(v, 6),
                        amplitude=[_round_list(amp_out(row), None) for row in amp.T],
                        resolution_hz=float(df), segments=int(starts.size), fixed_lines=fixed)
    info = {"segment_samples": n_fft, "segment_s": n_fft / fs_hz, "resolution_hz": float(df),
            "resolution_requested_hz": p.freq_resolution_hz, "freq_max_hz": float(freq[-1]), "segments": int(starts.size),
            "enbw_hz": float(enbw_bins(window(p.window, n_fft)) * df)}
    return fmap, info, warnings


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
    tacho=None,
    t0_s: float = 0.0,
) -> ShaftAngle:
    """Build the ShaftAngle described by ``params.speed`` (and ``params.ratio``).

    Parameters
    ----------
    params : OrderParams
    data : ndarray, shape (n,) or (n, channels), optional
        The signal file's samples; for a tacho column given by index when
        ``tacho`` is not given.
    fs_hz : float, optional
        Their sample rate, Hz.
    track_result : TrackResult | str | dict, optional
        For an IAS source: the loaded result (the service resolves
        ``job_id``; the CLI reads ``path``). When omitted and ``path`` is
        set, the file is read here.
    tacho : engine.orders.io.SignalChannel, optional
        The tacho channel already read from the file, with its own rate and
        clock (:func:`engine.orders.io.signal_channel`); needed for a tacho
        column given by name.
    t0_s : float
        Time of sample 0 of ``data``, s (the file's time column).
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
    if isinstance(spec, PulseTimesSpeed):
        shaft = shaft_from_pulses(
            np.asarray(spec.pulse_times_s, dtype=float) + spec.time_offset_s, spec.pulses_per_rev,
            smooth_pulses=spec.smooth_pulses, ratio=params.ratio, missing_teeth=spec.missing_teeth,
        )
        shaft.info.update(input="pulse times", time_offset_s=float(spec.time_offset_s))
        shaft.info.setdefault("phase_reference", "shaft angle 0 rev = the first pulse time (after time_offset_s); "
                                                 "cosine phase")
        return shaft
    if isinstance(spec, TachoSpeed):
        if tacho is not None:
            x, fs_t, t0_t = tacho.x, tacho.fs_hz, tacho.t0_s
        else:
            if data is None or fs_hz is None:
                raise InputError("speed: a tacho column needs the signal data and its sample rate")
            if not isinstance(spec.tacho_column, int):
                raise InputError(f"tacho column {spec.tacho_column!r}: a name needs the file's columns "
                                 "(engine.orders.io.signal_channel)")
            arr = np.asarray(data, dtype=float)
            arr = arr[:, None] if arr.ndim == 1 else arr
            if spec.tacho_column >= arr.shape[1]:
                raise InputError(f"tacho column {spec.tacho_column}: the file has {arr.shape[1]} column(s)")
            x, fs_t, t0_t = arr[:, spec.tacho_column], fs_hz, t0_s
        return shaft_from_tacho(
            x, fs_t, spec.pulses_per_rev, trigger=spec.trigger, hysteresis=spec.hysteresis,
            smooth_pulses=spec.smooth_pulses, ratio=params.ratio, t0_s=t0_t, missing_teeth=spec.missing_teeth,
        )
    raise InputError(f"speed: unknown source {type(spec).__name__}")  # pragma: no cover
