"""Non-GA comparison baseline: angle by circular correlation of intensity profiles.

For benchmarking only; the product's tracking path never calls this module.

Per frame, the grey (BT.601 luminance) image is sampled bilinearly on a polar
grid about a fixed centre (``n_bins`` angles x a few radii between ``r_min_px``
and ``r_max_px``) and averaged over the radii into an angular intensity
profile. Each profile is circularly cross-correlated (FFT) with the first
frame's; the correlation peak, refined below a bin by a parabola through the
peak and its two neighbours, is the rotation since the first frame mod 2 pi.
The per-frame angles are unwrapped with a constant-velocity prediction (the
2 pi multiple nearest the extrapolated angle is taken), so rotations up to
half a turn per frame are followed as long as the speed changes slowly.

The IAS uses the product's own central differencing and zero-phase FIR
low-pass (:func:`engine.tacho.ias.ias_differencing`, :func:`engine.tacho.ias.lowpass`).

By default the mean profile over the whole video is subtracted first, so
what does not turn (a fixed highlight, a light gradient) is not correlated.

Known limits (this is a deliberately simple reference): the centre is fixed
and must be close to the rotation axis (at 720p a 0.6-0.8 px error without the
static-profile removal already makes a third of the frames confuse "8.8" with
"JD", 180 deg), the reference is the first frame only (no template update),
the radial mean of the profile needs logos of several px (at 240p it fails),
a strong highlight on the screw head together with faint logos still defeats
it (the logos no longer dominate the turning part of the profile), and
rotations near 180 deg per frame are ambiguous.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError
from .ias import ias_differencing, lowpass
from .video import crop_for, iter_frames, probe

TWO_PI = 2.0 * np.pi


@dataclass
class BaselineResult:
    """Output of :func:`track_baseline`.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Time each angle refers to, s: the frame's presentation time plus the
        rolling-shutter delay of the centre row (``readout_s * cy / height``).
    angle_rad : ndarray, shape (n,)
        Unwrapped rotation since the first frame, rad, counter-clockwise
        positive as seen in the video; ``angle_rad[0] == 0``.
    rev_per_s : ndarray, shape (n,)
        IAS, rev/s: central differences, then the zero-phase FIR low-pass.
    rev_per_s_raw : ndarray, shape (n,)
        Central differences before the low-pass, rev/s.
    peak : ndarray, shape (n,)
        Normalised correlation peak (1 = profile identical to the first one).
    elapsed_s : float
        Wall time of the whole run, s.
    """

    t_s: np.ndarray
    angle_rad: np.ndarray
    rev_per_s: np.ndarray
    rev_per_s_raw: np.ndarray
    peak: np.ndarray
    elapsed_s: float = 0.0


def polar_maps(cx: float, cy: float, r_min_px: float, r_max_px: float, n_bins: int = 720,
               n_radii: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps of a polar grid about ``(cx, cy)`` (image px).

    Row ``i`` is radius ``r_i`` (``n_radii`` evenly from ``r_min_px`` to
    ``r_max_px``, default about one per px), column ``k`` the angle
    ``2 pi k / n_bins`` counter-clockwise from +x with the image y axis down:
    ``x = cx + r cos(phi)``, ``y = cy - r sin(phi)``.

    Returns
    -------
    map_x, map_y : ndarray, shape (n_radii, n_bins), float32
    """
    if n_radii is None:
        n_radii = max(3, int(round(r_max_px - r_min_px)) + 1)
    r = np.linspace(r_min_px, r_max_px, n_radii)[:, None]
    phi = TWO_PI * np.arange(n_bins)[None, :] / n_bins
    return (cx + r * np.cos(phi)).astype(np.float32), (cy - r * np.sin(phi)).astype(np.float32)


