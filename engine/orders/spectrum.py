"""Order spectra of angle-domain signals: averaged spectrum, rpm-order map,
order tracks and the time-synchronous average.

Segments are a whole number of revolutions long, so every integer multiple
of 1 / revolutions_per_segment is an FFT bin; windows are scaled by their
coherent gain (``2 / sum(w)``), so a pure order of amplitude A reads
A / sqrt(2) (rms), A (peak) or A^2 / 2 (power) at its bin, for any window
(flattop, hann, rect or any :func:`scipy.signal.get_window` name, e.g.
``kaiser:8.6``); amplitudes are averaged over power (Welch).

Phase: each segment's complex spectrum is referred to shaft angle 0 (the
speed source's zero: see :class:`engine.orders.speed.ShaftAngle`) by removing
the angle at which the segment starts, ``exp(-2j pi o theta_start)``. The
segments are then averaged as complex values (a coherent, synchronous
average): an order locked to the shaft keeps its phase from segment to
segment and survives the average, content that is not locked to the shaft
(noise, a fixed-frequency line sweeping through the orders) averages away.
For ``x = A cos(2 pi o theta + phi)`` (theta in revolutions, o on a bin) the
coherent average is ``A exp(1j phi)``: ``phase_deg`` is phi in degrees
(cosine phase), wrapped to (-180, 180]. The phase is only stated where the
bin stands clear of the spectrum's floor and the segments agree on it
(:func:`phase_defined`); elsewhere it is NaN (None in the JSON).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal as sig

from engine.errors import BadParameter, InputError

__all__ = [
    "WINDOWS",
    "parse_window",
    "window_name",
    "window",
    "enbw_bins",
    "main_lobe_half_width_bins",
    "segment_power",
    "scale_power",
    "averaged_order_spectrum",
    "coherent_order_spectrum",
    "phase_deg",
    "phase_defined",
    "order_peaks",
    "rpm_order_map",
    "speed_binned_power",
    "time_segment_power",
    "fixed_frequency_lines",
    "CHUNK_SAMPLES",
    "step_bin_count",
    "MAX_SPEED_BINS",
    "MAX_TIME_WINDOWS",
    "speed_bin_peaks",
    "line_tolerance_bins",
    "line_apart_hz",
    "AVERAGES",
    "track_bins",
    "order_tracks",
    "order_track_phases",
    "order_tracks_vs_time",
    "time_synchronous_average",
    "SpectrumSegments",
    "PHASE_MIN_SNR_DB",
    "PHASE_MIN_COHERENCE",
]

#: Windows named in the help; any :func:`scipy.signal.get_window` name works too.
WINDOWS = ("flattop", "hann", "rect")
#: A bin's phase is stated when its power is this far above the spectrum's floor, dB: the lower
#: quartile of its bins (DC left out), so the floor is the noise even when a quarter ... three
#: quarters of the bins are orders and their main lobes ...
PHASE_MIN_SNR_DB = 20.0
#: ... and the averaged segments agree: |mean z| / rms |z| at least this (1 for a locked order,
#: about 1 / sqrt(segments) for noise).
PHASE_MIN_COHERENCE = 0.5
#: Segments transformed at once (bounds the transient arrays of :func:`segment_power`), in samples.
CHUNK_SAMPLES = 1 << 22

_EXAMPLES = "e.g. flattop, hann, rect, blackmanharris, kaiser:8.6, chebwin:100, tukey:0.25"


def parse_window(spec: str) -> str | tuple:
    """A window name as :func:`scipy.signal.get_window` takes it.

    Parameters
    ----------
    spec : str
        A get_window name, its parameters after colons: ``"hann"``,
        ``"kaiser:8.6"`` (beta), ``"chebwin:100"`` (sidelobe attenuation, dB),
        ``"tukey:0.25"``. Case and blanks are ignored.

    Returns
    -------
    str or tuple
        ``"hann"`` or ``("kaiser", 8.6)``.

    Raises
    ------
    BadParameter
        ``param="window"``: not a window get_window knows, a parameter
        missing or not a number.
    """
    text = "".join(str(spec).split()).lower()
    name, *args = text.split(":")
    try:
        values = tuple(float(a) for a in args)
    except ValueError:
        raise BadParameter(f"window: {spec!r}: the parameters after the name must be numbers ({_EXAMPLES})",
                           param="window") from None
    parsed = (name, *values) if values else name
    _window_or_error(parsed, 16, spec)
    return parsed


def window_name(spec: str) -> str:
    """The canonical spelling of a window (``"Kaiser: 8.60"`` -> ``"kaiser:8.6"``); checks it."""
    parsed = parse_window(spec)
    if isinstance(parsed, str):
        return parsed
    return ":".join([parsed[0], *(format(v, "g") for v in parsed[1:])])


def _window_or_error(parsed, n: int, spec) -> np.ndarray:
    try:
        w = np.asarray(sig.get_window(parsed, n, fftbins=True), dtype=float)
    except (ValueError, TypeError) as exc:
        reason = str(exc)
        if "must have parameters" in reason:
            reason = f"{parsed} needs a parameter: write {parsed}:VALUE"
        elif "Invalid window name" in reason or "Unknown window" in reason:
            reason = "not a scipy.signal.get_window window"
        elif isinstance(exc, TypeError):
            reason = "wrong number of parameters"
        raise BadParameter(f"window: {spec!r}: {reason} ({_EXAMPLES})", param="window") from None
    if w.shape != (n,) or not np.all(np.isfinite(w)) or not np.sum(w) > 0:
        raise BadParameter(f"window: {spec!r}: its samples do not sum to a positive number, no amplitude "
                           f"scale ({_EXAMPLES})", param="window")
    return w


def window(name: str, n: int) -> np.ndarray:
    """Periodic (DFT-even) window of length ``n``.

    Parameters
    ----------
    name : str
        Any :func:`parse_window` spelling: flattop, hann, rect (boxcar),
        ``kaiser:8.6``, ``chebwin:100``, ...
    n : int
        Length, samples.

    Returns
    -------
    ndarray, shape (n,)
    """
    return _window_or_error(parse_window(name), int(n), name)


def enbw_bins(w: np.ndarray) -> float:
    """Equivalent noise bandwidth of window ``w``, in bins."""
    return float(w.size * np.sum(w**2) / np.sum(w) ** 2)


def main_lobe_half_width_bins(name: str, *, n: int = 512, pad: int = 32) -> float:
    """Half-width of a window's main lobe (peak to first null), bins.

    Found on the window's transform (``n`` samples, zero-padded ``pad``
    times): the first local minimum of its magnitude; a window without nulls
    (gaussian, say) ends its main lobe where it falls 60 dB. Flattop gives 5,
    hann 2, rect 1, kaiser:8.6 about 2.9.
    """
    w = window(name, n)
    mag = np.abs(np.fft.rfft(w, n * pad))
    mag /= mag[0]
    dips = np.flatnonzero((mag[1:-1] <= mag[:-2]) & (mag[1:-1] < mag[2:])) + 1
    if dips.size:
        return float(dips[0] / pad)
    low = np.flatnonzero(mag < 1e-3)
    return float(low[0] / pad) if low.size else float(n / 2)


@dataclass
class SpectrumSegments:
    """Per-segment one-sided spectra of whole-revolution segments.

    Attributes
    ----------
    power : ndarray, shape (n_seg, n_bins)
        rms^2 of order k / revs_per_segment in segment s (a sinusoid of
        amplitude A gives A^2 / 2 at its bin).
    rev_per_s : ndarray, shape (n_seg,)
        Mean speed of each segment (revolutions / duration), rev/s.
    revs_per_segment : int
    enbw_bins : float
        Equivalent noise bandwidth of the window, bins.
    t_s : ndarray, shape (n_seg,)
        Time of each segment's middle sample (its middle in angle, where the
        window weighs most), s (signal clock).
    rev_per_s_mid : ndarray, shape (n_seg,)
        Speed at ``t_s`` (over the half revolution around it), rev/s.
    coherent : ndarray, shape (n_bins,), complex
        Mean over segments of the complex peak amplitude referred to shaft
        angle 0: ``A exp(1j phi)`` for ``A cos(2 pi o theta + phi)`` on bin o
        (DC: the mean value). ``power`` is ``|z|^2 / 2`` of the same z.
    floor_power : ndarray, shape (n_seg,)
        Each segment's floor for :func:`phase_defined` (rms^2); only when
        ``keep_bins`` were asked for (None otherwise).
    keep_bins : ndarray of int, shape (n_keep,)
        Bins whose per-segment complex amplitudes are kept in ``spectra``.
    spectra : ndarray, shape (n_seg, n_keep), complex
        Per-segment complex peak amplitudes (as ``coherent``) at ``keep_bins``.
    """

    power: np.ndarray
    rev_per_s: np.ndarray
    revs_per_segment: int
    enbw_bins: float
    t_s: np.ndarray | None = None
    rev_per_s_mid: np.ndarray | None = None
    coherent: np.ndarray | None = None
    floor_power: np.ndarray | None = None
    keep_bins: np.ndarray | None = None
    spectra: np.ndarray | None = None

    @property
    def orders(self) -> np.ndarray:
        """Order of each bin, shape (n_bins,)."""
        return np.arange(self.power.shape[1]) / self.revs_per_segment


def _floor_power(power: np.ndarray) -> np.ndarray:
    """The floor of each row of ``power`` (rms^2) below which a bin's phase is not stated:
    PHASE_MIN_SNR_DB above the lower quartile of its bins (DC left out: an offset is no floor).
    White noise rarely reaches it (a bin's power is exponentially distributed: 100 x its lower
    quartile is 29 x its mean, exceeded with probability 3e-13)."""
    body = power[..., 1:] if power.shape[-1] > 1 else power
    return 10.0 ** (PHASE_MIN_SNR_DB / 10.0) * np.quantile(body, 0.25, axis=-1)


def _amplitude_scale(w: np.ndarray, n_bins: int) -> np.ndarray:
    """Factor from ``|rfft(x * w)|`` to the peak amplitude of a sinusoid at each of the first
    ``n_bins`` bins: ``2 / sum(w)`` for any window (its coherent gain); DC and Nyquist have no
    negative-frequency twin, so half that."""
    seg = w.size
    scale = np.full(n_bins, 2.0 / np.sum(w))
    scale[0] /= 2.0
    if seg % 2 == 0 and n_bins == seg // 2 + 1:
        scale[-1] /= 2.0
    return scale


def segment_power(
    pieces: list[tuple],
    samples_per_rev: int,
    revs_per_segment: int,
    *,
    overlap: float = 0.5,
    window_name: str = "flattop",
    max_bins: int | None = None,
    keep_bins=None,
) -> SpectrumSegments:
    """Windowed spectra of whole-revolution segments, power and phase.

    Parameters
    ----------
    pieces : list of (x, t_s) or (x, t_s, angle0_rev)
        Angle-domain signals (samples_per_rev per rev), the time of each
        sample (s) and the shaft angle of sample 0 (rev, a multiple of
        1 / samples_per_rev as :class:`~engine.orders.resample.AngleSignal`
        has it; 0 when left out). Segments never straddle two pieces.
    samples_per_rev, revs_per_segment : int
        Segment length is their product.
    overlap : float
        Fraction of a segment shared with the next, in [0, 1); the hop is
        rounded to whole revolutions (>= 1).
    window_name : str
        Any :func:`window` name (flattop, hann, rect, kaiser:8.6, ...).
    max_bins : int, optional
        Keep only the first bins (orders up to the maximum order).
    keep_bins : array_like of int, optional
        Bins whose per-segment complex amplitudes to keep (order tracks).

    Returns
    -------
    SpectrumSegments
    """
    spr = int(samples_per_rev)
    seg = int(spr * revs_per_segment)
    hop_rev = max(1, int(round(revs_per_segment * (1.0 - overlap))))
    hop = hop_rev * spr
    w = window(window_name, seg)
    n_bins = seg // 2 + 1 if max_bins is None else min(int(max_bins), seg // 2 + 1)
    k = np.arange(n_bins)
    scale = _amplitude_scale(w, n_bins)
    keep = np.unique(np.asarray([] if keep_bins is None else keep_bins, dtype=int))  # sorted: searched later
    if keep.size and (keep[0] < 0 or keep[-1] >= n_bins):
        raise ValueError(f"keep_bins: outside the {n_bins} bins")
    rows = max(1, CHUNK_SAMPLES // seg)
    # exp(-2j pi m / seg) for every turn m: a table look-up is cheaper than a complex exp per value
    turns = np.exp(-2j * np.pi * np.arange(seg) / seg)
    powers, speeds, times, speeds_mid, floors, kept = [], [], [], [], [], []
    h = max(1, spr // 4)  # the speed at a segment's middle: over +-1/4 revolution
    z_sum = np.zeros(n_bins, dtype=complex)
    for piece in pieces:
        x, t = piece[0], piece[1]
        j0 = int(round(float(piece[2]) * spr)) if len(piece) > 2 else 0
        if x.size < seg:
            continue
        n_seg = 1 + (x.size - seg) // hop
        starts = np.arange(n_seg) * hop
        frames = np.lib.stride_tricks.sliding_window_view(x, seg)
        for c in range(0, n_seg, rows):
            st = starts[c : c + rows]
            z = np.fft.rfft(frames[st] * w, axis=1)[:, :n_bins]
            # refer each segment to shaft angle 0: order k / R at the segment's first angle
            # (j0 + start) / spr rev turned 2 pi k (j0 + start) / seg; in integers mod seg, exact
            # however long the record
            z *= turns[(k[None, :] * ((j0 + st[:, None]) % seg)) % seg]
            z *= scale
            p = 0.5 * (z.real**2 + z.imag**2)
            z_sum += z.sum(axis=0)
            powers.append(p)
            if keep.size:  # what the tracks need segment by segment
                floors.append(_floor_power(p))
                kept.append(z[:, keep])
        # mean speed over a segment = revolutions / duration
        end = np.minimum(starts + seg, t.size - 1)
        speeds.append((end - starts) / spr / (t[end] - t[starts]))
        mid = starts + seg // 2  # < x.size: a segment fits
        times.append(t[mid])
        lo, hi = np.maximum(mid - h, 0), np.minimum(mid + h, t.size - 1)
        speeds_mid.append((hi - lo) / spr / (t[hi] - t[lo]))
    if not powers:
        raise InputError(
            f"signal: shorter than one analysis segment ({revs_per_segment} revolutions); lower the resolution"
        )
    power = np.concatenate(powers)
    return SpectrumSegments(
        power, np.concatenate(speeds), int(revs_per_segment), enbw_bins(w),
        t_s=np.concatenate(times), rev_per_s_mid=np.concatenate(speeds_mid), coherent=z_sum / power.shape[0],
        floor_power=np.concatenate(floors) if keep.size else None,
        keep_bins=keep, spectra=np.concatenate(kept) if keep.size else np.empty((power.shape[0], 0), complex),
    )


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
    return segs.orders, scale_power(p, amplitude)


def phase_deg(z) -> np.ndarray:
    """Cosine phase of complex amplitudes ``z``, degrees, wrapped to (-180, 180]."""
    deg = np.degrees(np.angle(np.asarray(z)))
    return -((180.0 - deg) % 360.0 - 180.0)  # np.angle gives -180 for a negative real with -0j


def phase_defined(power, floor_power, coherence=None) -> np.ndarray:
    """Where a phase means something: the bin's power (rms^2) is at or above its floor and, when
    segments were averaged, their coherence (|mean z| / rms |z|, 0..1) is at least
    PHASE_MIN_COHERENCE. Shapes broadcast; returns a bool array."""
    ok = np.asarray(power) >= np.asarray(floor_power)
    if coherence is not None:
        ok &= np.asarray(coherence) >= PHASE_MIN_COHERENCE
    return ok & (np.asarray(power) > 0)


def _coherence(z: np.ndarray, power: np.ndarray) -> np.ndarray:
    """|mean z| / rms |z| from the mean complex amplitude and the mean power (|z|^2 / 2)."""
    rms_abs = np.sqrt(2.0 * power)
    return np.divide(np.abs(z), rms_abs, out=np.zeros(np.shape(power)), where=rms_abs > 0)


def coherent_order_spectrum(segs: SpectrumSegments) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Phase of the coherent (complex) average of the segment spectra.

    Returns
    -------
    orders : ndarray, shape (k,)
    phase_deg : ndarray, shape (k,)
        Cosine phase relative to shaft angle 0, degrees in (-180, 180];
        NaN where :func:`phase_defined` says it means nothing.
    coherence : ndarray, shape (k,)
        |mean z| / rms |z| over the segments, 0..1 (1: the same phase in
        every segment).
    """
    p = segs.power.mean(axis=0)
    coh = _coherence(segs.coherent, p)
    ok = phase_defined(p, _floor_power(p), coh if segs.power.shape[0] > 1 else None)
    return segs.orders, np.where(ok, phase_deg(segs.coherent), np.nan), coh


