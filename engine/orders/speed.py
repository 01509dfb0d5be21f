"""Speed sources for computed order tracking: everything becomes a shaft angle.

Every source (an explicit speed profile, a video IAS result, a tacho pulse
train) returns one :class:`ShaftAngle`: the shaft angle theta(t) in
revolutions as a smooth piecewise polynomial on the *accelerometer* clock, its
derivative (the speed, rev/s) and the time span over which it is known. The
angle is never evaluated outside that span: the order tracker trims the
analysed signal to the overlap instead of extrapolating.

Angles are in revolutions (orders are cycles per revolution, so that is the
natural unit); ``angle_rad`` converts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import interpolate, ndimage

from engine.errors import BadParameter, InputError

__all__ = [
    "ShaftAngle",
    "SpeedCurve",
    "shaft_from_speed",
    "shaft_from_track_result",
    "tacho_pulse_times",
    "shaft_from_pulses",
    "shaft_from_tacho",
    "speed_samples",
]


@dataclass(frozen=True)
class ShaftAngle:
    """Shaft angle theta(t) (rev) and speed (rev/s) over a known time span.

    Attributes
    ----------
    angle_pp : scipy.interpolate.PPoly
        theta(t) in revolutions, t in seconds on the accelerometer clock.
    t_start_s, t_end_s : float
        Span over which the angle is known; never evaluated outside it.
    source : str
        ``"profile"``, ``"ias"`` or ``"tacho"``.
    t_knots_s, rev_per_s_knots : ndarray, shape (k,)
        The samples the curve was built from (speed at the knots), for
        plots and reports.
    info : dict
        Source-specific facts for the result's ``meta`` (samples dropped,
        pulses missed or merged, gaps...).
    """

    angle_pp: interpolate.PPoly
    t_start_s: float
    t_end_s: float
    source: str
    t_knots_s: np.ndarray
    rev_per_s_knots: np.ndarray
    info: dict = field(default_factory=dict)
    speed_pp: interpolate.PPoly | None = None

    def __post_init__(self) -> None:
        if self.speed_pp is None:
            object.__setattr__(self, "speed_pp", self.angle_pp.derivative())

    def _check(self, t_s: np.ndarray) -> np.ndarray:
        t_s = np.asarray(t_s, dtype=float)
        tol = 1e-9 * max(1.0, abs(self.t_end_s))
        if t_s.size and (t_s.min() < self.t_start_s - tol or t_s.max() > self.t_end_s + tol):
            raise InputError(
                f"speed: time {t_s.min():.6g}..{t_s.max():.6g} s is outside the speed span "
                f"{self.t_start_s:.6g}..{self.t_end_s:.6g} s (no extrapolation)"
            )
        return t_s

    def angle_rev(self, t_s: np.ndarray) -> np.ndarray:
        """Shaft angle (rev) at times ``t_s`` (s) inside the span."""
        return self.angle_pp(self._check(t_s))

    def angle_rad(self, t_s: np.ndarray) -> np.ndarray:
        """Shaft angle (rad) at times ``t_s`` (s) inside the span."""
        return 2.0 * np.pi * self.angle_rev(t_s)

    def rev_per_s(self, t_s: np.ndarray) -> np.ndarray:
        """Shaft speed (rev/s) at times ``t_s`` (s) inside the span."""
        return self.speed_pp(self._check(t_s))

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s


#: Alias: the brief calls the common speed-source object a "speed curve".
SpeedCurve = ShaftAngle


def _as_1d(name: str, a) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not numeric ({exc})") from None
    if arr.ndim != 1:
        raise InputError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    return arr


def _check_ratio(ratio: float) -> float:
    ratio = float(ratio)
    if not np.isfinite(ratio) or ratio <= 0:
        raise InputError(f"ratio: must be a positive number, got {ratio}")
    return ratio


def shaft_from_speed(
    t_s,
    rev_per_s,
    *,
    time_offset_s: float = 0.0,
    ratio: float = 1.0,
    method: str = "cubic",
    source: str = "profile",
    info: dict | None = None,
    angle0_rev: float = 0.0,
) -> ShaftAngle:
    """Shaft angle from a sampled speed profile, by analytic integration.

    The speed is interpolated on its own time grid (a not-a-knot cubic spline,
    or PCHIP which never overshoots between samples) and the interpolant is
    integrated exactly (``antiderivative``), so the angle error is only the
    interpolation error of the speed, not an accumulated quadrature error.

    Parameters
    ----------
    t_s : array_like, shape (k,)
        Sample times (s), strictly increasing, k >= 2.
    rev_per_s : array_like, shape (k,)
        Speed (rev/s) at ``t_s``. Non-positive values are allowed here; the
        order tracker skips spans where the speed is not positive.
    time_offset_s : float
        Added to ``t_s`` to put the profile on the signal clock.
    ratio : float
        Multiplies the speed (gear ratio to the analysed shaft), > 0.
    method : {"cubic", "pchip", "linear"}
        Speed interpolant. ``"linear"`` makes the angle piecewise quadratic.
    angle0_rev : float
        The angle at the first time sample, rev (already times ``ratio``):
        where the angle's zero is, the zero of every order phase. Default 0:
        the profile's first sample is angle 0.
    """
    t = _as_1d("speed t_s", t_s) + float(time_offset_s)
    v = _as_1d("speed rev_per_s", rev_per_s) * _check_ratio(ratio)
    if t.size != v.size:
        raise InputError(f"speed: t_s has {t.size} samples but rev_per_s has {v.size}")
    if t.size < 2:
        raise InputError(f"speed: need at least 2 speed samples, got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        raise InputError("speed: time or speed contains NaN or infinity")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise InputError(f"speed: time is not strictly increasing (at sample {i + 1}, t={t[i + 1]:.6g} s)")
    if method == "linear" or t.size < 4:
        spline = interpolate.PPoly.from_spline(interpolate.make_interp_spline(t, v, k=1))
    elif method == "pchip":
        spline = interpolate.PchipInterpolator(t, v, extrapolate=False)
    elif method == "cubic":
        spline = interpolate.CubicSpline(t, v, bc_type="not-a-knot", extrapolate=False)
    else:
        raise InputError(f"speed method: unknown {method!r} (cubic, pchip, linear)")
    angle = spline.antiderivative()
    if not isinstance(angle, interpolate.PPoly):
        angle = interpolate.PPoly(angle.c, angle.x)
    if angle0_rev:
        angle.c[-1] += float(angle0_rev)  # every piece's constant term: the curve moves as a whole
    angle.extrapolate = False
    return ShaftAngle(
        angle_pp=angle,
        t_start_s=float(t[0]),
        t_end_s=float(t[-1]),
        source=source,
        t_knots_s=t,
        rev_per_s_knots=v,
        info=dict(info or {}),
    )


def shaft_from_track_result(
    result,
    *,
    time_offset_s: float = 0.0,
    ratio: float = 1.0,
    method: str = "cubic",
) -> ShaftAngle:
    """Shaft angle from a video tracking result (its IAS series).

    Only samples with ``ias.valid`` true and a non-null ``ias.rev_per_s`` are
    used; the spline bridges the invalid ones (the largest bridged gap is
    reported in ``info``). The video shows the shaft turning either way; the
    order spectrum does not depend on direction, so a negative (clockwise)
    speed is flipped and reported.

    Angle zero: the video's own (the frames' ``angle_rad``, 0 at the first
    frame). The integrated speed starts at the angle the frames measured at
    the first valid speed sample, so order phases refer to the video's angle
    zero; a result whose frames carry no angle there starts at 0 at that
    sample (``info["angle_zero"]`` says which).

    Parameters
    ----------
    result : engine.tacho.models.TrackResult | str | bytes | dict
        The result model, its JSON text, or its dict.
    time_offset_s : float
        Video clock to accelerometer clock: t_acc = t_video + offset.
    ratio : float
        Video shaft speed to analysed shaft speed (rev_per_s x ratio), > 0.
    """
    from engine.tacho.models import TrackResult  # local: keeps this module light
    from pydantic import ValidationError

    try:
        if isinstance(result, TrackResult):
            tr = result
        elif isinstance(result, (str, bytes, bytearray)):
            tr = TrackResult.model_validate_json(result)
        else:
            tr = TrackResult.model_validate(result)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ()))
        raise InputError(f"speed result: not a tracking result ({loc}: {first.get('msg')})") from None
    ias = tr.ias
    n = len(ias.t_s)
    if len(ias.rev_per_s) != n or len(ias.valid) != n:
        raise InputError("speed result: ias.t_s, ias.rev_per_s and ias.valid differ in length")
    t = np.asarray(ias.t_s, dtype=float)
    v = np.array([np.nan if s is None else s for s in ias.rev_per_s], dtype=float)
    ok = np.asarray(ias.valid, dtype=bool) & np.isfinite(v) & np.isfinite(t)
    if ok.sum() < 2:
        raise InputError(f"speed result: only {int(ok.sum())} valid IAS samples (need >= 2)")
    t_ok, v_ok = t[ok], v[ok]
    info: dict = {"n_samples": n, "n_valid": int(ok.sum()), "time_offset_s": float(time_offset_s), "ratio": float(ratio)}
    if np.median(v_ok) < 0:
        v_ok = -v_ok
        info["direction"] = "clockwise (speed sign flipped)"
    if t_ok.size > 2:
        dt = np.diff(t_ok)
        info["max_gap_s"] = float(dt.max())
        info["median_dt_s"] = float(np.median(dt))
    angle0_rev = _video_angle_rev(tr, float(t_ok[0]))
    if angle0_rev is None:
        info["angle_zero"] = "the first valid speed sample (the frames carry no angle there)"
        angle0_rev = 0.0
    else:
        info["angle_zero"] = "the video's angle zero (frames' angle_rad)"
        angle0_rev *= -1.0 if "direction" in info else 1.0  # clockwise: the angle flips with the speed
    return shaft_from_speed(
        t_ok, v_ok, time_offset_s=time_offset_s, ratio=ratio, method=method, source="ias", info=info,
        angle0_rev=angle0_rev * _check_ratio(ratio),
    )


def _video_angle_rev(tr, t_s: float) -> float | None:
    """The frames' shaft angle (rev) at time ``t_s`` on the speed series' clock (``t_angle_s``,
    else the frame time), interpolated between the frames that have one; None outside them."""
    pts = [((f.t_angle_s if f.t_angle_s is not None else f.t_s), f.angle_rad) for f in tr.frames
           if f.angle_rad is not None]
    if len(pts) < 2:
        return None
    tf, af = np.asarray(pts, dtype=float).T
    order = np.argsort(tf, kind="stable")
    tf, af = tf[order], af[order]
    if not (np.all(np.isfinite(tf)) and np.all(np.isfinite(af))) or not tf[0] <= t_s <= tf[-1]:
        return None
    return float(np.interp(t_s, tf, af)) / (2.0 * np.pi)


def tacho_pulse_times(
    x,
    fs_hz: float,
    *,
    trigger: float | None = None,
    hysteresis: float | None = None,
    t0_s: float = 0.0,
) -> np.ndarray:
    """Times of the rising trigger crossings of a tacho signal, sub-sample.

    A Schmitt trigger arms below ``trigger - hysteresis/2`` and fires above
    ``trigger + hysteresis/2`` (so noise on a slow edge gives one pulse, not
    several); each firing is timed where the signal crosses ``trigger`` itself,
    linearly interpolated between the two samples around the crossing.

    Parameters
    ----------
    x : array_like, shape (n,)
        Tacho signal.
    fs_hz : float
        Sample rate (Hz).
    trigger : float, optional
        Trigger level; default halfway between the 2nd and 98th percentiles.
    hysteresis : float, optional
        Full hysteresis width; default 20 % of that percentile range.
    t0_s : float
        Time of sample 0 (s).

    Returns
    -------
    ndarray, shape (p,)
        Crossing times (s), increasing.
    """
    x = _as_1d("tacho", x)
    if not np.all(np.isfinite(x)):
        raise InputError("tacho: signal contains NaN or infinity")
    lo_p, hi_p = np.percentile(x, [2.0, 98.0])
    span = hi_p - lo_p
    if span <= 0:
        raise InputError("tacho: signal is constant, no pulses")
    trig = 0.5 * (lo_p + hi_p) if trigger is None else float(trigger)
    hyst = 0.2 * span if hysteresis is None else abs(float(hysteresis))
    lo, hi = trig - 0.5 * hyst, trig + 0.5 * hyst
    # Schmitt state: +1 above hi, -1 below lo, carried forward in between.
    state = np.where(x > hi, 1, np.where(x < lo, -1, 0)).astype(np.int8)
    nz = np.flatnonzero(state)
    if nz.size == 0:
        return np.empty(0)
    s = state[nz]
    fire = nz[1:][(s[1:] == 1) & (s[:-1] == -1)]  # first sample above hi after being below lo
    if fire.size == 0:
        return np.empty(0)
    # the crossing of trig itself: last up-crossing i (x[i] < trig <= x[i+1]) with i+1 <= fire
    up = np.flatnonzero((x[:-1] < trig) & (x[1:] >= trig))
    k = np.searchsorted(up, fire - 1, side="right") - 1
    k = k[k >= 0]
    i = np.unique(up[k])
    frac = (trig - x[i]) / (x[i + 1] - x[i])
    return float(t0_s) + (i + frac) / float(fs_hz)


def _fix_pulses(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Merge extra pulses and count missed ones.

    Returns the kept pulse times, their pulse index (0, 1, 2, ... with a jump
    where pulses were missed), the number merged and the number missed.
    """
    n = t.size
    size = int(min(15, max(3, n - 1) | 1))
    med = ndimage.median_filter(np.diff(t), size=size, mode="nearest")
    med = np.append(med, med[-1])  # med[j]: local interval ending at pulse j (approx.)
    out = [t[0]]
    n_extra = 0
    j = 1
    while j < n:
        m = med[j - 1]
        if t[j] - out[-1] < 0.5 * m:
            # an extra pulse: either t[j] or the previously kept one is spurious;
            # drop the one whose removal leaves the interval closest to the median
            n_extra += 1
            if len(out) >= 2 and j + 1 < n:
                if abs((t[j] - out[-2]) - m) < abs((t[j + 1] - out[-1]) - m):
                    out[-1] = t[j]
            j += 1
            continue
        out.append(t[j])
        j += 1
    tk = np.asarray(out)
    d = np.diff(tk)
    med2 = ndimage.median_filter(d, size=int(min(15, max(3, d.size) | 1)), mode="nearest")
    r = d / med2
    step = np.where(r > 1.5, np.rint(r), 1.0).astype(int)
    idx = np.concatenate([[0], np.cumsum(step)])
    return tk, idx, n_extra, int((step - 1).sum())