def angular_profile(gray: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Mean over the radii of the bilinearly sampled image, mean removed.

    Returns
    -------
    ndarray, shape (n_bins,), float64
    """
    polar = cv2.remap(gray, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    p = polar.mean(axis=0, dtype=np.float64)
    return p - p.mean()


def correlate_shift(profile: np.ndarray, ref_fft: np.ndarray, ref_norm: float) -> tuple[float, float]:
    """Circular shift of ``profile`` against the reference, in bins, and the peak.

    ``c[m] = sum_k profile[k + m] * ref[k]`` is computed by FFT; a pattern turned
    counter-clockwise by ``d`` bins peaks at ``m = d``. The integer peak is
    refined by the vertex of a parabola through it and its neighbours.

    Returns
    -------
    shift_bins : float in [0, n_bins)
    peak : float
        ``c`` at the integer peak over ``|profile| * |ref|`` (in [-1, 1]).
    """
    n = profile.size
    c = np.fft.irfft(np.fft.rfft(profile) * np.conj(ref_fft), n)
    m = int(np.argmax(c))
    y0, y1, y2 = c[(m - 1) % n], c[m], c[(m + 1) % n]
    den = y0 - 2.0 * y1 + y2
    frac = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    norm = float(np.linalg.norm(profile)) * ref_norm
    return (m + frac) % n, (float(y1) / norm if norm > 0 else 0.0)


def unwrap_predicted(t_s: np.ndarray, wrapped: np.ndarray, history: int = 5) -> np.ndarray:
    """Unwrap angles (rad, known mod 2 pi) with a constant-velocity prediction.

    Each angle gets the 2 pi multiple that puts it nearest to the previous
    angle extrapolated with the median speed of the last ``history`` steps
    (real time steps); the second frame is predicted at the first frame's
    angle. The median keeps one wrong correlation peak (e.g. a 180 deg
    confusion) from derailing the speed used for all later frames.
    """
    t = np.asarray(t_s, dtype=np.float64)
    w = np.asarray(wrapped, dtype=np.float64)
    out = np.empty_like(w)
    if w.size == 0:
        return out
    out[0] = w[0]
    speeds: list[float] = []
    for k in range(1, w.size):
        pred = out[k - 1]
        if speeds:
            pred += float(np.median(speeds[-history:])) * (t[k] - t[k - 1])
        out[k] = w[k] + TWO_PI * np.round((pred - w[k]) / TWO_PI)
        if t[k] > t[k - 1]:
            speeds.append((out[k] - out[k - 1]) / (t[k] - t[k - 1]))
    return out


def track_baseline(
    path: str,
    center_x: float,
    center_y: float,
    r_min_px: float,
    r_max_px: float,
    n_bins: int = 720,
    readout_s: float = 0.0,
    lowpass_order: int = 50,
    lowpass_cutoff: float = 0.1,
    max_frames: int | None = None,
    remove_static: bool = True,
) -> BaselineResult:
    """Angle and IAS of a video by correlating angular intensity profiles.

    Parameters
    ----------
    path : str
        Video file.
    center_x, center_y : float
        Rotation centre, full-frame px (pixel centres at integers).
    r_min_px, r_max_px : float
        Radius range of the profile, px, e.g. 0.3 and 0.9 times the screw
        head's circumradius.
    n_bins : int
        Angular bins of the profile (720 = 0.5 deg).
    readout_s : float
        Rolling-shutter readout of a full frame, s; the angle is assigned to
        the exposure time of the centre row.
    lowpass_order, lowpass_cutoff : int, float
        FIR low-pass of the IAS, as in :class:`engine.tacho.models.TrackParams`.
    max_frames : int, optional
        Use only the first frames.
    remove_static : bool
        Subtract the mean profile over all frames before correlating: what
        does not turn (a fixed highlight, the light gradient, the profile
        change due to a centre off the axis by the wobble) then does not pull
        the correlation peak towards zero rotation. Needs a few turns in the
        video to be effective; the profiles (``n_bins`` floats per frame)
        are kept in memory.

    Returns
    -------
    BaselineResult

    Raises
    ------
    InputError
        Bad radii, a centre outside the frame, or fewer than 3 frames.
    """
    t0 = time.perf_counter()
    if not (0.0 <= r_min_px < r_max_px):
        raise InputError(f"baseline radii must satisfy 0 <= r_min < r_max, got {r_min_px}, {r_max_px}")
    if n_bins < 16:
        raise InputError(f"baseline needs at least 16 angular bins, got {n_bins}")
    info = probe(path)
    if not (0 <= center_x < info.width and 0 <= center_y < info.height):
        raise InputError(f"center {center_x:g},{center_y:g} lies outside the {info.width}x{info.height} frame")
    size = 2 * int(np.ceil(r_max_px)) + 5
    crop = crop_for(center_x, center_y, size, info.width, info.height)
    map_x, map_y = polar_maps(center_x - crop.x0, center_y - crop.y0, r_min_px, r_max_px, n_bins)
    times, profiles = [], []
    for fr in iter_frames(path, crop=crop, stop=max_frames):
        times.append(fr.t_s)
        profiles.append(angular_profile(fr.image, map_x, map_y))
    if len(times) < 3:
        raise InputError(f"{path}: only {len(times)} decodable frames; at least 3 are needed")
    prof = np.asarray(profiles)
    if remove_static:
        prof = prof - prof.mean(axis=0)
    ref_fft, ref_norm = np.fft.rfft(prof[0]), float(np.linalg.norm(prof[0]))
    shifts, peaks = np.array([correlate_shift(p, ref_fft, ref_norm) for p in prof]).T
    t = np.asarray(times) + readout_s * center_y / info.height
    wrapped = (TWO_PI / n_bins) * np.asarray(shifts)
    wrapped = (wrapped + np.pi) % TWO_PI - np.pi
    # the first frame against itself is 0 by definition (its own correlation's
    # interpolated peak can come out a rounding error off, e.g. 4e-16 with numpy 2.4)
    wrapped[0] = 0.0
    angle = unwrap_predicted(t, wrapped)
    raw = ias_differencing(t, angle)
    ias = lowpass(raw, lowpass_order, lowpass_cutoff)
    return BaselineResult(t_s=t, angle_rad=angle, rev_per_s=ias, rev_per_s_raw=raw,
                          peak=np.asarray(peaks), elapsed_s=time.perf_counter() - t0)