def order_peaks(orders, amplitude, n: int = 3, *, lobe_half_width_bins: float = 1.0) -> np.ndarray:
    """Indices of the ``n`` largest peaks of a spectrum, for a list of "top orders".

    A peak is a local maximum (not DC, order 0) that is not within one
    main-lobe width (``2 x lobe_half_width_bins``) of a larger peak, so a
    window's shoulder lobes beside an order, and the first side lobes of
    rect or hann, are not listed as orders of their own. DC counts as a
    larger peak (never listed) with the larger of its bin and the next:
    an offset's lobe, whose one-sided first bin reads more than the DC bin
    itself, is not an order either, while an order of the shaft close to
    DC (order 1 at a coarse resolution) still is.

    Parameters
    ----------
    orders, amplitude : array_like, shape (k,)
        Equally spaced orders (bins) and their amplitudes.
    lobe_half_width_bins : float
        The window's :func:`main_lobe_half_width_bins`.

    Returns
    -------
    ndarray of int, shape (<= n,)
        Largest first.
    """
    o = np.asarray(orders, dtype=float)
    a = np.asarray(amplitude, dtype=float)
    if a.size < 2:
        return np.empty(0, dtype=int)
    left = np.r_[-np.inf, a[:-1]]
    right = np.r_[a[1:], -np.inf]
    cand = np.flatnonzero((a > left) & (a >= right) & (o > 0) & (a > 0))
    d_order = o[1] - o[0]
    half = float(lobe_half_width_bins) * d_order
    sep = 2.0 * half * (1 - 1e-9)
    # (order, amplitude) of the larger peaks seen so far; DC's main lobe first
    # (an offset's one-sided lobe can peak at the first bin, never further: its flank beyond is no
    # local maximum; a real order inside DC's main lobe rises above it and is listed)
    blockers = [(0.0, float(a[o <= d_order * (1 + 1e-9)].max()))] if o[0] == 0 else []
    picked: list[int] = []
    for k in cand[np.argsort(a[cand], kind="stable")[::-1]]:
        if all(abs(o[k] - ob) > sep or ab < a[k] for ob, ab in blockers):
            picked.append(int(k))
            blockers.append((float(o[k]), float(a[k])))
            if len(picked) == n:
                break
    return np.asarray(picked, dtype=int)


