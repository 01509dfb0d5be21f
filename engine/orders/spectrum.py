"""Order spectra of angle-domain signals: averaged spectrum, rpm-order map,
order tracks and the time-synchronous average.

Segments are a whole number of revolutions long, so every integer multiple
of 1 / revolutions_per_segment is an FFT bin; windows are scaled so a pure
order of amplitude A reads A / sqrt(2) (rms), A (peak) or A^2 / 2 (power) at
its peak, and averaging is over power (Welch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import windows as sig_windows

from engine.errors import InputError

__all__ = [
    "WINDOWS",
    "window",
    "enbw_bins",
    "segment_power",
    "scale_power",
    "averaged_order_spectrum",
    "rpm_order_map",
    "order_tracks",
    "time_synchronous_average",
    "SpectrumSegments",
]

WINDOWS = ("flattop", "hann", "rect")


def window(name: str, n: int) -> np.ndarray:
    """Periodic (DFT-even) window of length ``n``: flattop, hann or rect."""
    if name == "flattop":
        return sig_windows.flattop(n, sym=False)
    if name == "hann":
        return sig_windows.hann(n, sym=False)
    if name == "rect":
        return np.ones(n)
    raise InputError(f"window: unknown {name!r} ({', '.join(WINDOWS)})")


def enbw_bins(w: np.ndarray) -> float:
    """Equivalent noise bandwidth of window ``w``, in bins."""
    return float(w.size * np.sum(w**2) / np.sum(w) ** 2)


@dataclass
class SpectrumSegments:
    """Per-segment one-sided power spectra (amplitude^2 of a peak-scaled
    sinusoid / 2, i.e. rms^2), with each segment's mean speed."""

    power: np.ndarray  # (n_seg, n_bins)
    rev_per_s: np.ndarray  # (n_seg,)
    revs_per_segment: int
    enbw_bins: float


def segment_power(
    pieces: list[tuple[np.ndarray, np.ndarray]],
    samples_per_rev: int,
    revs_per_segment: int,
    *,
    overlap: float = 0.5,
    window_name: str = "flattop",
    max_bins: int | None = None,
) -> SpectrumSegments:
    """Windowed power spectra of whole-revolution segments.

    Parameters
    ----------
    pieces : list of (x, t_s)
        Angle-domain signals (samples_per_rev per rev) and the time of each
        sample; segments never straddle two pieces.
    samples_per_rev, revs_per_segment : int
        Segment length is their product.
    overlap : float
        Fraction of a segment shared with the next, in [0, 1); the hop is
        rounded to whole revolutions (>= 1).
    window_name : str
        flattop, hann or rect.
    max_bins : int, optional
        Keep only the first bins (orders up to the maximum order).

    Returns
    -------
    SpectrumSegments
        ``power[s, k]`` is the rms^2 of order k / revs_per_segment in
        segment s (a sinusoid of amplitude A gives A^2 / 2 at its bin).
    """
    seg = int(samples_per_rev * revs_per_segment)
    hop_rev = max(1, int(round(revs_per_segment * (1.0 - overlap))))
    hop = hop_rev * samples_per_rev
    w = window(window_name, seg)
    # |X_k| * 2 / sum(w) is the peak amplitude of a sinusoid at bin k
    scale = 2.0 / np.sum(w)
    powers, speeds = [], []
    for x, t in pieces:
        if x.size < seg:
            continue
        n_seg = 1 + (x.size - seg) // hop
        starts = np.arange(n_seg) * hop
        frames = np.lib.stride_tricks.sliding_window_view(x, seg)[starts]
        spec = np.fft.rfft(frames * w, axis=1)
        if max_bins is not None:
            spec = spec[:, :max_bins]
        p = (np.abs(spec) * scale) ** 2 / 2.0
        p[:, 0] /= 4.0  # DC: rms = value, no one-sided doubling
        if seg % 2 == 0 and p.shape[1] == seg // 2 + 1:
            p[:, -1] /= 4.0
        powers.append(p)
        # mean speed over a segment = revolutions / duration
        t_end = t[np.minimum(starts + seg, t.size - 1)]
        dur = t_end - t[starts]
        revs = (np.minimum(starts + seg, t.size - 1) - starts) / samples_per_rev
        speeds.append(revs / dur)
    if not powers:
        raise InputError(
            f"signal: shorter than one analysis segment ({revs_per_segment} revolutions); lower the resolution"
        )
    return SpectrumSegments(np.concatenate(powers), np.concatenate(speeds), int(revs_per_segment), enbw_bins(w))