def _index_from_gap(tk: np.ndarray, idx: np.ndarray, ppr: int, missing: int) -> tuple[np.ndarray, dict]:
    """Pulse indices of a wheel with ``missing`` teeth missing in a row (a 60-2 wheel: ppr 60,
    missing 2), re-based so that the first tooth after the first gap is index 0.

    :func:`_fix_pulses` has already counted the gap as ``missing`` missed pulses (an interval of
    ``missing + 1`` pitches); here the gaps are found, checked to come a whole number of
    revolutions apart (a wrong ``pulses_per_rev`` or ``missing_teeth`` fails), and made the
    angle reference, as an engine controller uses the gap.
    """
    steps = np.diff(idx)
    g = np.flatnonzero(steps == missing + 1)  # interval g (pulse g to g + 1) spans the gap
    if g.size == 0:
        raise BadParameter(
            f"missing_teeth {missing}: no gap of {missing + 1} tooth pitches among the {tk.size} pulses (is the "
            f"wheel {ppr}-{missing}? check pulses_per_rev and missing_teeth)", param="missing_teeth")
    after = idx[g + 1]  # index of the first tooth after each gap
    d = np.diff(after)
    off = np.flatnonzero(d % ppr)
    if off.size:
        j = int(off[0])
        raise BadParameter(
            f"missing_teeth {missing}: two gaps are {int(d[j])} tooth pitches apart, not a multiple of "
            f"pulses_per_rev {ppr} (at {tk[g[j + 1]]:.6g} s); check pulses_per_rev and missing_teeth",
            param="missing_teeth")
    info = {
        "missing_teeth": missing,
        "gaps": int(g.size),
        # a revolution whose gap was not seen (a pulse missed next to it): the count still holds
        "revolutions_without_gap": int((d // ppr - 1).sum()),
        "first_gap_s": float(tk[g[0] + 1]),
    }
    return idx - after[0], info


def _gap_hint(idx: np.ndarray) -> str | None:
    """A note when the missed pulses recur at one spacing with one gap size: a wheel with missing
    teeth that was not stated (the angle is still right: the gaps count as missed pulses)."""
    steps = np.diff(idx)
    g = np.flatnonzero(steps > 1)
    if g.size < 3 or np.unique(steps[g]).size != 1:
        return None
    spacing = np.diff(idx[g + 1])
    if np.unique(spacing).size != 1:
        return None
    return (f"the {g.size} missed-pulse gaps recur every {int(spacing[0])} pulses, each {int(steps[g[0]]) - 1} "
            f"missing: a wheel with missing teeth? (give missing_teeth {int(steps[g[0]]) - 1} and pulses_per_rev "
            f"{int(spacing[0])} to take its gap as angle 0)")


def shaft_from_pulses(
    t_pulse_s,
    pulses_per_rev: int = 1,
    *,
    smooth_pulses: int | None = None,
    ratio: float = 1.0,
    missing_teeth: int = 0,
) -> ShaftAngle:
    """Shaft angle from tacho pulse times.

    Pulse k is at angle k / pulses_per_rev (rev); a missed pulse (an interval
    about twice the local median) advances k by two, an extra pulse (an
    interval well under half the median) is merged. theta(t) is the
    least-squares cubic spline with a knot every ``smooth_pulses`` = m pulses
    (default: one knot per revolution, at least every 4 pulses), which
    averages trigger jitter out of the speed -- an interpolating spline
    through jittered pulses overshoots between them (5 us jitter at 100
    pulses/s: 0.27 % peak speed error instead of 0.03 %). ``smooth_pulses=0``
    interpolates exactly (the angle passes through every pulse).

    A wheel with missing teeth (``missing_teeth`` = 2 and ``pulses_per_rev``
    = 60 for a 60-2 wheel): its gap, an interval of ``missing_teeth + 1``
    pitches, is found in every revolution, checked to come once per
    revolution, and the first tooth after it is angle 0 (without
    ``missing_teeth`` the gaps count as missed pulses: the angle is right,
    angle 0 is the first pulse, and ``info["note"]`` suggests the wheel).

    Parameters
    ----------
    t_pulse_s : array_like, shape (p,)
        Pulse times (s), increasing, p >= 4.
    pulses_per_rev : int
        Pulses per revolution of the tacho shaft, missing teeth included.
    smooth_pulses : int, optional
        None: max(4, pulses_per_rev); 0: interpolate; m >= 4: least-squares
        spline, knots every m pulses (1..3 mean 4).
    ratio : float
        Tacho shaft to analysed shaft (angle x ratio), > 0.
    missing_teeth : int
        Teeth missing in a row at the wheel's reference mark; 0: none.
        At least 2 regular teeth per gap (``pulses_per_rev - missing_teeth >= 3``).
    """
    t = _as_1d("tacho pulses", t_pulse_s)
    ppr = int(pulses_per_rev)
    if ppr < 1:
        raise InputError(f"pulses_per_rev: must be >= 1, got {pulses_per_rev}")
    missing = int(missing_teeth)
    if missing < 0 or (missing and ppr - missing < 3):
        raise BadParameter(f"missing_teeth {missing_teeth}: needs 0, or at most pulses_per_rev - 3 "
                           f"(= {ppr - 3}) so that the gap stands out", param="missing_teeth")
    ratio = _check_ratio(ratio)
    if t.size < 4:
        raise BadParameter(f"tacho: found {t.size} pulses, need at least 4", param="trigger")
    if not np.all(np.isfinite(t)):
        raise InputError("tacho: pulse times contain NaN or infinity")
    if np.any(np.diff(t) <= 0):
        raise InputError("tacho: pulse times are not strictly increasing")
    tk, idx, n_extra, n_missed = _fix_pulses(t)
    if tk.size < 4:
        raise InputError(f"tacho: only {tk.size} usable pulses after merging extras")
    gap_info: dict = {}
    if missing:
        idx, gap_info = _index_from_gap(tk, idx, ppr, missing)
        n_missed -= gap_info["gaps"] * missing  # the wheel's gaps, not missed pulses
    else:
        note = _gap_hint(idx)
        if note:
            gap_info["note"] = note
    theta = idx * (ratio / ppr)
    m = max(4, ppr) if smooth_pulses is None else int(smooth_pulses)
    if 0 < m < 4:
        m = 4
    if m < 0:
        raise InputError(f"smooth_pulses: must be >= 0, got {smooth_pulses}")
    if m >= 4 and tk.size >= 2 * m:
        inner = tk[m:-m:m] if tk.size > 2 * m else np.empty(0)
        knots = np.concatenate([[tk[0]] * 4, inner, [tk[-1]] * 4])
        spl = interpolate.make_lsq_spline(tk, theta, knots, k=3)
        angle = interpolate.PPoly.from_spline(spl)
    else:
        angle = interpolate.CubicSpline(tk, theta, bc_type="not-a-knot")
        angle = interpolate.PPoly(angle.c, angle.x)
    angle.extrapolate = False
    mid = 0.5 * (tk[1:] + tk[:-1])
    v_mid = np.diff(theta) / np.diff(tk)
    info = {
        "n_pulses": int(t.size),
        "pulses_per_rev": ppr,
        "n_missed": n_missed,
        "n_extra": n_extra,
        "smooth_pulses": m,
        "ratio": ratio,
        **gap_info,
    }
    if missing:
        info["phase_reference"] = ("shaft angle 0 rev = the first tooth after the wheel's missing-teeth gap "
                                   "(its pulse time); cosine phase")
    return ShaftAngle(
        angle_pp=angle,
        t_start_s=float(tk[0]),
        t_end_s=float(tk[-1]),
        source="tacho",
        t_knots_s=mid,
        rev_per_s_knots=v_mid,
        info=info,
    )


def shaft_from_tacho(
    x,
    fs_hz: float,
    pulses_per_rev: int = 1,
    *,
    trigger: float | None = None,
    hysteresis: float | None = None,
    smooth_pulses: int | None = None,
    ratio: float = 1.0,
    t0_s: float = 0.0,
    missing_teeth: int = 0,
) -> ShaftAngle:
    """Shaft angle from a sampled tacho signal (see :func:`tacho_pulse_times`
    and :func:`shaft_from_pulses`)."""
    tp = tacho_pulse_times(x, fs_hz, trigger=trigger, hysteresis=hysteresis, t0_s=t0_s)
    shaft = shaft_from_pulses(tp, pulses_per_rev, smooth_pulses=smooth_pulses, ratio=ratio,
                              missing_teeth=missing_teeth)
    shaft.info["trigger"] = None if trigger is None else float(trigger)
    return shaft


def speed_samples(shaft: ShaftAngle) -> tuple[np.ndarray, np.ndarray]:
    """The derived speed at the times the curve was built from, as MATLAB's ``tachorpm``.

    Times are the curve's knots inside its span (the profile's or the IAS
    samples, the midpoints between tacho pulses); the speed is the curve the
    analysis uses (the smoothed one for a tacho), not the raw intervals.

    Returns
    -------
    t_s : ndarray, shape (k,)
        Times, s, on the signal clock.
    rev_per_s : ndarray, shape (k,)
        Speed of the analysed shaft (after the ratio), rev/s.
    """
    t = np.asarray(shaft.t_knots_s, dtype=float)
    t = t[(t >= shaft.t_start_s) & (t <= shaft.t_end_s)]
    return t, shaft.rev_per_s(t)