#: How the segments within one speed bin or time window combine: the mean of their power (rms
#: averaging, Welch) or the largest (peak hold).
AVERAGES = ("rms", "peak-hold")


#: Most speed bins a map_rpm_step may make over the analysed speeds (as many as map_bins allows).
MAX_SPEED_BINS = 2000
#: Most time windows a track_time_step_s may make over the analysed time.
MAX_TIME_WINDOWS = 1_000_000


def step_bin_count(lo: float, hi: float, step: float, *, origin: float | None = None) -> float:
    """How many windows ``step`` wide cover ``lo..hi``: on multiples of the step (``origin``
    None, the speed bins), or from ``origin`` (the time windows). A float: inf for a step too
    small to count with."""
    lo, hi, step = float(lo), float(hi), float(step)
    if not (step > 0 and np.isfinite(step)):
        return float("inf")
    o = 0.0 if origin is None else float(origin)
    n = np.floor((hi - o) / step + 1e-9) - np.floor((lo - o) / step + 1e-9) + 1
    return float(n) if np.isfinite(n) else float("inf")


def _speed_bins(rev_per_s: np.ndarray, n_bins: int, step_rev_per_s: float | None = None) -> tuple[np.ndarray, int]:
    """Speed-bin index of each segment and the number of bins.

    Without ``step_rev_per_s``: ``n_bins`` equal-width bins between the lowest and the highest
    segment speed (one bin when the speed is constant). With it: bins ``step_rev_per_s`` wide
    on multiples of the step (an rpm window, so that two records' bins line up); only the
    occupied ones are numbered (in speed order), so a fine step costs no more than one bin per
    segment.
    """
    v = np.asarray(rev_per_s, dtype=float)
    if step_rev_per_s is not None:
        _, idx = np.unique(np.floor(v / float(step_rev_per_s) + 1e-9), return_inverse=True)
        idx = idx.reshape(-1)
        return idx.astype(int), int(idx.max() + 1) if idx.size else 0
    lo, hi = float(v.min()), float(v.max())
    if hi - lo <= 1e-9 * max(hi, 1.0):
        return np.zeros(v.size, dtype=int), 1
    return np.minimum(((v - lo) / (hi - lo) * n_bins).astype(int), n_bins - 1), int(n_bins)