def scale_power(power: np.ndarray, amplitude: str) -> np.ndarray:
    """Convert rms^2 to the requested amplitude kind: rms, peak or power."""
    if amplitude == "rms":
        return np.sqrt(power)
    if amplitude == "peak":
        return np.sqrt(2.0 * power)
    if amplitude == "power":
        return power
    raise InputError(f"amplitude: unknown {amplitude!r} (rms, peak, power)")


def averaged_order_spectrum(segs: SpectrumSegments, amplitude: str = "rms") -> tuple[np.ndarray, np.ndarray]:
    """Average (over power) of the segment spectra.

    Returns
    -------
    orders : ndarray, shape (k,)
    amplitude : ndarray, shape (k,)
    """
    p = segs.power.mean(axis=0)
    orders = np.arange(p.size) / segs.revs_per_segment
    return orders, scale_power(p, amplitude)


def rpm_order_map(
    segs: SpectrumSegments,
    *,
    n_bins: int = 40,
    amplitude: str = "rms",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """rpm-order map: segment spectra averaged within speed bins (like
    MATLAB ``rpmordermap``).

    Parameters
    ----------
    segs : SpectrumSegments
        Short-segment spectra (a few revolutions each).
    n_bins : int
        Number of equal-width speed bins between the lowest and the highest
        segment speed; empty bins are left out.

    Returns
    -------
    orders : ndarray, shape (k,)
    rev_per_s : ndarray, shape (b,)
        Mean speed of the segments in each non-empty bin.
    amplitude : ndarray, shape (k, b)
        Rows are orders, columns speeds (MATLAB's orientation).
    """
    v = segs.rev_per_s
    lo, hi = float(v.min()), float(v.max())
    if hi - lo <= 1e-9 * max(hi, 1.0):
        idx = np.zeros(v.size, dtype=int)
        n_bins = 1
    else:
        idx = np.minimum(((v - lo) / (hi - lo) * n_bins).astype(int), n_bins - 1)
    count = np.bincount(idx, minlength=n_bins)
    keep = np.flatnonzero(count)
    p_sum = np.zeros((n_bins, segs.power.shape[1]))
    np.add.at(p_sum, idx, segs.power)
    v_sum = np.bincount(idx, weights=v, minlength=n_bins)
    p = p_sum[keep] / count[keep, None]
    orders = np.arange(segs.power.shape[1]) / segs.revs_per_segment
    return orders, v_sum[keep] / count[keep], scale_power(p, amplitude).T


def order_tracks(
    orders: np.ndarray,
    amplitude_map: np.ndarray,
    track_orders,
    *,
    half_width_orders: float | None = None,
) -> np.ndarray:
    """Amplitude of chosen orders versus speed, from an rpm-order map.

    Each track takes the largest map value within ``half_width_orders`` of
    the order (default one bin), so a slightly off-bin order is not lost.

    Returns
    -------
    ndarray, shape (len(track_orders), b)
    """
    d_order = orders[1] - orders[0] if orders.size > 1 else 1.0
    hw = d_order if half_width_orders is None else float(half_width_orders)
    out = []
    for o in track_orders:
        sel = np.abs(orders - float(o)) <= hw + 1e-12
        if not sel.any():
            raise InputError(f"track order {o:g}: outside the analysed orders 0..{orders[-1]:g}")
        out.append(amplitude_map[sel].max(axis=0))
    return np.asarray(out)


def time_synchronous_average(x: np.ndarray, samples_per_rev: int, angle0_rev: float = 0.0) -> tuple[np.ndarray, int]:
    """Time-synchronous average over whole revolutions.

    Revolutions start at integer shaft angles (so averages of different
    recordings with the same speed source line up).

    Returns
    -------
    mean : ndarray, shape (samples_per_rev,)
        Average waveform over one revolution, sample k at angle k / spr.
    n_revs : int
        Revolutions averaged.
    """
    spr = int(samples_per_rev)
    j0 = int(round(angle0_rev * spr))
    skip = (-j0) % spr
    n_revs = (x.size - skip) // spr
    if n_revs < 1:
        raise InputError("signal: shorter than one revolution, no synchronous average")
    return x[skip : skip + n_revs * spr].reshape(n_revs, spr).mean(axis=0), int(n_revs)
