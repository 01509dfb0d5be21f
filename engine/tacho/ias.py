"""Instantaneous angular speed from tracked angles and centres (paper 2.5.1).

* :func:`resolve_angles` turns per-frame measurements (the inner hexagon's
  rotation, precise but only defined mod 60 deg, and the logo-marked vertex,
  absolute but sometimes confused with the "JD" end or another diagonal) into
  one unwrapped angle track, detecting and compensating 180 deg and 60 deg
  errors instead of dropping frames.
* :func:`ias_differencing` differentiates the angle with the real timestamps.
* :func:`ias_hilbert` demodulates the once-per-revolution wobble of the
  outer hexagon's centre (eq. 15-17).
* :func:`lowpass` is the zero-phase FIR low-pass (default order 50, cutoff
  0.1 fs/2) applied to both.

Angles are radians, counter-clockwise positive as seen in the video;
speeds are returned in rev/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

SIXTY = np.pi / 3
TWO_PI = 2.0 * np.pi


def _wrap(a, period=TWO_PI):
    return (np.asarray(a, dtype=np.float64) + period / 2) % period - period / 2


@dataclass
class ResolvedAngles:
    angle_rad: np.ndarray  # (n,) unwrapped, NaN where unknown
    flags: list[list[str]]  # per frame


def resolve_angles(
    t_s: np.ndarray,
    hex_theta: np.ndarray,
    raw_angle: np.ndarray,
    confidence: np.ndarray,
    min_confidence: float = 0.002,
    fallback_speed: np.ndarray | None = None,
    fallback_weight: np.ndarray | float = 1.0,
    sigma_accel_deg: float = 5.0,
    logo_cost: float = 4.0,
) -> ResolvedAngles:
    """Unwrap and compensate the logo-marked vertex angle over a whole track.

    The inner hexagon fixes every angle mod 60 deg precisely; what remains is
    which of its six vertices carries the logo in each frame (a "sector"
    ``s_k``). The most plausible sequence of sectors is found by dynamic
    programming (Viterbi) over pairs of consecutive sectors, scoring

    * motion: the change of speed between consecutive steps, in units of
      ``sigma_accel_deg`` per frame (a wrong sector is a 60 deg jump);
    * logo: ``logo_cost`` for every confident logo reading that disagrees
      (a 180 deg "JD" confusion or a wrong diagonal costs one reading, while
      a track that follows it pays two 60-180 deg jumps);
    * an independent speed (``fallback_speed``, e.g. from the centre wobble)
      where given, weakly (an alias step of 60 deg per frame costs an eighth
      of a logo vote): it tells speed aliases apart where logos are scarce.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Time of each angle, s (strictly increasing).
    hex_theta : ndarray, shape (n,)
        Inner hexagon rotation, rad, meaningful mod 60 deg; NaN where the
        hexagon stage failed.
    raw_angle : ndarray, shape (n,)
        Angle of the vertex the logo marks, rad mod 2 pi; NaN where unknown.
    confidence : ndarray, shape (n,)
        Logo confidence (score margin of the chosen end over the others);
        frames below ``min_confidence`` do not vote.
    fallback_speed : ndarray, shape (n,), optional
        Independent speed estimate, rad/s, NaN where unknown.
    fallback_weight : float or ndarray, shape (n,)
        Weight of that estimate per sample: 1 costs an alias step of 60 deg
        per frame half a unit (an eighth of a logo vote); 8 makes it cost as
        much as one logo vote (for an estimate as reliable as a logo).

    Returns
    -------
    ResolvedAngles
        Unwrapped angle (NaN where the hexagon failed) and per-frame flags
        (``flip180``/``flip60``: the logo reading was overruled;
        ``logo_lost``; ``stage_failed``).
    """
    t = np.asarray(t_s, dtype=np.float64)
    th = np.asarray(hex_theta, dtype=np.float64)
    raw = np.asarray(raw_angle, dtype=np.float64)
    conf = np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=-1.0)
    n = t.size
    flags: list[list[str]] = [[] for _ in range(n)]
    good = np.isfinite(th)
    for k in np.flatnonzero(~good):
        flags[k].append("stage_failed")
    logo_ok = good & np.isfinite(raw) & (conf >= min_confidence)
    for k in np.flatnonzero(good & ~logo_ok):
        flags[k].append("logo_lost")
    angle = np.full(n, np.nan)
    idx = np.flatnonzero(good)
    if idx.size == 0:
        return ResolvedAngles(angle, flags)
    fb = None if fallback_speed is None else np.asarray(fallback_speed, dtype=np.float64)
    fbw = np.broadcast_to(np.asarray(fallback_weight, dtype=np.float64), (n,))

    m = idx.size
    tt, base = t[idx], th[idx]
    obs = np.full(m, -1)
    ok = logo_ok[idx]
    obs[ok] = np.round(_wrap(raw[idx][ok] - base[ok]) / SIXTY).astype(int) % 6
    dt = np.diff(tt)
    dt_med = float(np.median(dt)) if dt.size else 1.0
    sig = np.radians(sigma_accel_deg) / dt_med  # speed change per step, rad/s
    # weak: one alias step (60 deg/frame) costs 0.5, an eighth of one logo vote,
    # so the wobble speed only decides where the logo is scarce
    fb_scale = np.radians(60.0) / dt_med * np.sqrt(2.0)
    S = np.arange(6)

    def obs_cost(j):
        if obs[j] < 0:
            return np.zeros(6)
        return np.where(S == obs[j], 0.0, logo_cost)

    def increments(j, w_prev):
        """Increment into frame j for every (s_{j-1}, s_j): (6, 6) rad."""
        a = base[j - 1] + SIXTY * S[:, None]
        b = base[j] + SIXTY * S[None, :]
        d = _wrap(b - a)
        if w_prev is not None:
            # follow the speed: across dropped frames (or near half a turn per
            # frame) the increment may exceed half a turn
            expect = w_prev[:, None] * dt[j - 1]
            d = d + TWO_PI * np.round((expect - d) / TWO_PI)
        return d

    if m == 1:
        s_best = np.array([int(np.argmin(obs_cost(0)))])
    else:
        # pair states (s_{j-1}, s_j) flattened to 36; cost and the last speed
        inc = increments(1, None)
        w = inc / dt[0]  # (6, 6) speed of the step into frame 1
        cost = obs_cost(0)[:, None] + obs_cost(1)[None, :]
        if fb is not None and np.isfinite(fb[idx[1]]):
            cost = cost + fbw[idx[1]] * ((w - fb[idx[1]]) / fb_scale) ** 2
        back: list[np.ndarray] = []
        ii, jj = np.indices((6, 6))  # (the chosen a per (b, c) picked out by indexing: take_along_axis, cheaper)
        obs_costs = np.where(obs[:, None] < 0, 0.0, np.where(S[None, :] == obs[:, None], 0.0, logo_cost))
        for j in range(2, m):
            # speeds of the previous step for each pair (a, b), expanded to (a, b, c)
            # increments(j, w[a]) for every a at once (the same arithmetic, elementwise)
            d0 = _wrap((base[j] + SIXTY * S[None, :]) - (base[j - 1] + SIXTY * S[:, None]))  # (b, c)
            d = d0[None] + TWO_PI * np.round((w[:, :, None] * dt[j - 1] - d0[None]) / TWO_PI)  # (a, b, c)
            w_new = d / dt[j - 1]
            accel = (w_new - w[:, :, None]) / sig
            total = cost[:, :, None] + accel**2 + obs_costs[j][None, None, :]
            if fb is not None and np.isfinite(fb[idx[j]]):
                total = total + fbw[idx[j]] * ((w_new - fb[idx[j]]) / fb_scale) ** 2
            best_a = np.argmin(total, axis=0)  # (b, c)
            cost = total[best_a, ii, jj]
            w = w_new[best_a, ii, jj]
            back.append(best_a)
        b_last, c_last = np.unravel_index(int(np.argmin(cost)), cost.shape)
        s_best = np.empty(m, int)
        s_best[-1], s_best[-2] = c_last, b_last
        for j in range(m - 1, 1, -1):
            s_best[j - 2] = back[j - 2][s_best[j - 1], s_best[j]]

    # the chosen sectors give every angle mod 2 pi; unwrap along the increments
    a_mod = base + SIXTY * s_best
    out = np.empty(m)
    out[0] = _wrap(a_mod[0])
    w_prev = None
    for j in range(1, m):
        d = _wrap(a_mod[j] - a_mod[j - 1])
        if w_prev is not None:
            d = d + TWO_PI * np.round((w_prev * dt[j - 1] - d) / TWO_PI)
        out[j] = out[j - 1] + d
        w_prev = d / dt[j - 1]
    angle[idx] = out
    for j in np.flatnonzero(obs >= 0):
        diff = (obs[j] - s_best[j]) % 6
        if diff == 3:
            flags[idx[j]].append("flip180")
        elif diff:
            flags[idx[j]].append("flip60")
    return ResolvedAngles(angle, flags)


def lowpass(x: np.ndarray, order: int = 50, cutoff: float = 0.1) -> np.ndarray:
    """Zero-phase FIR low-pass (``firwin``, ``order + 1`` taps, cutoff fraction of fs/2).

    NaNs are bridged by linear interpolation before filtering and restored
    afterwards. Short signals get a proportionally shorter filter.
    """
    x = np.asarray(x, dtype=np.float64)
    out = np.full_like(x, np.nan)
    ok = np.isfinite(x)
    if ok.sum() < 4:
        return out
    xi = np.interp(np.arange(x.size), np.flatnonzero(ok), x[ok])
    numtaps = order + 1
    max_taps = max(3, (x.size - 1) // 3)
    if numtaps > max_taps:
        numtaps = max_taps if max_taps % 2 == 1 else max_taps - 1
    b = signal.firwin(numtaps, cutoff)
    y = signal.filtfilt(b, [1.0], xi, padlen=min(3 * numtaps, x.size - 1))
    out[ok] = y[ok]
    return out


def ias_differencing(t_s: np.ndarray, angle_rad: np.ndarray) -> np.ndarray:
    """Speed (rev/s) at each sample by central differences of the unwrapped angle.

    Non-uniform timestamps (variable frame rate, dropped frames) are used as
    they are; unknown angles (NaN) are bridged by linear interpolation.
    """
    t = np.asarray(t_s, dtype=np.float64)
    a = np.asarray(angle_rad, dtype=np.float64)
    ok = np.isfinite(a)
    if ok.sum() < 2:
        return np.full(t.size, np.nan)
    a = np.interp(t, t[ok], a[ok])
    return np.gradient(a, t) / TWO_PI


def ias_lowpassed(t_s: np.ndarray, angle_rad: np.ndarray, order: int = 50, cutoff: float = 0.1) -> np.ndarray:
    """Low-passed IAS (rev/s) at each sample, correct for irregular timestamps.

    The FIR low-pass assumes uniform samples, which variable-frame-rate
    videos and dropped frames are not: the angle is interpolated by a cubic
    spline, differentiated on a uniform grid at the median frame rate,
    filtered there and read back at the sample times.
    """
    from scipy.interpolate import CubicSpline

    t = np.asarray(t_s, dtype=np.float64)
    a = np.asarray(angle_rad, dtype=np.float64)
    ok = np.isfinite(a)
    out = np.full(t.size, np.nan)
    if ok.sum() < 4:
        return out
    tk, ak = t[ok], a[ok]
    dt = float(np.median(np.diff(tk)))
    tu = np.arange(tk[0], tk[-1] + 0.5 * dt, dt)
    v = CubicSpline(tk, ak)(tu, 1) / TWO_PI
    vf = lowpass(v, order, cutoff)
    out[:] = np.interp(t, tu, vf)
    out[(t < tk[0]) | (t > tk[-1])] = np.nan
    return out


def moving_average(x: np.ndarray, window) -> np.ndarray:
    """Centred moving average with edge-shrunk windows.

    ``window`` is one length for all samples, or an array with one length per
    sample (a window that follows, e.g., a whole number of revolutions).
    """
    x = np.asarray(x, dtype=np.float64)
    w = np.broadcast_to(np.asarray(window, dtype=np.int64), x.shape)
    w = np.clip(w, 1, max(1, x.size))
    c = np.concatenate([[0.0], np.cumsum(x)])
    half = w // 2
    i = np.arange(x.size)
    lo = np.clip(i - half, 0, x.size)
    hi = np.clip(i + half + 1, 0, x.size)
    return (c[hi] - c[lo]) / (hi - lo)


def angle_from_speed(t_s: np.ndarray, rev_per_s: np.ndarray) -> np.ndarray:
    """Angle (rad, 0 at the first sample) by trapezoidal integration of a speed; NaN speeds count as 0."""
    t = np.asarray(t_s, dtype=np.float64)
    f = np.nan_to_num(np.asarray(rev_per_s, dtype=np.float64))
    return TWO_PI * np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(t))])


def revolution_mean(x: np.ndarray, phase_rad: np.ndarray, n_rev: float = 1.0) -> np.ndarray:
    """Mean of ``x`` over ``n_rev`` whole revolutions of ``phase_rad`` centred on each sample.

    The mean is an integral over the phase, not over time: a component that
    turns once per revolution cancels exactly even while the speed changes
    within the window (a running mean over a fixed number of samples holds a
    fraction of a turn more or less whenever the shaft accelerates, and that
    fraction leaks into the mean). The phase is travelled distance: turns in
    either direction count. Near the ends the window shrinks.

    Parameters
    ----------
    x : ndarray, shape (n,)
    phase_rad : ndarray, shape (n,)
        Rotation angle at each sample, rad (NaNs bridged linearly).
    n_rev : float
        Window length in revolutions.
    """
    x = np.asarray(x, dtype=np.float64)
    ph = np.asarray(phase_rad, dtype=np.float64)
    ok = np.isfinite(ph)
    if ok.sum() < 2:
        return np.full_like(x, np.nan)
    i = np.arange(ph.size)
    ph = np.interp(i, i[ok], ph[ok])
    p = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(ph)))])
    c = np.concatenate([[0.0], np.cumsum(0.5 * (x[1:] + x[:-1]) * np.diff(p))])
    half = np.pi * n_rev
    lo = np.clip(p - half, p[0], p[-1])
    hi = np.clip(p + half, p[0], p[-1])
    span = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        m = (np.interp(hi, p, c) - np.interp(lo, p, c)) / span
    return np.where(span > 1e-9, m, x)


@dataclass
class HilbertIAS:
    rev_per_s: np.ndarray
    valid: np.ndarray
    amplitude_px: np.ndarray
    noise_px: float
    demodulable: np.ndarray | None = None  # wobble strong enough, at any speed
    phase_rad: np.ndarray | None = None  # the wobble's unwrapped phase


def ias_hilbert(
    t_s: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    mean_window: int | np.ndarray = 51,
    min_snr: float = 4.0,
    min_amplitude_px: float = 0.4,
    max_turn_per_frame: float = 0.25,
    phase_rad: np.ndarray | None = None,
) -> HilbertIAS:
    """IAS by phase demodulation of the wobbling outer-hexagon centre (eq. 15-17).

    The running mean (``mean_window`` samples, one value or one per sample,
    best a whole number of revolutions) is removed from the centre track; the remaining circular
    motion ``z = dx - i dy`` (image y points down, so counter-clockwise stays
    positive) is the analytic signal whose phase turns once per revolution.
    The instantaneous frequency uses the discrete form of eq. (17) with the
    real time steps.

    With ``phase_rad`` (the rotation angle, e.g. the tracked one or a first
    demodulation's phase) the mean is instead removed over exactly one
    revolution of it (:func:`revolution_mean`), which stays right while the
    speed changes; ``mean_window`` then only sets the low-speed validity.

    Returns
    -------
    HilbertIAS
        ``valid`` is False where the wobble is too small against the centre
        noise to demodulate (then the speed is not to be trusted).
    """
    t = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = t.size
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 8:
        return HilbertIAS(np.full(n, np.nan), np.zeros(n, bool), np.zeros(n), float("nan"))
    xi = np.interp(t, t[ok], x[ok])
    yi = np.interp(t, t[ok], y[ok])
    if phase_rad is None:
        dx = xi - moving_average(xi, mean_window)
        dy = yi - moving_average(yi, mean_window)
    else:
        dx = xi - revolution_mean(xi, phase_rad)
        dy = yi - revolution_mean(yi, phase_rad)
    z = dx - 1j * dy
    num = np.imag(np.conj(z[:-1]) * z[1:])
    den = np.real(np.conj(z[:-1]) * z[1:])
    f_pair = np.arctan2(num, den) / (TWO_PI * np.diff(t))
    # centre the pair estimates on the samples
    f = np.empty(n)
    f[1:-1] = 0.5 * (f_pair[:-1] + f_pair[1:])
    f[0], f[-1] = f_pair[0], f_pair[-1]
    amp_raw = np.sqrt(moving_average(np.abs(z) ** 2, 15))
    # centre noise from the radial scatter about the wobble circle: the radius
    # of a clean circular motion is smooth whatever the speed
    rad = np.abs(z)
    noise = float(np.median(np.abs(rad - moving_average(rad, 9))) / 0.6745)
    # |z|^2 carries the noise power of both coordinates: take it out
    amp = np.sqrt(np.maximum(amp_raw**2 - 2.0 * noise**2, 0.0))
    valid = ok & (amp >= max(min_amplitude_px, min_snr * noise))
    # below about 1.5 turns per running-mean window the mean removal eats the
    # wobble itself, and the phase is noise
    fs = 1.0 / float(np.median(np.diff(t)))
    valid &= np.abs(moving_average(f, 15)) >= 1.5 * fs / np.asarray(mean_window, dtype=np.float64)
    demodulable = valid.copy()
    # beyond a quarter turn per frame the hexagon's six-fold centre bias
    # (blur, rolling shutter) aliases onto the wobble's own frequency: still
    # good for telling 60 deg multiples apart, not for a speed to report
    valid &= np.abs(moving_average(f, 15)) <= max_turn_per_frame * fs
    return HilbertIAS(f, valid, amp, noise, demodulable, np.unwrap(np.angle(z)))