def _time_windows(t_s: np.ndarray, step_s: float | None) -> tuple[np.ndarray, int]:
    """Window index of each segment (by its middle time): windows ``step_s`` long from the first
    segment's time, only the occupied ones numbered (in time order); without a step every
    segment is its own window."""
    t = np.asarray(t_s, dtype=float)
    if step_s is None:
        return np.arange(t.size), int(t.size)
    _, idx = np.unique(np.floor((t - t.min()) / float(step_s) + 1e-9), return_inverse=True)
    idx = idx.reshape(-1)
    return idx.astype(int), int(idx.max() + 1) if idx.size else 0


def _bin_means(values: np.ndarray, idx: np.ndarray, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of the rows of ``values`` (n_seg, ...) in each non-empty bin -> (means (b, ...), kept bins)."""
    count = np.bincount(idx, minlength=n_bins)
    keep = np.flatnonzero(count)
    total = np.zeros((n_bins,) + values.shape[1:], dtype=values.dtype)
    np.add.at(total, idx, values)
    return total[keep] / count[keep].reshape((-1,) + (1,) * (values.ndim - 1)), keep


def _bin_max(values: np.ndarray, idx: np.ndarray, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Largest of the rows of ``values`` (n_seg, ...) in each non-empty bin (peak hold) -> (max (b, ...), kept)."""
    keep = np.flatnonzero(np.bincount(idx, minlength=n_bins))
    top = np.full((n_bins,) + values.shape[1:], -np.inf)
    np.maximum.at(top, idx, values)
    return top[keep], keep


def _check_average(average: str) -> None:
    if average not in AVERAGES:
        raise InputError(f"average: unknown {average!r} (rms, peak-hold)")


def speed_binned_power(
    power: np.ndarray, rev_per_s: np.ndarray, *, n_bins: int = 40, average: str = "rms",
    step_rev_per_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Segment power spectra combined within speed bins (the rpm-order and rpm-frequency maps).

    Parameters
    ----------
    power : ndarray, shape (n_seg, k)
        rms^2 per segment and bin.
    rev_per_s : ndarray, shape (n_seg,)
        Speed of each segment, rev/s.
    n_bins, step_rev_per_s
        :func:`_speed_bins`: equal-width bins, or bins ``step_rev_per_s`` wide.
    average : {"rms", "peak-hold"}
        Mean power of the segments in a bin, or their largest (per spectral bin).

    Returns
    -------
    rev_per_s : ndarray, shape (b,)
        Mean speed of the segments in each non-empty bin.
    power : ndarray, shape (b, k)
    """
    _check_average(average)
    idx, nb = _speed_bins(rev_per_s, n_bins, step_rev_per_s)
    p, _ = (_bin_means if average == "rms" else _bin_max)(power, idx, nb)
    v, _ = _bin_means(np.asarray(rev_per_s, dtype=float), idx, nb)
    return v, p


def rpm_order_map(
    segs: SpectrumSegments,
    *,
    n_bins: int = 40,
    amplitude: str = "rms",
    average: str = "rms",
    step_rev_per_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """rpm-order map: segment spectra combined within speed bins (like MATLAB ``rpmordermap``).

    Parameters
    ----------
    segs : SpectrumSegments
        Short-segment spectra (a few revolutions each).
    n_bins, average, step_rev_per_s
        As :func:`speed_binned_power`; empty bins are left out.

    Returns
    -------
    orders : ndarray, shape (k,)
    rev_per_s : ndarray, shape (b,)
        Mean speed of the segments in each non-empty bin.
    amplitude : ndarray, shape (k, b)
        Rows are orders, columns speeds (MATLAB's orientation).
    """
    v, p = speed_binned_power(segs.power, segs.rev_per_s, n_bins=n_bins, average=average,
                              step_rev_per_s=step_rev_per_s)
    return segs.orders, v, scale_power(p, amplitude).T


def time_segment_power(
    x: np.ndarray, fs_hz: float, n_fft: int, starts, *, window_name: str = "flattop", max_bins: int | None = None
) -> np.ndarray:
    """Windowed power spectra of time segments (for the rpm-frequency map).

    Parameters
    ----------
    x : ndarray, shape (n,)
    fs_hz : float
        Sample rate, Hz; bin k is ``k fs_hz / n_fft`` Hz.
    n_fft : int
        Segment length, samples.
    starts : array_like of int
        First sample of each segment (each segment inside ``x``).
    window_name : str
        Any :func:`window` name; scaled by its coherent gain, as :func:`segment_power`.
    max_bins : int, optional
        Keep only the first bins.

    Returns
    -------
    ndarray, shape (len(starts), k)
        rms^2 per segment and bin (a sinusoid of amplitude A on a bin reads A^2 / 2).
    """
    seg = int(n_fft)
    w = window(window_name, seg)
    n_bins = seg // 2 + 1 if max_bins is None else min(int(max_bins), seg // 2 + 1)
    scale = _amplitude_scale(w, n_bins)
    starts = np.asarray(starts, dtype=int)
    frames = np.lib.stride_tricks.sliding_window_view(np.asarray(x, dtype=float), seg)
    rows = max(1, CHUNK_SAMPLES // seg)
    out = np.empty((starts.size, n_bins))
    for c in range(0, starts.size, rows):
        z = np.fft.rfft(frames[starts[c : c + rows]] * w, axis=1)[:, :n_bins] * scale
        out[c : c + rows] = 0.5 * (z.real**2 + z.imag**2)
    return out


#: A fixed-frequency ridge is stated as found when its profile over the speed bins (the lower
#: quartile) stands this far above its surroundings, dB (:func:`fixed_frequency_lines`).
FIXED_LINE_MIN_DB = 10.0
#: The quantile over speed bins that makes the ridge profile (module docstring of fixed_frequency_lines).
RIDGE_QUANTILE = 0.25
#: A ridge's prominence is measured within this many main-lobe widths either side.
RIDGE_WINDOW_LOBES = 8
#: ... and listed without being stated from this prominence, dB.
FIXED_LINE_AUTO_MIN_DB = 20.0
#: Fixed lines found without being stated: at most this many.
FIXED_LINES_AUTO = 5
#: A ridge is a fixed line only when, in at least this fraction of the speed bins, the spectrum's
#: nearest peak lies within :func:`line_tolerance_bins` of the ridge's frequency (and in more of
#: them than an order's path f = o x speed explains): an order's own spill also makes a ridge on
#: the quartile when the speed varies little, but its peak moves with the speed.
LINE_MIN_FRACTION = 0.5


def line_tolerance_bins(lobe_half_width_bins: float) -> float:
    """How far (bins) a speed bin's peak may lie from a fixed line's frequency and still be it:
    half the window's main-lobe half-width, at least one bin (a peak's centroid is read to a
    fraction of a bin; a noise-driven resonance's wanders by about one)."""
    return max(1.0, 0.5 * float(lobe_half_width_bins))


def line_apart_hz(df_hz: float, lobe_half_width_bins: float, v_lo: float, v_hi: float) -> float:
    """Lowest frequency at which an order moves far enough over the speeds ``v_lo..v_hi`` to be
    told from a fixed line by where its peak is in each speed bin: four line tolerances
    (:func:`line_tolerance_bins`; at least one main-lobe width, ``2 x lobe_half_width_bins``
    bins) between the lowest and the highest speed. Below it an order at that frequency stays
    within a tolerance of it in half the speed bins, as a fixed line would (inf at one speed)."""
    if not v_hi > v_lo:
        return float("inf")
    return float(4.0 * line_tolerance_bins(lobe_half_width_bins) * df_hz * v_hi / (v_hi - v_lo))


def fixed_frequency_lines(
    freq_hz: np.ndarray, power_map: np.ndarray, stated_hz=(), *, lobe_half_width_bins: float = 1.0,
    min_db: float = FIXED_LINE_MIN_DB, auto_min_db: float = FIXED_LINE_AUTO_MIN_DB,
    max_auto: int = FIXED_LINES_AUTO, min_auto_hz: float = 0.0, rev_per_s=None,
) -> list[dict]:
    """Fixed-frequency ridges (resonances, electrical lines) of an rpm-frequency map.

    An order moves through the frequencies as the speed changes, so at one frequency it fills
    only the few speed bins where it passes; a fixed line fills them all. The lower quartile
    over the speed bins at each frequency keeps the fixed lines and leaves the orders out; its
    peaks that stand ``min_db`` above their surroundings (the higher of the lowest points on
    either side within RIDGE_WINDOW_LOBES main-lobe widths) are the ridges. A ridge's frequency is the power-weighted centroid of its peak's
    contiguous bins within 3 dB of the peak: the centre of the window's main lobe around a
    line, or of a resonance's peak, to a fraction of a bin.

    The quartile alone cannot tell a line from an order whose speed varies little: the order
    then stays within a few bins of one frequency, and its main lobe and spill fill every speed
    bin there. So a ridge is a line only where it stays put: in each speed bin the spectrum's
    peak nearest the ridge (a local maximum over the main lobe, its centroid) is found, and in at
    least LINE_MIN_FRACTION of the speed bins it must lie within :func:`line_tolerance_bins` of
    the ridge's frequency, and (given ``rev_per_s``) in more of them than along the best order's
    path ``f = o x rev_per_s`` (an order's peak moves in proportion to the speed). Where the
    orders move too little for that (``min_auto_hz``, :func:`line_apart_hz`) nothing is listed
    unasked.

    Parameters
    ----------
    freq_hz : ndarray, shape (k,)
        Equally spaced bin frequencies, Hz (bin 0 at 0 Hz).
    power_map : ndarray, shape (b, k)
        rms^2 per speed bin and frequency bin.
    stated_hz : sequence of float
        Lines the user states (a plate mode at 46 Hz): each one's ridge is looked for within
        ``max(3 bins, 5 %)`` of it.
    lobe_half_width_bins : float
        The window's main lobe (:func:`main_lobe_half_width_bins`): peaks closer than its width
        to a larger one are its shoulders, not lines.
    min_auto_hz : float
        No line is listed unasked below this frequency (where the orders move too little over the
        speeds to be told from a fixed line, :func:`line_apart_hz`); a stated line there is
        taken as found without the test of its peak's movement.
    rev_per_s : array_like, shape (b,), optional
        Speed of each speed bin, rev/s: a ridge whose peaks follow an order's path better than a
        constant frequency is no line.
    min_db, auto_min_db : float
        Prominence from which a stated line is found, and from which one is listed unasked
        (higher: where low orders crowd behind a wide window, the quartile can make a plateau
        with bumps of 10 to 15 dB).

    Returns
    -------
    list of dict
        The stated lines first (in the given order), then up to ``max_auto`` others, largest
        first: ``stated_hz`` (None for one found unasked), ``freq_hz`` (the ridge's bin, None
        when no ridge stands ``min_db`` clear near a stated frequency), ``prominence_db`` (at
        ``freq_hz``, or the best near the stated one), ``bin`` (index into ``freq_hz``, None as
        ``freq_hz``), ``moves_with_speed`` (True: the ridge near a stated line is an order's, its
        peak moving with the speed; it is then not found).
    """
    f = np.asarray(freq_hz, dtype=float)
    p = np.asarray(power_map, dtype=float)
    df = f[1] - f[0] if f.size > 1 else 1.0
    # the lower quartile over the speed bins: an order passing through a frequency may fill up to
    # three quarters of them and still leave it out, while a fixed line fills every one
    ridge = np.quantile(p, RIDGE_QUANTILE, axis=0)
    left = np.r_[-np.inf, ridge[:-1]]
    right = np.r_[ridge[1:], -np.inf]
    is_peak = (ridge > left) & (ridge >= right)
    # prominence: how far a peak of the profile (dB) rises above the higher of the lowest points on
    # either side within RIDGE_WINDOW_LOBES main lobes, so the slow slope of a broadband level (a
    # resonance's skirt, the orders' leakage) is no line
    log_r = 10.0 * np.log10(np.maximum(ridge, 1e-300))
    prom = np.zeros(f.size)
    peaks = np.flatnonzero(is_peak & (f > 0))
    if peaks.size:
        import warnings

        from scipy.signal import peak_prominences

        wlen = max(11, int(np.ceil(2 * RIDGE_WINDOW_LOBES * lobe_half_width_bins)) | 1)
        with warnings.catch_warnings():  # a flat top's second bin has prominence 0: so be it
            warnings.simplefilter("ignore")
            prom[peaks] = peak_prominences(log_r, peaks, wlen=wlen)[0]
    lines: list[dict] = []
    for fs in stated_hz:
        fs = float(fs)
        near = np.flatnonzero((np.abs(f - fs) <= max(3 * df, 0.05 * fs)) & (f > 0))
        if not near.size:
            lines.append({"stated_hz": fs, "freq_hz": None, "prominence_db": None, "bin": None})
            continue
        cand = near[is_peak[near]]
        k = int(cand[np.argmax(ridge[cand])]) if cand.size else None
        found = k is not None and prom[k] >= min_db
        moves = False
        if found and f[k] >= min_auto_hz:
            moves = not _stays_put(f, p, _centroid(f, ridge, k), lobe_half_width_bins, rev_per_s)
            found = not moves
        lines.append({"stated_hz": fs, "freq_hz": _centroid(f, ridge, k) if found else None,
                      "prominence_db": None if k is None else float(prom[k]), "bin": k if found else None,
                      "moves_with_speed": moves})
    taken = [ln["bin"] for ln in lines if ln["bin"] is not None]
    sep = 2.0 * lobe_half_width_bins
    for k in order_peaks(f, ridge, max_auto + len(taken), lobe_half_width_bins=lobe_half_width_bins):
        if len([ln for ln in lines if ln["stated_hz"] is None]) >= max_auto:
            break
        if prom[k] < auto_min_db or f[k] < min_auto_hz or any(abs(int(k) - j) <= sep for j in taken):
            continue
        fc = _centroid(f, ridge, int(k))
        if not _stays_put(f, p, fc, lobe_half_width_bins, rev_per_s):
            continue  # an order's ridge: its peak moves with the speed
        lines.append({"stated_hz": None, "freq_hz": fc, "prominence_db": float(prom[k]), "bin": int(k),
                      "moves_with_speed": False})
        taken.append(int(k))
    return lines


def speed_bin_peaks(freq_hz: np.ndarray, power_map: np.ndarray, near_hz: float) -> np.ndarray:
    """In each speed bin (row of ``power_map``), the frequency of the spectrum's peak nearest
    ``near_hz``: a local maximum (not below either neighbour, above one of them), at the
    power-weighted centroid of it and its two neighbours (Hz). A weak line beside a strong
    order's main lobe still peaks where it rises above the lobe's flank; an order's flank, its
    side lobes sampled at the bins, falls monotonically and has no peak. NaN for a row without one.

    Returns
    -------
    ndarray, shape (b,)
    """
    f = np.asarray(freq_hz, dtype=float)
    p = np.atleast_2d(np.asarray(power_map, dtype=float))
    df = f[1] - f[0] if f.size > 1 else 1.0
    left = np.concatenate([np.full((p.shape[0], 1), -np.inf), p[:, :-1]], axis=1)
    right = np.concatenate([p[:, 1:], np.full((p.shape[0], 1), -np.inf)], axis=1)
    is_max = (p >= left) & (p >= right) & ((p > left) | (p > right)) & (p > 0)
    is_max[:, 0] = False  # DC is no peak
    out = np.full(p.shape[0], np.nan)
    k0 = (float(near_hz) - f[0]) / df
    for j in range(p.shape[0]):
        idx = np.flatnonzero(is_max[j])
        if not idx.size:
            continue
        i = int(idx[np.argmin(np.abs(idx - k0))])
        lo, hi = max(0, i - 1), min(p.shape[1], i + 2)
        w = p[j, lo:hi]
        out[j] = float(np.sum(f[lo:hi] * w) / np.sum(w))
    return out


def _stays_put(f: np.ndarray, p: np.ndarray, f_line: float, lobe_half_width_bins: float, rev_per_s) -> bool:
    """Whether the ridge at ``f_line`` is a fixed line by its peaks' movement (see
    :func:`fixed_frequency_lines`): in at least LINE_MIN_FRACTION of the speed bins the nearest
    peak lies within the line tolerance of ``f_line``, and (with ``rev_per_s``) in more of them
    than along the order ``o x rev_per_s`` that best fits those peaks."""
    df = f[1] - f[0] if f.size > 1 else 1.0
    tol = line_tolerance_bins(lobe_half_width_bins) * df
    phi = speed_bin_peaks(f, p, f_line)
    at_line = np.abs(phi - f_line) <= tol  # NaN: False
    if at_line.sum() < LINE_MIN_FRACTION * p.shape[0]:
        return False
    if rev_per_s is None:
        return True
    v = np.asarray(rev_per_s, dtype=float)
    ok = np.isfinite(phi) & (v > 0)
    if not ok.any():
        return True
    # the order whose path best explains the peaks: each peak's own order is a candidate
    cands = np.unique(phi[ok] / v[ok])
    on_order = max(int(np.sum(np.abs(phi - o * v) <= tol)) for o in cands)
    return int(at_line.sum()) > on_order


def _centroid(f: np.ndarray, ridge: np.ndarray, k: int) -> float:
    """Power-weighted mean frequency of the contiguous bins around peak ``k`` within 3 dB of it."""
    lo = hi = k
    half = 0.5 * ridge[k]
    while lo > 0 and ridge[lo - 1] >= half:
        lo -= 1
    while hi < ridge.size - 1 and ridge[hi + 1] >= half:
        hi += 1
    w = ridge[lo : hi + 1]
    return float(np.sum(f[lo : hi + 1] * w) / np.sum(w))


def track_bins(orders: np.ndarray, track_orders, *, half_width_orders: float | None = None) -> list[np.ndarray]:
    """The bins each track looks at: those within ``half_width_orders`` of its order (default one
    bin), so a slightly off-bin order is not lost.

    Returns
    -------
    list of ndarray of int
        One index array per tracked order.
    """
    orders = np.asarray(orders, dtype=float)
    d_order = orders[1] - orders[0] if orders.size > 1 else 1.0
    hw = d_order if half_width_orders is None else float(half_width_orders)
    out = []
    for o in track_orders:
        sel = np.flatnonzero(np.abs(orders - float(o)) <= hw + 1e-12)
        if not sel.size:
            raise InputError(f"track order {o:g}: outside the analysed orders 0..{orders[-1]:g}")
        out.append(sel)
    return out


def order_tracks(
    orders: np.ndarray,
    amplitude_map: np.ndarray,
    track_orders,
    *,
    half_width_orders: float | None = None,
) -> np.ndarray:
    """Amplitude of chosen orders versus speed, from an rpm-order map.

    Each track takes the largest map value among its :func:`track_bins`.

    Returns
    -------
    ndarray, shape (len(track_orders), b)
    """
    rows = track_bins(orders, track_orders, half_width_orders=half_width_orders)
    return np.asarray([amplitude_map[r].max(axis=0) for r in rows])


def _picked(segs: SpectrumSegments, rows: np.ndarray, power: np.ndarray, z: np.ndarray):
    """Of one track's bins ``rows``: per column, the largest ``power`` (n_rows, cols) and the
    complex amplitude ``z`` (n_kept, cols, indexed like ``segs.keep_bins``) of that bin."""
    col = _kept_columns(segs, rows)
    j = np.argmax(power, axis=0)
    cols = np.arange(power.shape[1])
    return power[j, cols], z[col[j], cols]


def _kept_columns(segs: SpectrumSegments, rows: np.ndarray) -> np.ndarray:
    """Where the bins ``rows`` are in ``segs.spectra``'s columns."""
    col = np.searchsorted(segs.keep_bins, rows)
    if np.any(col >= segs.keep_bins.size) or np.any(segs.keep_bins[np.minimum(col, segs.keep_bins.size - 1)] != rows):
        raise ValueError("segment_power was not asked to keep the tracked bins (keep_bins)")
    return col


def _grouped_tracks(segs: SpectrumSegments, track_orders, idx: np.ndarray, n_groups: int, *, average: str,
                    half_width_orders: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Power and phase of chosen orders in groups of segments (speed bins or time windows).

    rms: the group's mean power per bin, the largest of the track's bins, and the phase of the
    coherent (complex) mean there, stated where :func:`phase_defined` allows (the segments of
    the group agreeing). peak-hold: the largest power of any segment of the group in any of the
    track's bins, and that segment's phase there.

    Returns
    -------
    power : ndarray, shape (len(track_orders), g)
        rms^2.
    phase_deg : ndarray, shape (len(track_orders), g)
        NaN where it means nothing.
    keep : ndarray of int, shape (g,)
        The non-empty groups.
    """
    _check_average(average)
    count = np.bincount(idx, minlength=n_groups)
    keep = np.flatnonzero(count)
    powers, phases = [], []
    rows_all = track_bins(segs.orders, track_orders, half_width_orders=half_width_orders)
    if average == "rms":
        z_g, _ = _bin_means(segs.spectra, idx, n_groups)  # (g, n_keep)
        floor, _ = _bin_means(segs.floor_power, idx, n_groups)
        p_g, _ = _bin_means(segs.power, idx, n_groups)  # (g, k)
        single = count[keep] == 1  # one segment in the group: nothing to agree with
        for rows in rows_all:
            p, z = _picked(segs, rows, p_g[:, rows].T, z_g.T)
            coh = np.where(single, 1.0, _coherence(z, p))
            powers.append(p)
            phases.append(np.where(phase_defined(p, floor, coh), phase_deg(z), np.nan))
        return np.asarray(powers), np.asarray(phases), keep
    members = [np.flatnonzero(idx == g) for g in keep]
    for rows in rows_all:
        col = _kept_columns(segs, rows)
        p_out, z_out, f_out = np.empty(keep.size), np.empty(keep.size, complex), np.empty(keep.size)
        for i, m in enumerate(members):
            sub = segs.power[np.ix_(m, rows)]  # (segments of the group, the track's bins)
            s, j = np.unravel_index(int(np.argmax(sub)), sub.shape)
            p_out[i], z_out[i], f_out[i] = sub[s, j], segs.spectra[m[s], col[j]], segs.floor_power[m[s]]
        powers.append(p_out)
        phases.append(np.where(phase_defined(p_out, f_out), phase_deg(z_out), np.nan))
    return np.asarray(powers), np.asarray(phases), keep


def order_track_phases(
    segs: SpectrumSegments, track_orders, *, n_bins: int = 40, half_width_orders: float | None = None,
    average: str = "rms", step_rev_per_s: float | None = None,
) -> np.ndarray:
    """Phase of chosen orders versus speed, on the speed bins of :func:`rpm_order_map`.

    Within each speed bin the segments' complex amplitudes (kept by :func:`segment_power` for
    ``track_bins``) are averaged coherently (``average="rms"``) and the phase is read at the bin
    :func:`order_tracks` takes (the largest amplitude); with ``"peak-hold"`` it is the phase of
    the segment holding the peak.

    Returns
    -------
    ndarray, shape (len(track_orders), b)
        Cosine phase relative to shaft angle 0, degrees in (-180, 180]; NaN
        where :func:`phase_defined` says it means nothing.
    """
    idx, nb = _speed_bins(segs.rev_per_s, n_bins, step_rev_per_s)
    return _grouped_tracks(segs, track_orders, idx, nb, average=average, half_width_orders=half_width_orders)[1]


def order_tracks_vs_time(
    segs: SpectrumSegments, track_orders, *, amplitude: str = "rms", half_width_orders: float | None = None,
    average: str = "rms", time_step_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Amplitude and phase of chosen orders versus time, like MATLAB ``ordertrack``.

    Without ``time_step_s`` every segment is one point: the largest of the order's
    :func:`track_bins` in that segment (its complex amplitude kept by :func:`segment_power`).
    With it, the segments whose middles fall in one window of ``time_step_s`` seconds are
    combined as ``average`` says (:func:`_grouped_tracks`): rms (mean power, coherent phase) or
    peak hold.

    Returns
    -------
    t_s : ndarray, shape (m,)
        Time of each segment's middle sample (mean over a window's segments), s.
    rev_per_s : ndarray, shape (m,)
        Speed at ``t_s`` (mean over a window's segments), rev/s.
    amplitude : ndarray, shape (len(track_orders), m)
        In the ``amplitude`` kind (rms, peak, power).
    phase_deg : ndarray, shape (len(track_orders), m)
        Cosine phase relative to shaft angle 0, degrees in (-180, 180]; NaN
        where the order is under the segment's floor (:func:`phase_defined`).
    """
    order = np.argsort(segs.t_s, kind="stable")  # runs are in time order already; keep it certain
    idx, ng = _time_windows(segs.t_s, time_step_s)
    p, ph, keep = _grouped_tracks(segs, track_orders, idx, ng, average=average, half_width_orders=half_width_orders)
    t, _ = _bin_means(segs.t_s, idx, ng)
    v, _ = _bin_means(segs.rev_per_s_mid, idx, ng)
    if time_step_s is None:  # the groups are the segments, in their own order: sort by time
        return segs.t_s[order], segs.rev_per_s_mid[order], scale_power(p, amplitude)[:, order], ph[:, order]
    return t, v, scale_power(p, amplitude), ph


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
