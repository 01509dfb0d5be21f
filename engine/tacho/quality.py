"""Is a tracked speed right? Cross-checks against the image and the verdict.

A template fit that lands on the wrong thing still returns numbers. Before a
speed sample is called valid it must agree with an estimate that needs no
hexagon at all: the rotation of the ROI between frames that the image itself
supports (:func:`engine.tacho.evidence.rotation_peaks`, static scene removed).
On top of the per-sample check, :func:`assess` judges the whole track:

``good``
    a hexagonal screw head was found and nearly every sample is confirmed;
``degraded``
    a speed is there, but part of it could not be confirmed (reasons say why);
``unusable``
    no hexagonal screw head, nothing turning, or too little confirmed: no
    sample is left valid.

Speeds are rev/s, angles radians, counter-clockwise positive.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .ias import ias_lowpassed, lowpass

TWO_PI = 2.0 * np.pi

#: agreement demanded between the tracked and the image's speed, as a fraction of the speed
AGREE_REL = 0.01
#: speeds below this fraction of the top speed are judged against it (near standstill)
SPEED_FLOOR_REL = 0.05
#: a correlation peak below this (normalised) supports nothing: no consistent rotation
MIN_PEAK = 0.25
#: peaks within this fraction of the best one are all possible rotations (symmetric patterns)
PEAK_SET = 0.6
#: the image's nearest rotation may differ from the tracked increment by this much before it is "unsupported"
MAX_INCREMENT_ERR_RAD = np.radians(6.0)
#: hexagon score (engine.tacho.evidence.hexagon_seen) of a seen hexagon
HEX_SEEN = 0.45
#: fraction of frames in which the hexagon must be seen for "found"
HEX_FOUND_FRACTION = 0.2
#: verdict thresholds on the fraction of valid samples
GOOD_VALID = 0.9
USABLE_VALID = 0.05
#: rotation per frame below which a frame pair does not turn: "nothing turns" where fewer than USABLE_VALID of the
#: pairs do (not the median pair: a run-up filmed from rest turns in fewer than half of them, and is measured)
STILL_RAD_PER_FRAME = np.radians(0.3)


def turning_share(increment_rad: np.ndarray) -> float | None:
    """The share of frame pairs whose rotation is ``STILL_RAD_PER_FRAME`` or more, of those measured
    (``increment_rad``: per pair, rad, NaN where not measured); None where none is."""
    inc = np.abs(np.asarray(increment_rad, dtype=np.float64))
    fin = np.isfinite(inc)
    return float(np.mean(inc[fin] >= STILL_RAD_PER_FRAME)) if fin.any() else None


@dataclass
class ImageSpeed:
    """The image's own speed along a tracked one (see :func:`image_speed`)."""

    rev_per_s: np.ndarray  # (n,) low-passed, NaN where unknown
    supported: np.ndarray  # (n,) bool: the increment into this frame is a strong image rotation
    increment_rad: np.ndarray  # (n,) the image's increment nearest the tracked one (NaN unsupported)
    peak: np.ndarray  # (n,) best correlation peak height
    angle_rad: np.ndarray | None = None  # (n,) integrated image increments (tracked ones where unsupported)
    noise: np.ndarray | None = None  # (n,) standard deviation of rev_per_s from its own frame-to-frame scatter


def image_speed(
    t_s: np.ndarray, increment_rad: np.ndarray, lag_rad: np.ndarray, height: np.ndarray,
    order: int = 50, cutoff: float = 0.1,
) -> ImageSpeed:
    """Speed of the image's own rotation, following a tracked increment through symmetric patterns.

    An annulus with N-fold structure (blades, the hexagon) supports several
    rotations between two frames; of the strong peaks, the one nearest the
    tracked increment is taken. Where no strong peak lies within
    ``MAX_INCREMENT_ERR_RAD`` of it, the frame is unsupported and the tracked
    increment is kept only to carry the integration on.

    Parameters
    ----------
    t_s : ndarray, shape (n,)
        Sample times, s.
    increment_rad : ndarray, shape (n,)
        Tracked rotation from frame ``i - 1`` to ``i``, rad (element 0 unused).
    lag_rad, height : ndarray, shape (n, k)
        Correlation peaks per frame pair (:func:`engine.tacho.evidence.rotation_peaks`).
    order, cutoff : int, float
        The IAS low-pass, as the tracked speed's.
    """
    n = t_s.size
    inc = np.asarray(increment_rad, dtype=np.float64)
    lag = np.asarray(lag_rad, dtype=np.float64)
    h = np.asarray(height, dtype=np.float64)
    best = h[:, 0] if h.ndim == 2 and h.shape[1] else np.full(n, np.nan)
    strong = np.isfinite(h) & (h >= np.maximum(MIN_PEAK, PEAK_SET * best[:, None]))
    err = (lag - inc[:, None] + np.pi) % TWO_PI - np.pi
    err = np.where(strong & np.isfinite(inc)[:, None], err, np.nan)
    with np.errstate(invalid="ignore"):
        pick = np.nanargmin(np.where(np.isfinite(err), np.abs(err), np.inf), axis=1)
    e = err[np.arange(n), pick]
    supported = np.isfinite(e) & (np.abs(e) <= MAX_INCREMENT_ERR_RAD)
    supported[0] = False
    img_inc = np.where(supported, inc + np.nan_to_num(e), np.nan)
    carried = np.where(supported, img_inc, np.nan_to_num(inc))
    carried[0] = 0.0
    angle = np.cumsum(carried)
    v = ias_lowpassed(t_s, angle, order, cutoff)
    noise = speed_noise(t_s, angle, order, cutoff)
    return ImageSpeed(rev_per_s=v, supported=supported, increment_rad=img_inc, peak=best, angle_rad=angle,
                      noise=noise)


