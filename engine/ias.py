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
    window: int = 15,
) -> ResolvedAngles:
    """Unwrap and compensate the logo-marked vertex angle over a whole track.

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
    window : int
        Frames in the running median of the logo-derived speed.

    Returns
    -------
    ResolvedAngles
        The hexagon gives every increment mod 60 deg; the multiple of 60 deg
        comes from a robust running median of the logo-derived speed (or, where
        the logo is lost, from extrapolating the resolved track), and the
        absolute sector from a majority vote of the confident logo readings.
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

    # logo-derived speed between consecutive confident frames (rad/s)
    dt_all = np.diff(t)
    dt_med = float(np.median(dt_all)) if dt_all.size else 1.0
    pair_speed = np.full(n, np.nan)  # speed of the pair (k-1, k), stored at k
    for k in range(1, n):
        if logo_ok[k] and logo_ok[k - 1] and (t[k] - t[k - 1]) < 1.6 * dt_med:
            pair_speed[k] = _wrap(raw[k] - raw[k - 1]) / (t[k] - t[k - 1])
    half = window // 2
    ref = np.full(n, np.nan)
    for k in range(n):
        seg = pair_speed[max(0, k - half) : k + half + 1]
        seg = seg[np.isfinite(seg)]
        if seg.size >= max(3, window // 3):
            ref[k] = np.median(seg)

    # chain the hexagon increments, choosing the 60 deg multiple per step
    angle[idx[0]] = th[idx[0]]
    for j in range(1, idx.size):
        k, p = idx[j], idx[j - 1]
        dt = t[k] - t[p]
        if np.isfinite(ref[k]):
            expected = ref[k] * dt
        else:
            # extrapolate the resolved track (constant acceleration)
            q = idx[max(0, j - 6) : j]
            if q.size >= 3:
                coef = np.polyfit(t[q] - t[p], angle[q], 2 if q.size >= 5 else 1)
                expected = np.polyval(coef, dt) - angle[p]
            elif q.size == 2:
                expected = (angle[q[1]] - angle[q[0]]) / (t[q[1]] - t[q[0]]) * dt
            else:
                expected = 0.0
        frac = _wrap(th[k] - th[p], SIXTY)
        m = np.round((expected - frac) / SIXTY)
        angle[k] = angle[p] + frac + m * SIXTY

    # absolute sector: majority vote of the confident logo readings
    if logo_ok.any():
        off = _wrap(raw[logo_ok] - angle[logo_ok])
        sectors = np.round(off / SIXTY).astype(int) % 6
        counts = np.bincount(sectors, minlength=6)
        best = int(np.argmax(counts))
        angle = angle + best * SIXTY
        # the resolved track must not start mid-turn: put the first angle in [-pi, pi)
        first = angle[idx[0]]
        angle = angle - TWO_PI * np.round(first / TWO_PI)
        # flag the frames whose logo disagreed
        for k in np.flatnonzero(logo_ok):
            d = _wrap(raw[k] - angle[k])
            s = int(np.round(d / SIXTY)) % 6
            if s == 3:
                flags[k].append("flip180")
            elif s != 0:
                flags[k].append("flip60")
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


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average with edge-shrunk windows."""
    x = np.asarray(x, dtype=np.float64)
    window = max(1, min(int(window), x.size))
    c = np.concatenate([[0.0], np.cumsum(x)])
    half = window // 2
    i = np.arange(x.size)
    lo = np.clip(i - half, 0, x.size)
    hi = np.clip(i + half + 1, 0, x.size)
    return (c[hi] - c[lo]) / (hi - lo)


@dataclass
class HilbertIAS:
    rev_per_s: np.ndarray
    valid: np.ndarray
    amplitude_px: np.ndarray
    noise_px: float


def ias_hilbert(
    t_s: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    mean_window: int = 51,
    min_snr: float = 4.0,
    min_amplitude_px: float = 0.4,
) -> HilbertIAS:
    """IAS by phase demodulation of the wobbling outer-hexagon centre (eq. 15-17).

    The running mean is removed from the centre track; the remaining circular
    motion ``z = dx - i dy`` (image y points down, so counter-clockwise stays
    positive) is the analytic signal whose phase turns once per revolution.
    The instantaneous frequency uses the discrete form of eq. (17) with the
    real time steps.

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
    dx = xi - moving_average(xi, mean_window)
    dy = yi - moving_average(yi, mean_window)
    z = dx - 1j * dy
    num = np.imag(np.conj(z[:-1]) * z[1:])
    den = np.real(np.conj(z[:-1]) * z[1:])
    f_pair = np.arctan2(num, den) / (TWO_PI * np.diff(t))
    # centre the pair estimates on the samples
    f = np.empty(n)
    f[1:-1] = 0.5 * (f_pair[:-1] + f_pair[1:])
    f[0], f[-1] = f_pair[0], f_pair[-1]
    amp = np.sqrt(moving_average(np.abs(z) ** 2, 15))
    # centre noise from the radial scatter about the wobble circle: the radius
    # of a clean circular motion is smooth whatever the speed
    rad = np.abs(z)
    noise = float(np.median(np.abs(rad - moving_average(rad, 9))) / 0.6745)
    valid = ok & (amp >= max(min_amplitude_px, min_snr * noise))
    # below about 1.5 turns per running-mean window the mean removal eats the
    # wobble itself, and the phase is noise
    fs = 1.0 / float(np.median(np.diff(t)))
    valid &= np.abs(moving_average(f, 15)) >= 1.5 * fs / mean_window
    return HilbertIAS(f, valid, amp, noise)