def image_rate(t_s: np.ndarray, lag_rad: np.ndarray, height: np.ndarray) -> np.ndarray:
    """The image's own rotation rate from its best correlation peak, rad/s (NaN where none is strong).

    Knows nothing of hexagons or logos: where the logo is not seen, it tells
    the 60 deg sectors of a fast-turning hexagon apart. A 5-frame running
    median removes a single aliased peak.
    """
    t = np.asarray(t_s, dtype=np.float64)
    n = t.size
    rate = np.full(n, np.nan)
    if n < 2 or np.ndim(lag_rad) != 2:
        return rate
    inc = (np.asarray(lag_rad)[:, 0] + np.pi) % TWO_PI - np.pi
    strong = np.nan_to_num(np.asarray(height)[:, 0], nan=0.0) >= MIN_PEAK
    dt = np.diff(t)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate[1:] = np.where(strong[1:] & (dt > 0), inc[1:] / dt, np.nan)
    pad = np.concatenate([np.full(2, np.nan), rate, np.full(2, np.nan)])
    win = np.lib.stride_tricks.sliding_window_view(pad, 5)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(win, axis=1)
    return np.where(np.isfinite(rate), med, np.nan)


def unsupported_near(img: ImageSpeed, order: int) -> np.ndarray:
    """Samples within the low-pass's central lobe of a frame pair the image does not support."""
    reach = max(1, order // 10)
    bad = ~img.supported.copy()
    bad[0] = False
    if not bad.any():
        return bad
    return _convolve_same(bad.astype(float), np.ones(2 * reach + 1)) > 0


def agreement(v_track: np.ndarray, img: ImageSpeed, order: int = 50) -> np.ndarray:
    """Samples where a tracked speed is confirmed by the image's speed.

    Confirmed: within ``AGREE_REL`` of the image's speed (or of
    ``SPEED_FLOOR_REL`` of the top speed near standstill), and every frame
    pair inside the low-pass's reach supported by the image.
    """
    v = np.asarray(v_track, dtype=np.float64)
    vi = img.rev_per_s
    ok = np.isfinite(v) & np.isfinite(vi)
    if not ok.any():
        return ok
    top = float(np.nanpercentile(np.abs(vi[ok]), 95))
    tol = AGREE_REL * np.maximum(np.abs(vi), SPEED_FLOOR_REL * top)
    d = np.where(ok, v - vi, 0.0)
    # The image's own speed scatters (0.2-1 % on a blurred, compressed head):
    # a sample's difference may reach the tolerance plus that scatter, while
    # the difference's running mean over the filter's length, where the
    # scatter averages out and a bias does not, must stay within the tolerance.
    w = _window(order, v.size)
    count = _convolve_same(ok.astype(float), w)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_d = _convolve_same(d, w) / count
    spread = 2.0 * np.nan_to_num(img.noise, nan=0.0) if img.noise is not None else 0.0
    with np.errstate(invalid="ignore"):
        ok &= (np.abs(mean_d) <= tol) & (np.abs(d) <= tol + spread)
    # an unsupported frame pair spoils the filtered speed around it: a few
    # frames either side (the filter's central lobe)
    ok &= ~unsupported_near(img, order)
    return ok


def smoothing_bias(t_s: np.ndarray, angle_rad: np.ndarray, order: int = 50, cutoff: float = 0.1) -> np.ndarray:
    """Estimated error the IAS low-pass itself makes where the speed bends fast (rev/s).

    The zero-phase FIR rounds off a run-up from standstill or a sudden stop:
    the image and the track agree there, and are both wrong. The bias is
    estimated from the difference to the same speed filtered with twice the
    cutoff, itself low-passed (it is smooth; the noise in it averages out).
    """
    fine = ias_lowpassed(t_s, angle_rad, order, min(0.95, 2.0 * cutoff))
    coarse = ias_lowpassed(t_s, angle_rad, order, cutoff)
    # a curvature bias grows as 1/cutoff^2: the difference to twice the cutoff
    # is 3/4 of it; 1.5x that errs on the side of calling a sample unconfirmed
    d = 1.5 * (coarse - fine)
    ok = np.isfinite(d)
    out = np.full(d.size, np.nan)
    if ok.sum() > 3 * order:
        out[ok] = lowpass(d[ok], order, min(0.95, 1.5 * cutoff))
        # smoothing the estimate spreads a sharp bend's bias out and moves its peak
        # a few frames off: each sample takes the largest estimate near it (seen: 9
        # frames after a start from rest, a true bias of 1.3 % estimated at 0.3 %;
        # with the angle's noise that sample was 2.02 % off)
        out = _largest_near(out, BIAS_SPREAD_FRAMES)
    elif ok.any():
        out[ok] = d[ok]
    return out


#: frames either side of a sample over which the smoothed bias estimate is taken at its largest
BIAS_SPREAD_FRAMES = 3


def _largest_near(x: np.ndarray, spread: int) -> np.ndarray:
    """Each finite sample replaced by the value of largest magnitude within ``spread`` samples."""
    n = x.size
    if spread <= 0 or n == 0:
        return x
    mag = np.concatenate([np.full(spread, -1.0), np.nan_to_num(np.abs(x), nan=-1.0), np.full(spread, -1.0)])
    win = np.lib.stride_tricks.sliding_window_view(mag, 2 * spread + 1)
    at = np.arange(n) + np.argmax(win, axis=1) - spread
    return np.where(np.isfinite(x), x[at], np.nan)


def unbiased(v: np.ndarray, bias: np.ndarray, top_rev_per_s: float) -> np.ndarray:
    """Samples whose low-pass bias stays within ``AGREE_REL`` of the speed (floor as :func:`agreement`)."""
    tol = AGREE_REL * np.maximum(np.abs(v), SPEED_FLOOR_REL * top_rev_per_s)
    with np.errstate(invalid="ignore"):
        return np.isfinite(bias) & (np.abs(bias) <= tol)


def speed_noise(t_s: np.ndarray, angle_rad: np.ndarray, order: int = 50, cutoff: float = 0.1,
                window: int = 61, measured: str = "increments") -> np.ndarray:
    """Standard deviation of the low-passed speed due to the angle's frame-to-frame noise (rev/s).

    The raw per-frame speed's scatter about its low-passed version (a running
    median absolute deviation over ``window`` frames, robust to a few bad
    frames) times the low-pass's white-noise gain (the L2 norm of its impulse
    response).
    """
    t = np.asarray(t_s, dtype=np.float64)
    a = np.asarray(angle_rad, dtype=np.float64)
    n = t.size
    out = np.full(n, np.nan)
    if n < 8 or np.isfinite(a).sum() < 8:
        return out
    dt = np.diff(t)
    raw = np.full(n, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        raw[1:] = np.diff(a) / dt / TWO_PI
    ok = np.isfinite(raw)
    smooth = np.full(n, np.nan)
    smooth[ok] = lowpass(raw[ok], order, cutoff)
    dev = np.abs(raw - smooth)
    half = window // 2
    pad = np.concatenate([np.full(half, np.nan), dev, np.full(half, np.nan)])
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mad = np.nanmedian(np.lib.stride_tricks.sliding_window_view(pad, window), axis=1)
    impulse = np.zeros(4 * order + 1)
    impulse[2 * order] = 1.0
    if measured == "angles":
        # each frame's angle measured on its own (a fit): the error is white in
        # the angle, so the speed's is differenced and the low-pass keeps far
        # less of it than of white increments. The angle's scatter from its
        # second difference (var = 1.5 sigma^2 for white errors).
        sd = np.full(n, np.nan)
        sd[1:-1] = a[1:-1] - 0.5 * (a[:-2] + a[2:])
        # (less its smooth part: an acceleration curves the angle by a'' dt^2 / 2, about a degree at 5 rev/s^2)
        fin = np.isfinite(sd)
        if fin.sum() < 8:
            return out
        trend = np.full(n, np.nan)
        trend[fin] = lowpass(sd[fin], order, cutoff)
        pad = np.concatenate([np.full(half, np.nan), np.abs(sd - trend), np.full(half, np.nan)])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            mad_a = np.nanmedian(np.lib.stride_tricks.sliding_window_view(pad, window), axis=1)
        step = np.zeros_like(impulse)
        step[2 * order], step[2 * order + 1] = -1.0, 1.0
        gain_a = float(np.linalg.norm(lowpass(step, order, cutoff)))
        dt_med = float(np.median(dt)) if np.isfinite(dt).any() else np.nan
        out[:] = 1.4826 * mad_a / np.sqrt(1.5) * gain_a / dt_med / TWO_PI
        return out
    gain = float(np.linalg.norm(lowpass(impulse, order, cutoff)))
    out[:] = 1.4826 * mad * gain
    return out


def precise(v: np.ndarray, noise: np.ndarray, top_rev_per_s: float) -> np.ndarray:
    """Samples whose noise (two standard deviations) stays within ``AGREE_REL`` of the speed."""
    tol = AGREE_REL * np.maximum(np.abs(v), SPEED_FLOOR_REL * top_rev_per_s)
    with np.errstate(invalid="ignore"):
        return np.isfinite(noise) & (2.0 * noise <= tol)


def timing_ok(t_s: np.ndarray, v: np.ndarray, delay_uncertainty_s, top: float) -> np.ndarray:
    """Samples whose speed would stay within ``AGREE_REL`` if their time were off by the uncertainty.

    A rolling shutter exposes the screw's rows later than the frame's
    timestamp; unless the readout time is given, that delay is unknown, and
    while the speed changes a sample at the wrong time is a wrong speed
    (``acceleration x delay``). ``delay_uncertainty_s``: s, one for all
    samples or one per sample.
    """
    t = np.asarray(t_s, float)
    vv = np.asarray(v, float)
    out = np.ones(t.size, bool)
    u = np.broadcast_to(np.nan_to_num(np.asarray(delay_uncertainty_s, float), nan=0.0), t.shape)
    if t.size < 3 or not (u > 0).any():
        return out
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.gradient(vv, t)
        tol = AGREE_REL * np.maximum(np.abs(vv), SPEED_FLOOR_REL * top)
        return ~(np.abs(acc) * u > tol)


#: the shortest run of valid samples kept (shorter ones are marginal passes)
MIN_VALID_RUN = 5


def without_short_runs(valid: np.ndarray, min_run: int = MIN_VALID_RUN) -> np.ndarray:
    """``valid`` with every run of True shorter than ``min_run`` samples set False."""
    v = np.asarray(valid, bool)
    out = v.copy()
    edges = np.flatnonzero(np.diff(np.concatenate([[False], v, [False]]).astype(np.int8)))
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a < min_run:
            out[a:b] = False
    return out


def settled_mask(n: int, order: int = 50) -> np.ndarray:
    """False for the first and last ``order // 4`` samples, where the zero-phase low-pass has no data on one side."""
    ok = np.ones(n, bool)
    k = min(n // 2, max(1, order // 4))
    ok[:k] = False
    ok[n - k:] = False
    return ok


def above_floor(v: np.ndarray, img: ImageSpeed) -> np.ndarray:
    """Samples faster than ``SPEED_FLOOR_REL`` of the top speed: slower ones cannot be confirmed to 2 %."""
    vi = img.rev_per_s
    fin = np.isfinite(vi)
    if not fin.any():
        return np.zeros(np.shape(v), bool)
    top = float(np.nanpercentile(np.abs(vi[fin]), 95))
    with np.errstate(invalid="ignore"):
        return np.isfinite(v) & (np.abs(v) >= SPEED_FLOOR_REL * top)


@dataclass
class Assessment:
    verdict: str
    valid_fraction: float
    reasons: list[str] = field(default_factory=list)
    hexagon_found: bool = False
    rotating: bool = False
    stats: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"verdict": self.verdict, "valid_fraction": round(float(self.valid_fraction), 4),
                "reasons": list(self.reasons)}


def _convolve_same(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``np.convolve(x, w, mode="same")``, but always as long as ``x`` (numpy's is as long as the
    longer of the two: a clip shorter than the window would not line up with its own samples)."""
    x = np.asarray(x, dtype=np.float64)
    w = np.asarray(w, dtype=np.float64)
    if x.size == 0:
        return x.copy()
    k = w.size
    return np.convolve(x, w, mode="full")[(k - 1) // 2:(k - 1) // 2 + x.size]


def _pct(x: float) -> str:
    return f"{100.0 * x:.0f} %"


def assess(
    valid: np.ndarray, stages: int, outer_contrast: np.ndarray, inner_contrast: np.ndarray,
    img: ImageSpeed, confirmed: np.ndarray, logo_seen: np.ndarray | None = None,
    bias_ok: np.ndarray | None = None, noise_ok: np.ndarray | None = None, judgeable: np.ndarray | None = None,
) -> Assessment:
    """The verdict of a track.

    Parameters
    ----------
    valid : ndarray of bool, shape (n,)
        Per-sample validity after the cross-check.
    stages : int
        Tracking stages run (1-3).
    outer_contrast, inner_contrast : ndarray, shape (n,)
        Hexagon edge contrast of the fitted outlines per frame (NaN: not fitted).
    img : ImageSpeed
    confirmed : ndarray of bool, shape (n,)
        Samples the image's rotation confirms.
    bias_ok : ndarray of bool, shape (n,), optional
        Samples the low-pass does not bend off (:func:`unbiased`).
    noise_ok : ndarray of bool, shape (n,), optional
        Samples steady enough to confirm to 2 % (:func:`precise`).
    judgeable : ndarray of bool, shape (n,), optional
        Samples that can be confirmed at all (not at the filter's ends, not at
        standstill): ``good`` needs ``GOOD_VALID`` of these valid.
    logo_seen : ndarray of bool, shape (n,), optional
        Frames whose logo was found confidently (stage 3).
    """
    n = valid.size
    reasons: list[str] = []
    stats: dict = {}
    # the screw head is what must be seen (the inner hexagon; stage 1 alone: the nut)
    head = np.asarray(inner_contrast if stages >= 2 else outer_contrast, dtype=np.float64)
    seen = np.nan_to_num(head, nan=-1.0) >= HEX_SEEN
    stats["hexagon_seen_fraction"] = float(seen.mean()) if n else 0.0
    hexagon_found = n > 0 and seen.mean() >= HEX_FOUND_FRACTION
    if not hexagon_found:
        reasons.append("no hexagonal screw head found: the fitted outline shows a hexagon's edges in "
                       f"only {_pct(seen.mean() if n else 0.0)} of frames")
    peak = img.peak[1:] if n > 1 else img.peak
    med_peak = float(np.nanmedian(peak)) if np.isfinite(peak).any() else 0.0
    stats["median_rotation_peak"] = med_peak
    rotating = med_peak >= MIN_PEAK
    if not rotating:
        reasons.append("the image shows no consistent rotation between frames (noise, darkness or no texture)")
    else:
        share = turning_share(img.increment_rad[1:])
        if share is not None:
            stats["turning_share"] = share
        if share is not None and share < USABLE_VALID:
            rotating = False
            reasons.append(f"nothing turns in the ROI (in {_pct(share)} of the frame pairs)")
    confirmed_fraction = float(confirmed.mean()) if n else 0.0
    stats["confirmed_fraction"] = confirmed_fraction
    if hexagon_found and rotating and confirmed_fraction < GOOD_VALID:
        reasons.append(f"fits disagree with the image's own rotation in {_pct(1.0 - confirmed_fraction)} of frames")
    if bias_ok is not None and n and hexagon_found and rotating:
        bent = 1.0 - float(np.mean(bias_ok))
        stats["lowpass_bent_fraction"] = bent
        if bent > 1.0 - GOOD_VALID:
            reasons.append(f"the speed changes too fast to be confirmed to 2 % in {_pct(bent)} of samples (the "
                           "low-pass rounds a fast run-up or stop off; without readout_s the rolling shutter's "
                           "delay is unknown too): those are marked invalid")
    if noise_ok is not None and n and hexagon_found and rotating:
        noisy = 1.0 - float(np.mean(noise_ok))
        stats["noisy_fraction"] = noisy
        if noisy > 1.0 - GOOD_VALID:
            reasons.append(f"the fits are too unsteady to confirm the speed to 2 % in {_pct(noisy)} of samples")
    if logo_seen is not None and n and hexagon_found:
        lost = 1.0 - float(np.mean(logo_seen))
        stats["logo_lost_fraction"] = lost
        if lost > 0.5:
            reasons.append(f"the logo was not seen in {_pct(lost)} of frames")
    valid_fraction = float(valid.mean()) if n else 0.0
    # the filter's two ends and standstill can never be confirmed: "good" is
    # judged on the samples that could be
    confirmable_fraction = float(valid[judgeable].mean()) if judgeable is not None and judgeable.any() else \
        valid_fraction
    if not (hexagon_found and rotating) or valid_fraction < USABLE_VALID:
        verdict = "unusable"
        if hexagon_found and rotating:
            reasons.append(f"only {_pct(valid_fraction)} of the speed samples could be confirmed")
        valid_fraction = 0.0
    elif confirmable_fraction < GOOD_VALID or reasons:
        verdict = "degraded"
        if confirmable_fraction < GOOD_VALID:
            reasons.append(f"{_pct(1.0 - valid_fraction)} of the speed samples are marked invalid in all")
    else:
        verdict = "good"
    return Assessment(verdict=verdict, valid_fraction=valid_fraction, reasons=reasons,
                      hexagon_found=hexagon_found, rotating=rotating, stats=stats)


#: how many standard errors the track's alias must beat every other by (frames in a window are not
#: quite independent: a generous margin)
ALIAS_T = 5.0
ALIAS_MIN_FRAMES = 10


def alias_evidence(increment_rad: np.ndarray, lag0_rad: np.ndarray, aliases: np.ndarray,
                   order: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Does the image's non-six-fold pattern confirm the track's turn per frame, or another +-60 deg one?

    A hexagon turned by ``x`` or ``x + 60 deg`` looks the same; a logo, marks
    or an odd number of blades do not. Per frame the track's increment is one
    of the six lags ``lag0 + j * 60 deg`` (``aliases`` holds the non-six-fold
    correlation at each, :func:`engine.tacho.evidence.rotation_peaks`); over
    the low-pass's length around each sample, the track's lag must beat each
    of the five others by ``ALIAS_T`` standard errors (confirmed), or one of
    them beats it so (contradicted).

    Returns
    -------
    confirmed, contradicted : ndarray of bool, shape (n,)
    """
    inc = np.asarray(increment_rad, dtype=np.float64)
    lag0 = np.asarray(lag0_rad, dtype=np.float64)
    al = np.asarray(aliases, dtype=np.float64)
    n = inc.size
    no = np.zeros(n, bool)
    if al.ndim != 2 or al.shape[1] != 6 or n < ALIAS_MIN_FRAMES:
        return no, no.copy()
    sixty = np.pi / 3.0
    off = (inc - lag0 + np.pi) % TWO_PI - np.pi
    j0 = np.round(off / sixty)
    res = off - j0 * sixty
    use = np.isfinite(res) & (np.abs(res) < np.radians(6.0)) & np.isfinite(al).all(axis=1)
    j0 = np.nan_to_num(j0).astype(np.int64) % 6
    rows = np.arange(n)[:, None]
    e = al[rows, (j0[:, None] + np.arange(6)[None, :]) % 6]  # column 0: the track's lag
    d = np.where(use[:, None], e[:, :1] - e[:, 1:], 0.0)  # (n, 5)
    w = _window(order, n)
    cnt = _convolve_same(use.astype(float), w)
    s1 = np.stack([_convolve_same(d[:, m], w) for m in range(5)], axis=1)
    s2 = np.stack([_convolve_same(d[:, m] ** 2, w) for m in range(5)], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / cnt[:, None]
        var = np.maximum(s2 / cnt[:, None] - mean ** 2, 0.0) * cnt[:, None] / np.maximum(cnt[:, None] - 1, 1)
        t = mean * np.sqrt(cnt[:, None]) / np.sqrt(var)
    enough = cnt >= ALIAS_MIN_FRAMES
    confirmed = enough & np.all(np.nan_to_num(t, nan=0.0) > ALIAS_T, axis=1)
    contradicted = enough & np.any(np.nan_to_num(t, nan=0.0) < -ALIAS_T, axis=1)
    return confirmed, contradicted


#: a change of the turn per frame this large between two frames starts a new stretch (an alias
#: changes it by 60 deg; a shaft speeding up at 6 rev/s^2 by 2.4 deg at 30 fps)
ALIAS_JUMP_RAD = np.pi / 6
#: directly vouched samples a stretch needs before all of it is
MIN_VOUCHED = 10
#: a wobble speed this close to the track's vouches for its alias; this far off contradicts it
WOBBLE_AGREES, WOBBLE_CONTRADICTS = 0.1, 0.25
#: confident logo readings near a sample that vouch for its alias (more than twice those against)
LOGO_VOTES = 3


def _window(order: int, n: int) -> np.ndarray:
    return np.ones(min(order + 1, max(1, n - 1 + n % 2)))  # odd, no longer than the track


#: the once-per-turn test (:func:`mark_alias`): frame pairs a stretch needs, the coherence the best alias
#: needs (1: none; the rotor's full pattern summed over N frames gives up to N), and by how much it must
#: beat every other (difference and ratio; a track off by 120 or 180 deg per frame keeps the harmonics
#: that are multiples of 3 or 2 coherent, so the runner-up is seldom near 1)
MARK_MIN_PAIRS = 30
MARK_COHERENCE = 3.0
MARK_MARGIN = 2.0
MARK_RATIO = 1.5
#: what is fixed on screen (a highlight, a gradient, the rolling shutter's shear) stands nearly still in
#: harmonic q along an alias that turns by a multiple of 360/q deg per frame: such pairs are left out
#: of that alias' own sum (orders 1-3; within this many deg per frame of still)
MARK_FIXED_ORDERS = 3
MARK_FIXED_RAD = np.radians(8.0)


def _stretches(angle: np.ndarray) -> np.ndarray:
    """Stretch id per sample: a new stretch starts where the turn per frame jumps by ``ALIAS_JUMP_RAD``."""
    n = angle.size
    inc = np.full(n, np.nan)
    inc[1:] = np.diff(angle)
    breaks = np.zeros(n, bool)
    if n:
        breaks[0] = True  # (frame 0 has no increment: it goes with frame 1's stretch)
    if n >= 3:
        step = np.abs((np.diff(inc) + np.pi) % TWO_PI - np.pi)  # step[k - 1]: frame k - 1 -> k
        with np.errstate(invalid="ignore"):
            breaks[2:] = ~(step[1:] < ALIAS_JUMP_RAD)  # NaN (a missing frame) breaks too
    return np.cumsum(breaks)


def mark_alias(angle_rad: np.ndarray, marks: np.ndarray, harmonics: np.ndarray,
               ) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Does the rotor's once-per-turn pattern confirm the track's alias, or one 60 deg per frame off?

    Along a stretch without alias jumps the track's alias is one throughout.
    Turned back by the right angle track, the frames' moving pattern (a logo
    however faint, maker marks, blades) adds up coherently over the whole
    stretch; turned back by a track off by ``j * 60 deg`` per frame, whatever
    is not six-fold spins and cancels. Coherence (the summed pattern's energy
    over the frames' own, :func:`engine.tacho.evidence.rotor_pattern`) is
    computed for the six classes ``j = 0..5``; the best must reach
    ``MARK_COHERENCE`` and beat the others by ``MARK_MARGIN`` and
    ``MARK_RATIO``. Unlike a reading per frame pair this grows with the
    stretch's length, so a mark too faint to be seen in any one frame still
    counts. Per alias, pairs along which what is fixed on screen stands
    nearly still in harmonics 1-3 are left out of its sum (a static residue
    would otherwise add up along it: seen on the polar method).

    Parameters
    ----------
    angle_rad : ndarray, shape (n,)
        The resolved track, rad, counter-clockwise positive.
    marks : ndarray, complex, shape (n, n_radii, M)
        Each frame's moving pattern at ``harmonics`` (NaN rows: not sampled).
    harmonics : ndarray of int, shape (M,)
        None a multiple of 6.

    Returns
    -------
    confirmed, contradicted : ndarray of bool, shape (n,)
        Per sample: its stretch's best class is the track's own (0) / another.
    stretches : list of dict
        Per stretch judged: ``start``, ``stop`` (sample indices), ``coherence``
        (6 values, class j), ``best``.
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    n = a.size
    confirmed = np.zeros(n, bool)
    contradicted = np.zeros(n, bool)
    out: list[dict] = []
    mk = np.asarray(marks)
    if mk.ndim != 3 or mk.shape[0] != n or n < MARK_MIN_PAIRS:
        return confirmed, contradicted, out
    from .evidence import rotor_pattern  # (numpy and OpenCV only)

    harm = np.asarray(harmonics)
    sampled = np.isfinite(mk.real).all(axis=(1, 2)) & np.isfinite(a)
    inc = np.full(n, np.nan)
    inc[1:] = np.diff(a)
    seg = _stretches(a)
    sixty = np.pi / 3.0
    orders = np.arange(1, MARK_FIXED_ORDERS + 1)[:, None]
    energy = (np.abs(np.where(sampled[:, None, None], mk, 0)) ** 2).sum(axis=1)  # (n, M)
    for s_id in np.unique(seg):
        idx = np.flatnonzero((seg == s_id) & sampled)
        idx = idx[np.isfinite(inc[idx])]
        if idx.size < MARK_MIN_PAIRS:
            continue
        count = idx - idx[0]  # frame pairs since the stretch began: an alias adds 60 deg each
        summed = np.zeros((6, harm.size))  # per alias and harmonic: |sum|^2 over radii, and the frames' energy
        inco = np.zeros((6, harm.size))
        free_j = np.zeros(6, bool)
        for j in range(6):
            turn = inc[idx] + j * sixty
            drift = np.abs((orders * turn[None, :] + np.pi) % TWO_PI - np.pi)
            free = ~(drift < MARK_FIXED_RAD).any(axis=0)
            if free.sum() < MARK_MIN_PAIRS:
                continue
            pick = idx[free]
            free_j[j] = True
            summed[j] = (np.abs(rotor_pattern(mk[pick], a[pick] + j * sixty * count[free], harm)) ** 2).sum(axis=0)
            inco[j] = energy[pick].sum(axis=0)
        best, coh = _mark_decision(summed, inco, free_j, harm)
        decided = best is not None
        span = slice(int(idx[0]), int(idx[-1]) + 1)
        if decided:
            (confirmed if best == 0 else contradicted)[span] = True
        out.append(dict(id=int(s_id), start=span.start, stop=span.stop, coherence=[round(float(c), 2) for c in coh],
                        best=best))
    return confirmed, contradicted, out


def _mark_decision(summed: np.ndarray, inco: np.ndarray, free: np.ndarray, harm: np.ndarray):
    """The alias class the pattern picks, or None; and each class' coherence over all harmonics.

    Two classes ``b`` and ``k`` are told apart only by the harmonics ``q`` with
    ``q (b - k)`` not a multiple of 6 (180 deg per frame apart: the odd ones;
    120: those not multiples of 3): along ``b``, the rest of the pattern of a
    rotor that follows ``k`` adds up as well. So ``b`` wins only if, for every
    other class, its coherence on the harmonics that tell the two apart reaches
    ``MARK_COHERENCE`` and beats that class' own there by ``MARK_MARGIN`` and
    ``MARK_RATIO``. A class left out (what is fixed on screen stands still along
    it, e.g. the track of a rotor at rest) still has to be beaten this way: its
    coherence is unknown, but a rotor following it would leave those harmonics
    incoherent along ``b`` (seen: a stop-start's standstill "moved" by 180 deg per
    frame, because its even harmonics add up along that alias too).
    """

    def coherence(j, sel):
        e = inco[j, sel].sum()
        return float(summed[j, sel].sum() / e) if e > 0 else 0.0

    every = np.ones(harm.size, bool)
    total = np.array([coherence(j, every) if free[j] else 0.0 for j in range(6)])
    if not free.any():
        return None, total
    b = int(np.argmax(np.where(free, total, -np.inf)))
    for k in range(6):
        if k == b:
            continue
        tells = (harm * (b - k)) % 6 != 0
        cb = coherence(b, tells)
        ck = coherence(k, tells) if free[k] else 0.0
        if not (cb >= MARK_COHERENCE and cb - ck >= MARK_MARGIN and cb >= MARK_RATIO * ck):
            return None, total
    return b, total


def mark_realias(angle_rad: np.ndarray, marks: np.ndarray, harmonics: np.ndarray) -> tuple[np.ndarray, int]:
    """The track moved to the alias the once-per-turn pattern picks, stretch by stretch (:func:`mark_alias`).

    A stretch whose best class is ``j != 0`` turns ``j * 60 deg`` more per
    frame than tracked, modulo a whole turn per frame, which no image tells
    apart: of those the turn per frame nearest zero is taken (a fan at 5 rev/s
    filmed at 30 fps turns 60 deg per frame and looks still to a hexagon;
    seen on tuning draws, where continuity had followed the still-looking
    alias). Later samples keep the angle reached. Returns the new track and
    the number of stretches moved.
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    _c, _x, stretches = mark_alias(a, marks, harmonics)
    moves = [st for st in stretches if st["best"]]
    if not moves:
        return a, 0
    seg = _stretches(a)
    inc = np.zeros(a.size)
    inc[1:] = np.diff(a)
    extra = np.zeros(a.size)
    sixty = np.pi / 3.0
    for st in moves:
        sel = seg == st["id"]
        sel[0] = False  # frame 0 has no increment
        turn = float(np.nanmedian(inc[sel])) + st["best"] * sixty
        extra[sel] = st["best"] * sixty - TWO_PI * np.round(turn / TWO_PI)
    return a + np.cumsum(np.nan_to_num(extra)), len(moves)


def _vouched_by_continuity(angle: np.ndarray, vouched: np.ndarray, contradicted: np.ndarray) -> np.ndarray:
    """Spread a voucher along a stretch whose turn per frame never jumps by ``ALIAS_JUMP_RAD`` or more.

    A track changes from one alias to another only by a 60 deg jump of its
    turn per frame; along a stretch without such a jump the alias is the same
    throughout, so what the logo or the wobble vouches for in part of it holds
    for all of it, unless something contradicts it there.
    """
    out = vouched.copy()
    if angle.size < 3:
        return out
    seg = _stretches(angle)
    for s_id in np.unique(seg):
        sel = seg == s_id
        if vouched[sel].sum() >= MIN_VOUCHED and not contradicted[sel].any():
            out[sel] = True
    return out


def alias_doubt(angle_rad: np.ndarray, v_track: np.ndarray, v_wobble: np.ndarray, wobble_ok: np.ndarray,
                logo_angle_rad: np.ndarray, logo_seen: np.ndarray | None, lag0_rad: np.ndarray,
                aliases: np.ndarray, order: int = 50, marks: np.ndarray | None = None,
                harmonics: np.ndarray | None = None) -> np.ndarray:
    """Samples whose speed could be one of its aliases (60 deg per frame apart) for all the video tells.

    A hexagon, and the image of it, looks the same after a turn of +-60 deg,
    so the image's rotation cannot tell a speed from its aliases (seen: 3.3
    rev/s confirmed where 8.3 was true). A sample's alias must be vouched
    for by the logo (``LOGO_VOTES`` confident readings near it, mostly
    agreeing with the track: one reading the track then follows vouches for
    nothing) or by the centre's once-per-turn wobble (the Hilbert speed,
    which the hexagon's symmetry does not alias), directly or along a stretch
    without alias jumps (:func:`_vouched_by_continuity`). The image's
    non-six-fold pattern (:func:`alias_evidence`) only ever contradicts: a
    static residue favours the smaller of two turns, so it can make an alias
    look confirmed (seen on tuning draws: -16 deg per frame where -131 was
    true, 40 where 100 was). A slow-looking track needs a voucher too: it can
    be a fast one's alias. The doubt then covers the low-pass's length, as an
    alias step leaks through it.

    Parameters
    ----------
    angle_rad : ndarray, shape (n,)
        The resolved track (the logo-marked vertex), rad.
    v_track, v_wobble : ndarray, shape (n,)
        Low-passed speeds of the track and of the wobble, rev/s.
    wobble_ok : ndarray of bool, shape (n,)
        Where the wobble speed is valid on its own (not judged by the image).
    logo_angle_rad : ndarray, shape (n,)
        The logo's own reading of the vertex angle, rad (NaN: none).
    logo_seen : ndarray of bool, shape (n,), optional
        Confident logo readings.
    lag0_rad, aliases : ndarray, shapes (n,), (n, 6)
        The image's best rotation per frame pair and the non-six-fold
        correlation at its six aliases (:func:`engine.tacho.evidence.rotation_peaks`).
    order : int
        The IAS low-pass order.
    marks, harmonics : ndarray, optional
        The frames' moving pattern at non-six-fold harmonics: the once-per-turn
        test over whole stretches (:func:`mark_alias`) vouches or contradicts.
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    v = np.asarray(v_track, dtype=np.float64)
    n = a.size
    with np.errstate(invalid="ignore"):
        err = np.abs(np.asarray(v_wobble, dtype=np.float64) - v)
        vouched = wobble_ok & (err <= WOBBLE_AGREES * np.abs(v))
        contradicted = wobble_ok & (err > WOBBLE_CONTRADICTS * np.abs(v))
    inc = np.full(n, np.nan)
    inc[1:] = np.diff(a)
    by_mark = against_mark = np.zeros(n, bool)
    if marks is not None and harmonics is not None:
        by_mark, against_mark, _stretch = mark_alias(a, marks, harmonics)
    # the per-pair reading is the weaker (a static residue biases it): where a whole stretch's
    # once-per-turn pattern has decided, it has the last word
    contradicted |= alias_evidence(inc, lag0_rad, aliases, order)[1] & ~(by_mark | against_mark)
    vouched |= by_mark
    contradicted |= against_mark
    win = _window(order, n)
    if logo_seen is not None:
        raw = np.asarray(logo_angle_rad, dtype=np.float64)
        seen = logo_seen & np.isfinite(raw) & np.isfinite(a)
        off = np.abs((np.nan_to_num(a) - np.nan_to_num(raw) + np.pi) % TWO_PI - np.pi)
        agree = _convolve_same((seen & (off < np.pi / 6)).astype(float), win)
        disagree = _convolve_same((seen & (off >= np.pi / 6)).astype(float), win)
        vouched |= (agree >= LOGO_VOTES) & (agree > 2 * disagree)
    vouched = _vouched_by_continuity(a, vouched, contradicted)
    return _convolve_same((~vouched | contradicted).astype(float), win) > 0
