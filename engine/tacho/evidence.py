"""Per-frame evidence that needs no hexagon model: the image's own rotation.

What a pool worker computes next to the template fits, so that the parent can
check them against the image (:mod:`engine.tacho.quality`):

* :class:`PolarSampler` unwraps an annulus of the ROI about its centre (the
  rotation axis) into a radius x angle image;
* :func:`rotation_peaks` correlates consecutive polar images of a block of
  frames (static scene removed: the block's mean polar image, which holds
  what does not turn, a fixed highlight or a light gradient) and returns the
  strongest circular-correlation peaks per frame pair, i.e. the rotations
  between the frames that the image itself supports;
* :func:`hexagon_shape` measures whether a fitted hexagon is a hexagon in
  the image at all: the radius of the image's strongest edge per direction
  around the fit, correlated with a hexagon's outline at the fitted rotation
  (a round hub cap, noise or a blade pattern do not follow it, a hexagonal
  nut or screw head does, even blurred by the rotation).

Only numpy, scipy.fft and OpenCV: a worker imports this with the tracker.
Angles are radians, counter-clockwise positive as seen in the video.
"""

from __future__ import annotations

import cv2
import numpy as np
import scipy.fft as _fft  # pocketfft that keeps float32 (numpy's took 5x as long on a block of polar images)

TWO_PI = 2.0 * np.pi
N_PEAKS = 4  # correlation peaks kept per frame pair
UPSAMPLE = 4  # correlation evaluated at a quarter of an angular bin
BLOCK_FRAMES = 240  # frames whose mean polar image is the static scene (aligned to multiples)
#: angular harmonics of the moving pattern kept per frame for the once-per-turn test of the hexagon's
#: aliases (:func:`engine.tacho.quality.mark_alias`): every one a hexagon does not put there (multiples
#: of 6), up to what a thin logo stroke at the head's radius still carries
MARK_HARMONICS = np.array([q for q in range(1, 18) if q % 6])


class PolarSampler:
    """Radius x angle samples of a square ROI about its centre.

    Parameters
    ----------
    size : int
        ROI side, px.
    n_bins : int
        Angular bins over the full turn (720: 0.5 deg).
    n_radii : int
        Radii, evenly from ``r_lo`` to ``r_hi`` times the ROI half side.
    """

    def __init__(self, size: int, n_bins: int = 720, n_radii: int = 16, r_lo: float = 0.12, r_hi: float = 0.95,
                 center: tuple[float, float] | None = None):
        # ``center``: the rotation axis in ROI px, when known better than the ROI's middle
        cx, cy = ((size - 1) / 2.0, (size - 1) / 2.0) if center is None else (float(center[0]), float(center[1]))
        half = size / 2.0
        r = np.linspace(r_lo * half, r_hi * half, n_radii)[:, None]
        phi = TWO_PI * np.arange(n_bins)[None, :] / n_bins
        self.center = (cx, cy)
        self.map_x = (cx + r * np.cos(phi)).astype(np.float32)
        self.map_y = (cy - r * np.sin(phi)).astype(np.float32)
        # arc length per bin grows with the radius: weight rows by it so that
        # every px of the annulus counts about equally
        self.row_weight = np.sqrt(r[:, 0] / r[-1, 0]).astype(np.float32)[:, None]
        self.n_bins = n_bins

    def sample(self, gray: np.ndarray, center: tuple[float, float] | None = None) -> np.ndarray:
        """Polar image, shape ``(n_radii, n_bins)``, float32; about ``center`` (px) if given, else
        about the centre the sampler was made with."""
        mx, my = self.map_x, self.map_y
        if center is not None:
            mx = mx + np.float32(center[0] - self.center[0])
            my = my + np.float32(center[1] - self.center[1])
        p = cv2.remap(gray, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return p * self.row_weight


def _peaks(c: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` highest local maxima of each row of circular sequences, sub-bin by a parabola.

    ``c`` has shape ``(m, n)``; returns lags in rad ``[0, 2 pi)`` and heights, ``(m, k)`` each, best
    first, NaN where a row has fewer maxima.
    """
    m, n = c.shape
    left, right = np.roll(c, 1, axis=1), np.roll(c, -1, axis=1)
    is_max = (c > left) & (c >= right)
    score = np.where(is_max, c, -np.inf)
    top = np.argsort(-score, axis=1, kind="stable")[:, :k]
    rows = np.arange(m)[:, None]
    y0, y1, y2 = left[rows, top], c[rows, top], right[rows, top]
    den = y0 - 2.0 * y1 + y2
    frac = np.where(den < 0, 0.5 * (y0 - y2) / np.where(den < 0, den, -1.0), 0.0)
    ok = np.isfinite(score[rows, top])
    lags = np.where(ok, ((top + frac) % n) * (TWO_PI / n), np.nan)
    heights = np.where(ok, y1 - 0.25 * (y0 - y2) * frac, np.nan)
    return lags, heights


def rotation_peaks(polar: np.ndarray, k: int = N_PEAKS, with_aliases: bool = False, with_static: bool = False):
    """Rotation between consecutive frames supported by the image.

    Parameters
    ----------
    polar : ndarray, shape (n, n_radii, n_bins)
        Polar images of consecutive frames (one block: its mean over the
        frames is taken as the static scene and removed).
    k : int
        Peaks kept per pair.

    Returns
    -------
    lag_rad : ndarray, shape (n, k)
        Rotation from frame ``i - 1`` to frame ``i``, rad in ``[0, 2 pi)``,
        counter-clockwise positive, best peak first; row 0 is NaN.
    height : ndarray, shape (n, k)
        Normalised correlation at each peak (1: the turned image equals the
        previous one); NaN where there is no peak.
    aliases : ndarray, shape (n, 6)
        Only with ``with_aliases``: the correlation of what is not six-fold in
        the pattern (every harmonic but multiples of 6: a logo, marks, an odd
        number of blades) at the best peak's lag plus ``j * 60 deg``; a
        hexagon looks the same at all six, these tell them apart.
    static : ndarray, shape (n_radii, n_bins)
        Only with ``with_static`` (and ``with_aliases``): the static scene removed.
    """
    n = polar.shape[0]
    lags = np.full((n, k), np.nan)
    heights = np.full((n, k), np.nan)
    if n < 2:
        if with_aliases:
            nan6 = np.full((n, 6), np.nan)
            return (lags, heights, nan6, polar.mean(axis=0, dtype=np.float64)) if with_static else (lags, heights, nan6)
        return lags, heights
    static = polar.mean(axis=0, dtype=np.float64)
    lags, heights = _correlate(polar, static, k)
    # The plain mean holds some of the turning pattern where the block turned
    # unevenly (a run-up from standstill: the slow first frames weigh as much
    # as the fast ones), and what is left of it pulls every peak towards zero.
    # Weighing each frame by the angle it stands for (its rotation from the
    # one before) makes the turning part average out over whole turns.
    step = np.abs((np.nan_to_num(lags[:, 0], nan=0.0) + np.pi) % TWO_PI - np.pi)
    step[0] = step[1] if n > 1 else 0.0
    if step.sum() > 0 and step.max() > 1.5 * np.median(step) + 1e-9:
        w = step / step.sum()
        static = np.tensordot(w, polar.astype(np.float64), axes=(0, 0))
        lags, heights = _correlate(polar, static, k)
    if with_aliases:
        aliases = _alias_scores(polar, static, lags[:, 0])
        return (lags, heights, aliases, static) if with_static else (lags, heights, aliases)
    return lags, heights


def _alias_scores(polar: np.ndarray, static: np.ndarray, lag0: np.ndarray) -> np.ndarray:
    """Correlation of the non-six-fold pattern between consecutive frames at ``lag0 + j * 60 deg``."""
    n, _, n_bins = polar.shape
    out = np.full((n, 6), np.nan)
    moving = polar.astype(np.float32) - static.astype(np.float32)
    spec = _fft.rfft(moving, axis=2)
    spec[:, :, ::6] = 0.0  # the mean and every sixth harmonic: what a hexagon (or 6, 12 blades) puts there
    energy = (np.abs(spec) ** 2).sum(axis=(1, 2))
    c = _fft.irfft((spec[1:] * np.conj(spec[:-1])).sum(axis=1), UPSAMPLE * n_bins, axis=1)
    norm = np.sqrt(energy[1:] * energy[:-1])
    good = (norm > 1e-12) & np.isfinite(lag0[1:])
    m = UPSAMPLE * n_bins
    c = c * m / np.where(good, norm, 1.0)[:, None]  # the same scale for all six lags of a pair
    idx = np.round((np.nan_to_num(lag0[1:])[:, None] + np.arange(6)[None, :] * (np.pi / 3)) / TWO_PI * m)
    vals = np.take_along_axis(c, idx.astype(np.int64) % m, axis=1)
    out[1:][good] = vals[good]
    return out


def _correlate(polar: np.ndarray, static: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    n = polar.shape[0]
    lags = np.full((n, k), np.nan)
    heights = np.full((n, k), np.nan)
    moving = polar.astype(np.float32) - static.astype(np.float32)
    spec = _fft.rfft(moving, axis=2)
    energy = np.einsum("ijk,ijk->i", moving, moving, dtype=np.float64)
    n_bins = polar.shape[2]
    # c[m] = sum over radii and angles of cur(phi + m) prev(phi): a pattern
    # turned counter-clockwise by d bins peaks at m = d
    # zero-padded (x UPSAMPLE): the band-limited correlation between the bins, so
    # that the parabola through the peak does not lock onto whole bins
    c = _fft.irfft((spec[1:] * np.conj(spec[:-1])).sum(axis=1), UPSAMPLE * n_bins, axis=1) * UPSAMPLE
    norm = np.sqrt(energy[1:] * energy[:-1])
    good = norm > 1e-12
    c = c / np.where(good, norm, 1.0)[:, None]
    # What is fixed on screen and multiplies the turning pattern (a light gradient, a highlight that
    # saturates part of the head, an arc of the annulus where nothing turns) makes the correlation
    # fall off with the lag as the envelope's own overlap with itself does, and pulls every peak
    # towards 0 (seen: 2 % slow at 43 deg/frame, and the right track unconfirmed). The peaks are
    # found with that overlap divided out; their heights stay the plain correlation there.
    env = _envelope_overlap(moving)
    lg, ht = _peaks((c / env[None, :]).astype(np.float64), k)
    at = np.round(np.nan_to_num(lg) * (c.shape[1] / TWO_PI)).astype(np.int64) % c.shape[1]
    ht = ht * env[at]
    lags[1:][good], heights[1:][good] = lg[good], ht[good]
    return lags, heights


#: the envelope's overlap is not divided out below this fraction of its value at lag 0
ENVELOPE_FLOOR = 0.2


def _envelope_overlap(moving: np.ndarray) -> np.ndarray:
    """How much of the moving pattern's envelope overlaps itself turned by each lag, 1 at lag 0.

    ``moving``: polar images with the static scene removed, ``(n, radii, bins)``.
    The envelope is each bin's standard deviation over the frames (where the
    image changes, and how much); its circular autocorrelation, summed over
    radii, on the correlation's lag grid (``UPSAMPLE`` per bin), floored at
    :data:`ENVELOPE_FLOOR`.
    """
    n_bins = moving.shape[2]
    s = moving.std(axis=0, dtype=np.float64)
    spec = np.fft.rfft(s, axis=1)
    o = np.fft.irfft((spec * np.conj(spec)).sum(axis=0), UPSAMPLE * n_bins)
    if not o[0] > 0:
        return np.ones(UPSAMPLE * n_bins)
    return np.maximum(o / o[0], ENVELOPE_FLOOR)


class RotationEvidence:
    """Collects polar images per block of frames and yields their rotation peaks.

    Blocks are ``[b * BLOCK_FRAMES, (b + 1) * BLOCK_FRAMES)`` by absolute frame
    index, so a frame's evidence depends only on the frames of its block (and
    its predecessor), never on where a worker's chunk started.

    A frame given the centre its fit saw (``add``'s ``center``) is also
    sampled about that, for a second measure of the rotation: a hand-held
    camera moves the whole picture, and about a fixed point the rotor then
    seems to turn by what the shift does to its pattern (2 px RMS of shake at
    720p left 80 % of a right track unconfirmed). Everything else (the peaks
    that settle the hexagon's sector, the aliases, the once-per-turn marks)
    stays about the fixed axis: the fitted centres' own scatter moved the best
    peak to the wrong sector, and the axis' wobble about the fixed point is
    itself a once-per-turn mark.
    """

    def __init__(self, size: int, center: tuple[float, float] | None = None):
        self.sampler = PolarSampler(size, center=center)
        self.block: int | None = None
        self.frames: list[int] = []
        self.polar: list[np.ndarray] = []
        self.seen: list[np.ndarray] = []  # about each frame's seen centre (the fixed one where none)
        self.before: tuple | None = None  # the last frame of the previous block: (index, fixed, seen)
        self.out: dict[int, tuple] = {}

    def add(self, index: int, gray: np.ndarray, center: tuple[float, float] | None = None) -> None:
        """Frame ``index``; ``center`` (px): where the frame's fit saw the axis (None: not seen)."""
        b = index // BLOCK_FRAMES
        if self.block is not None and b != self.block:
            self._flush()
        if self.block != b:
            self.block = b
        self.frames.append(index)
        fixed = self.sampler.sample(gray)
        self.polar.append(fixed)
        self.seen.append(fixed if center is None else self.sampler.sample(gray, center))

    def _flush(self) -> None:
        if not self.frames:
            return
        stack = np.stack(self.polar)
        # the predecessor of the block's first frame is judged against this
        # block's static scene too (its own block may not be known here)
        lead = self.before is not None and self.before[0] == self.frames[0] - 1
        if lead:
            stack = np.concatenate([self.before[1][None], stack])
        lags, heights, aliases, static = rotation_peaks(stack, with_aliases=True, with_static=True)
        if lead:
            lags, heights, aliases = lags[1:], heights[1:], aliases[1:]
        if all(a is b for a, b in zip(self.seen, self.polar)):
            lags_seen, heights_seen = lags, heights
        else:
            seen = np.stack(self.seen)
            if lead:
                seen = np.concatenate([self.before[2][None], seen])
            lags_seen, heights_seen = rotation_peaks(seen)
            if lead:
                lags_seen, heights_seen = lags_seen[1:], heights_seen[1:]
        # each frame's moving pattern (its own block's static scene removed) at the mark harmonics
        own = np.stack(self.polar).astype(np.float32) - static.astype(np.float32)
        marks = _fft.rfft(own, axis=2)[:, :, MARK_HARMONICS].astype(np.complex64) / np.float32(own.shape[2])
        for j, idx in enumerate(self.frames):
            self.out[idx] = (lags[j], heights[j], aliases[j], marks[j], lags_seen[j], heights_seen[j])
        self.before = (self.frames[-1], self.polar[-1], self.seen[-1])
        self.frames, self.polar, self.seen = [], [], []

    def finish(self) -> dict[int, tuple]:
        """Flush the last block; ``{frame index: (lag_rad (k,), height (k,), aliases (6,), marks, lag_rad_seen (k,),
        height_seen (k,))}`` (the last two about each frame's seen centre).

        ``marks``: complex64, shape ``(n_radii, len(MARK_HARMONICS))``, the
        frame's moving pattern at :data:`MARK_HARMONICS` (harmonic ``m`` of a
        pattern turned counter-clockwise by ``theta`` carries ``exp(-1j m theta)``).
        """
        self._flush()
        return self.out


#: angular harmonics of a hexagon (every sixth): what :class:`SixfoldSampler` keeps
SIX_HARMONICS = np.array([6, 12, 18, 24])
SIX_RADII = np.linspace(0.05, 0.95, 32)  # radii sampled, fractions of the ROI half side
SIX_BINS = 360  # 1 deg: ample for harmonic 24


class SixfoldSampler:
    """The six-fold part of the ROI's angular pattern per radius, about the rotation axis.

    What :func:`engine.tacho.sixfold.sixfold_angles` turns into the hexagon's
    rotation mod 60 deg without any binarisation: harmonic ``m`` of a pattern
    turned counter-clockwise by ``theta`` carries ``exp(-1j m theta)``.
    ``sample`` returns complex64, shape ``(len(SIX_RADII), len(SIX_HARMONICS))``.
    """

    def __init__(self, size: int, center: tuple[float, float] | None = None):
        cx, cy = ((size - 1) / 2.0, (size - 1) / 2.0) if center is None else (float(center[0]), float(center[1]))
        r = (SIX_RADII * size / 2.0)[:, None]
        phi = TWO_PI * np.arange(SIX_BINS)[None, :] / SIX_BINS
        self.map_x = (cx + r * np.cos(phi)).astype(np.float32)
        self.map_y = (cy - r * np.sin(phi)).astype(np.float32)
        self.radii_px = r[:, 0].astype(np.float64)

    def sample(self, gray: np.ndarray) -> np.ndarray:
        p = cv2.remap(gray, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return np.fft.rfft(p, axis=1)[:, SIX_HARMONICS].astype(np.complex64)


_SHAPE_BINS = 180
_SHAPE_RADII = np.linspace(0.72, 1.2, 25)


def _circles(x: float, y: float, r: float, radii: np.ndarray):
    """Directions (``_SHAPE_BINS``, ccw) and remap coordinates of circles of ``radii * r`` about ``(x, y)``."""
    phi = TWO_PI * np.arange(_SHAPE_BINS) / _SHAPE_BINS
    rr = r * radii[:, None]
    return phi, (x + rr * np.cos(phi)[None]).astype(np.float32), (y - rr * np.sin(phi)[None]).astype(np.float32)


def _from_edge_middle(phi: np.ndarray, theta: float) -> np.ndarray:
    """Angle of each direction from the nearest edge middle of a hexagon with vertices at ``theta``."""
    return (phi - theta) % (np.pi / 3) - np.pi / 6


def hexagon_shape(gray: np.ndarray, hexagon) -> float:
    """Correlation of the outline's radius with a hexagon's, around the fitted centre (-1..1).

    Per direction, the radius of the strongest radial edge between 0.72 and
    1.2 ``r`` is found; a hexagon's outline runs from its apothem (edge
    middles) to ``r`` (corners) with the fitted rotation. The correlation of
    the two over the turn keeps its sign and size under rotational motion
    blur (which flattens the corners but not their directions), where edge
    strength alone cannot tell a smeared hexagon from a circle. About 0 for a
    circle or noise, 0.5-0.95 for a hexagon. NaN without a fit.
    """
    if hexagon is None or not hexagon[2] > 2.0:
        return float("nan")
    x, y, r, theta = hexagon
    phi, mx, my = _circles(x, y, r, _SHAPE_RADII)
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    polar = cv2.remap(g, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    edge = np.abs(np.diff(polar, axis=0))
    if not edge.max() > 1e-6:
        return 0.0
    measured = r * 0.5 * (_SHAPE_RADII[1:] + _SHAPE_RADII[:-1])[np.argmax(edge, axis=0)]
    expected = r * np.cos(np.pi / 6) / np.cos(_from_edge_middle(phi, theta))
    m = measured - measured.mean()
    e = expected - expected.mean()
    den = float(np.sqrt((m * m).sum() * (e * e).sum()))
    return float((m * e).sum() / den) if den > 0 else 0.0


_EDGE_RADII = np.linspace(0.8, 1.05, 11)


def hexagon_edges(gray: np.ndarray, hexagon) -> float:
    """Correlation of the image's edge strength with the fitted hexagon's outline, circles removed (-1..1).

    The gradient magnitude is sampled on circles from 0.8 to 1.05 ``r``
    around the fit; each circle's mean is removed (a round groove, washer or
    rim: as strong at every angle), and what is left is correlated with
    where the fitted outline crosses that circle (near the apothem at the
    edge middles, near ``r`` at the corners). Complements
    :func:`hexagon_shape`, which takes the strongest edge per direction and
    so sees the circle when a groove or a washer's edge is stronger than the
    head's. About 0 for a round hub, noise or blades; 0.4-0.95 for a head.
    """
    if hexagon is None or not hexagon[2] > 2.0:
        return float("nan")
    x, y, r, theta = hexagon
    phi, mx, my = _circles(x, y, r, _EDGE_RADII)
    # only the neighbourhood of the outline is filtered
    x0, y0 = max(0, int(x - 1.2 * r) - 3), max(0, int(y - 1.2 * r) - 3)
    x1, y1 = min(gray.shape[1], int(x + 1.2 * r) + 4), min(gray.shape[0], int(y + 1.2 * r) + 4)
    if x1 - x0 < 5 or y1 - y0 < 5:
        return float("nan")
    g = cv2.GaussianBlur(gray[y0:y1, x0:x1].astype(np.float32), (0, 0), 1.0)
    mag = cv2.magnitude(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3))
    e = cv2.remap(mag, mx - x0, my - y0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    outline = np.cos(np.pi / 6) / np.cos(_from_edge_middle(phi, theta))  # the outline's radius, fraction of r
    model = np.exp(-0.5 * ((_EDGE_RADII[:, None] - outline[None, :]) / 0.04) ** 2)
    m = model - model.mean(axis=1, keepdims=True)
    ee = e - e.mean(axis=1, keepdims=True)
    den = float(np.sqrt((m * m).sum() * (ee * ee).sum()))
    return float((m * ee).sum() / den) if den > 0 else 0.0


def hexagon_seen(gray: np.ndarray, hexagon) -> float:
    """How clearly the image shows the fitted hexagon: the better of :func:`hexagon_shape` and :func:`hexagon_edges`."""
    values = [v for v in (hexagon_shape(gray, hexagon), hexagon_edges(gray, hexagon)) if np.isfinite(v)]
    # rounded: OpenCV's filters differ in the last bits between a pool worker and
    # the parent, and a result must not depend on where a chunk ran
    return round(max(values), 6) if values else float("nan")


# --- the general rotation measurement (engine.tacho.polar) ------------------------
#
# The polar method measures any rotor from the image alone. The functions below
# work on the angular spectra of an annulus (``np.fft.rfft`` along the angle of
# the polar images: harmonic ``m`` of a pattern turned counter-clockwise by
# ``theta`` carries the factor ``exp(-1j m theta)``) and know nothing of
# hexagons; they leave the functions above as they are.


def plane_to_image(tilt_deg: float, axis_deg: float) -> np.ndarray:
    """The 2 x 2 map (image x, y px) of a rotor's plane seen at ``tilt_deg`` about an axis ``axis_deg``
    from the image's x axis (orthographic: the plane foreshortened by ``cos(tilt)`` across the axis).
    Symmetric, and the identity for no tilt."""
    psi = np.radians(axis_deg)
    c, s = np.cos(psi), np.sin(psi)
    rot = np.array([[c, -s], [s, c]])
    return rot @ np.diag([1.0, np.cos(np.radians(tilt_deg))]) @ rot.T


class AnnulusSampler(PolarSampler):
    """Radius x angle samples of an annulus about any (fractional, movable) centre.

    Parameters
    ----------
    radii : array of float
        Sample radii, px, ascending.
    n_bins : int
        Angular bins over the full turn.
    center : tuple of float
        Centre in the sampled image's px; :meth:`sample_at` moves it.
    tilt : tuple of float, optional
        ``(tilt_deg, axis_deg)``: the rotor's plane seen obliquely, as :func:`~engine.tacho.roi.rotor_tilt`
        finds it. A circle of radius ``r`` in its plane is an ellipse in the image, ``r`` along the
        axis (``axis_deg`` from the image's x axis towards its y axis) and ``r cos(tilt)`` across it;
        the samples lie on those ellipses, so that a turn of the rotor is a shift along ``phi``.
    """

    def __init__(self, radii, n_bins: int = 720, center: tuple[float, float] = (0.0, 0.0),
                 tilt: tuple[float, float] | None = None):
        r = np.asarray(radii, dtype=np.float64)[:, None]
        phi = TWO_PI * np.arange(n_bins)[None, :] / n_bins
        self.radii = r[:, 0].copy()
        dx, dy = r * np.cos(phi), -r * np.sin(phi)
        self.tilt = None if tilt is None or not tilt[0] else (float(tilt[0]), float(tilt[1]))
        if self.tilt is not None:
            m = plane_to_image(*self.tilt)
            dx, dy = m[0, 0] * dx + m[0, 1] * dy, m[1, 0] * dx + m[1, 1] * dy
        self._dx = dx.astype(np.float32)
        self._dy = dy.astype(np.float32)
        # as PolarSampler: rows weighted so that every px of the annulus counts about equally
        self.row_weight = np.sqrt(r[:, 0] / r.max()).astype(np.float32)[:, None]
        self.n_bins = int(n_bins)
        self.center = None
        self._taps = None  # (image shape and row stride, tap indices, tap weights) of the last image sampled
        self._move(float(center[0]), float(center[1]))

    def _move(self, cx: float, cy: float) -> None:
        if self.center != (cx, cy):
            self.center = (cx, cy)
            self.map_x = self._dx + np.float32(cx)
            self.map_y = self._dy + np.float32(cy)
            self._taps = None

    def sample_at(self, gray: np.ndarray, cx: float, cy: float) -> np.ndarray:
        """Polar image about ``(cx, cy)``, shape ``(n_radii, n_bins)``, float32."""
        self._move(float(cx), float(cy))
        return self.sample(gray)

    def sample(self, gray: np.ndarray, center=None, weighted: bool = True) -> np.ndarray:
        """Polar image, shape ``(n_radii, n_bins)``, float32: the image bilinearly interpolated at
        the samples (a sample past its edge takes the edge's pixels, as ``BORDER_REPLICATE``),
        times the row weights unless ``weighted`` is False. A ``uint8`` image (a decoder's Y
        plane) is read as ``value / 255``, as :func:`~engine.tacho.video.iter_frames` scales it.

        Only the pixels the samples touch are read and converted (at 24 radii about a tenth of
        the annulus' bounding square), not the whole image: converting a 1080p crop to float and
        remapping it cost about 0.9 CPU ms a frame while decoders ran beside it. ``center`` is not
        taken here (:meth:`sample_at` moves the centre).
        """
        if center is not None:
            raise TypeError("AnnulusSampler.sample takes no center: use sample_at")
        img = gray if gray.ndim == 2 and gray.strides[1] == gray.itemsize and gray.strides[0] > 0 \
            else np.ascontiguousarray(gray)
        h, w = img.shape
        row = img.strides[0] // img.itemsize
        if img.strides[0] % img.itemsize:  # (rows not a whole number of elements apart)
            img = np.ascontiguousarray(img)
            row = w
        key = (h, w, row)
        if self._taps is None or self._taps[0] != key:
            self._taps = (key,) + self._make_taps(h, w, row)
        _, index, weight = self._taps
        # the image's pixels from its first on, one row ``row`` elements after the other (a crop's view of
        # its frame included): the taps index into it directly
        flat = np.lib.stride_tricks.as_strided(img, shape=((h - 1) * row + w,), strides=(img.itemsize,))
        v = flat.take(index).astype(np.float32)
        v *= weight
        out = (v[0] + v[1]) + (v[2] + v[3])
        if img.dtype == np.uint8:
            out *= np.float32(1.0 / 255.0)
        if weighted:
            out *= self.row_weight
        return out

    def _make_taps(self, h: int, w: int, row: int) -> tuple[np.ndarray, np.ndarray]:
        """The four pixels each sample interpolates, as indices ``(4, n_radii, n_bins)`` into rows
        ``row`` apart, and their bilinear weights (float32, same shape)."""
        mx = self.map_x.astype(np.float64)
        my = self.map_y.astype(np.float64)
        x0, y0 = np.floor(mx), np.floor(my)
        fx, fy = mx - x0, my - y0
        x0, y0 = x0.astype(np.intp), y0.astype(np.intp)
        xs = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
        ys = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)
        index = np.stack([ys[0] * row + xs[0], ys[0] * row + xs[1], ys[1] * row + xs[0], ys[1] * row + xs[1]])
        weight = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy]).astype(np.float32)
        return index, weight


#: a lighting gain on the rows (a rolling shutter under flickering light) is undone where it varies by at
#: least this much (the rms of its log over a block's frames and rows) ...
BAND_MIN_RMS = 0.003
#: ... and the two groups of columns it is read from agree on it: its rms at least this many times that of
#: their difference (a camera's shake or a thing moving beside the rotor changes one group's rows, not both alike)
BAND_AGREE = 3.0
#: the rows are smoothed by a Gaussian of this fraction of their number (at least 2 rows): bands span
#: hundreds (a period of height / (flicker frequency * readout time) rows)
BAND_SMOOTH = 0.01
#: rows counted: those whose median lies between these 8-bit levels in both groups (dark ones are mostly
#: noise, bright ones clipped)
BAND_LEVELS = (16.0, 240.0)


def lighting_gain(side: np.ndarray) -> tuple[np.ndarray, float] | None:
    """The lighting's gain on each frame's rows, relative to the frames' (geometric) mean, where a rolling shutter under
    flickering light puts bands on them; None where none is seen.

    Mains lighting flickers at twice the mains frequency. A rolling shutter reads the rows one after
    the other, so each row sees its own phase of the flicker: bright and dark bands that
    roll through the frames. They move in the annulus as the rotor does not, and outweigh a faint
    rotor (seen: a fan's blades under 30 % flicker, read 1-fold and unusable). A row is read whole,
    so the gain is the same all along it. It is read here off the frame outside the annulus' crop:
    ``side`` ``(n, 2, n_rows)``, each frame's mean of each row over two groups of columns
    (:func:`~engine.tacho.video.side_rows`), each relative to its mean over the frames. The two
    groups must agree on it (``BAND_AGREE``): they hold other content, in the same rows.

    Returns ``(gain, rms)``: ``gain`` ``(n, n_rows)`` float32, the two groups' common gain, smoothed along
    the rows (``BAND_SMOOTH``), each frame's relative to its mean over the rows; ``rms`` that of its log. None where it varies by less than ``BAND_MIN_RMS``,
    the groups disagree, or too few rows are neither dark nor clipped.
    """
    s = np.asarray(side, dtype=np.float64)
    if s.ndim != 3 or s.shape[0] < 3 or s.shape[1] != 2 or not np.isfinite(s).all():
        return None
    lo, hi = BAND_LEVELS
    mean = s.mean(axis=0)
    ok = ((mean > lo) & (mean < hi)).all(axis=0)
    # relative to the frames' geometric mean: bands that roll by a third of their period a frame (100 Hz
    # at 30 fps) take three phases by turns, whose median row is banded and whose mean log is nearly not
    log_s = np.log(np.maximum(s, 1.0))
    return _common_row_gain(log_s - log_s.mean(axis=0), ok)


def _common_row_gain(log_rel: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, float] | None:
    """:func:`lighting_gain` from the log of each frame's rows relative to the frames' (``log_rel``,
    ``(n, 2, n_rows)``, two groups of columns) and the rows to count (``ok``, ``(n_rows,)`` bool)."""
    log_rel = np.asarray(log_rel)
    n, _, n_rows = log_rel.shape
    ok = np.asarray(ok, dtype=bool)
    if n < 3 or ok.sum() < max(8, n_rows // 2) or not np.isfinite(log_rel[:, :, ok]).all():
        return None
    w = ok.astype(np.float32)
    log_g = np.where(ok, log_rel, 0.0).astype(np.float32)
    sigma = max(2.0, BAND_SMOOTH * n_rows)
    k = int(2 * np.ceil(3 * sigma) + 1)

    def smooth(a: np.ndarray) -> np.ndarray:  # along the rows (the last axis), the rows not counted left out
        flat = np.ascontiguousarray(a.reshape(-1, n_rows))
        return cv2.GaussianBlur(flat, (k, 1), sigmaX=sigma, sigmaY=0, borderType=cv2.BORDER_REFLECT)

    den = smooth(w[None, :])[0]
    log_s = smooth(log_g * w) / np.maximum(den, 1e-6)
    log_s = log_s.reshape(n, 2, n_rows)
    # only the gain's change along the rows: a gain on the whole frame (the light's slow drift, a global
    # flicker, an exposure's step) is left to the measurement, which took it before this was undone at all
    log_s -= log_s[:, :, ok].mean(axis=2, keepdims=True)
    common = 0.5 * (log_s[:, 0] + log_s[:, 1])
    differ = 0.5 * (log_s[:, 0] - log_s[:, 1])
    rms = float(np.sqrt(np.mean(common[:, ok] ** 2)))
    if not rms >= BAND_MIN_RMS or rms < BAND_AGREE * float(np.sqrt(np.mean(differ[:, ok] ** 2))):
        return None
    # (rows far from any counted row: no gain known, none undone)
    common = np.where(den[None, :] > 1e-3, common, 0.0)
    return np.exp(common).astype(np.float32), rms


#: a polar sample is seen through something fixed in front of the rotor (a fan guard's wire, a strut) where its
#: change over a block's frames (standard deviation) is under this share of its ring's usual (75th percentile):
#: a pattern turning about the axis sweeps every angle of a ring alike, so its change is the same at every angle
OCCLUDED_STD_REL = 0.35
#: ... in runs along the ring, of samples under this share, no longer than OCCLUDED_RUN of it: a thin thing in
#: front, not a part of the ring the pattern did not sweep (a slow rotor's blade interior; noise splits such a
#: part into short runs at OCCLUDED_STD_REL, not at this) nor a ring of the guard (symmetric, and harmless)
OCCLUDED_STD_EDGE = 0.7
OCCLUDED_RUN = 0.03
#: ... on rings whose usual change is at least this (a grey level of 255: the samples are 0..1), and with at most
#: this share of a ring found
OCCLUDED_MIN_STD = 1.0 / 255.0
OCCLUDED_MAX_SHARE = 0.4


def occluded_samples(stack: np.ndarray) -> np.ndarray | None:
    """Samples of an annulus seen through something fixed in front of the rotor, from a block of its frames.

    What is in front of the rotor (the wires of a fan guard) is not added to it, as a static
    scene is: it hides it. The rotor seen through it is its pattern times a fixed mask, whose
    angular harmonics mix with the pattern's: harmonics that turn with it at another rate (seen:
    a guard's 23 wires made an 11-blade rotor look marked along an alias 5 blades a frame off,
    "good" at 23 times its speed). Such samples hardly change while the rotor turns behind them.

    Parameters
    ----------
    stack : ndarray, shape (n, n_radii, n_bins)
        Polar images of the block's frames.

    Returns
    -------
    ndarray of bool, shape (n_radii, n_bins), or None where none is found: the samples to fill
    (:func:`fill_occluded`), widened by one bin each side (a wire's edges, partly covered).
    """
    st = np.asarray(stack)
    if st.ndim != 3 or st.shape[0] < 3:
        return None
    # the change of each sample with each frame's light taken out (a ring's mean turns with the rotor unchanged,
    # and changes with the light alone): a wire in front changes with the light as much as the rotor changes
    # behind it (seen: 49 wires under 7 % of exposure drift, as changing as the faint blades, none found)
    level = st.mean(axis=2, keepdims=True, dtype=np.float64)
    floor = max(float(level.mean()), 1e-6) * 1e-3
    shown = np.maximum(level, floor)
    # the std over the frames of ``st / shown``, a frame at a time: numpy's own two passes (frames summed in
    # order), to the bit, without the block's float64 copies (66 MB each at 1080p, freshly mapped: seen
    # 0.3-0.45 CPU s, beside the decoders, for 0.04 s of arithmetic)
    n = st.shape[0]
    acc = st[0] / shown[0]
    for i in range(1, n):
        acc += st[i] / shown[i]
    mean = acc / n
    d = st[0] / shown[0] - mean
    acc = d * d
    for i in range(1, n):
        d = st[i] / shown[i]
        d -= mean
        d *= d
        acc += d
    s = np.sqrt(acc / n) * level.mean(axis=0)
    ref = np.percentile(s, 75, axis=1)
    n_bins = s.shape[1]
    longest = max(1, int(OCCLUDED_RUN * n_bins))
    out = np.zeros(s.shape, bool)
    for r in range(s.shape[0]):
        if not ref[r] >= OCCLUDED_MIN_STD:
            continue
        low = s[r] < OCCLUDED_STD_REL * ref[r]
        dim = s[r] < OCCLUDED_STD_EDGE * ref[r]
        if not low.any() or dim.all():
            continue
        start = int(np.argmin(dim))  # a sample that is not dim: the runs, read from it, do not wrap
        ring, core = np.roll(dim, -start), np.roll(low, -start)
        edges = np.flatnonzero(np.diff(np.r_[0, ring.astype(np.int8), 0]))
        keep = np.zeros(n_bins, bool)
        for a, b in zip(edges[::2], edges[1::2]):
            if b - a <= longest and core[a:b].any():
                keep[max(a - 1, 0):b + 1] = True
        keep = np.roll(keep, start)
        if keep.mean() <= OCCLUDED_MAX_SHARE:
            out[r] = keep
    return out if out.any() else None


def fill_occluded(stack: np.ndarray, mask: np.ndarray) -> None:
    """Fill the samples ``mask`` (``(n_radii, n_bins)``) of every polar image of ``stack`` (``(n, n_radii,
    n_bins)``, in place) from the nearest others on their ring, linearly along it (around the circle)."""
    n_bins = mask.shape[1]
    for r in np.flatnonzero(mask.any(axis=1)):
        hole = mask[r]
        seen = np.flatnonzero(~hole)
        if seen.size == 0:
            continue
        at = np.flatnonzero(hole)
        # the ring's seen bins unwrapped once around, so every hole lies between two of them
        xs = np.r_[seen - n_bins, seen, seen + n_bins]
        j = np.searchsorted(xs, at)
        lo, hi = xs[j - 1], xs[j]
        w = ((at - lo) / (hi - lo)).astype(np.float32)
        row = stack[:, r]
        row[:, at] = row[:, lo % n_bins] * (1.0 - w) + row[:, hi % n_bins] * w


def static_spectrum(spec: np.ndarray, angle_rad: np.ndarray | None = None, harmonics: np.ndarray | None = None,
                    min_turn: float = 0.1, frames: np.ndarray | None = None) -> np.ndarray:
    """Angular spectrum of what does not turn in a block of frames.

    Without an angle track it is the frames' mean (as :func:`rotation_peaks`
    removes it). With one, each harmonic is split by least squares into a
    part fixed on screen and a part that turns with the track,
    ``spec_i = S + exp(-1j m theta_i) R``: the mean of a rotor that spends
    long at some angles (a slow start, a standstill) still holds the rotor,
    which then pulls the correlation towards zero lag; ``S`` does not. A
    harmonic that turns too little over the block to tell the two apart
    (``1 - |mean exp(-1j m theta)| < min_turn``) keeps the mean.

    Parameters
    ----------
    spec : ndarray, complex, shape (n, n_radii, K)
        Angular spectra of the frames.
    angle_rad : ndarray, shape (n,), optional
        Rotation of each frame (only its value modulo ``2 pi / m`` matters for harmonic ``m``).
    harmonics : ndarray of int, shape (K,), optional
        The harmonic numbers ``spec`` holds; default ``0 .. K - 1``.
    frames : ndarray of bool, shape (n,), optional
        The frames the split is fitted on (default all).

    Returns
    -------
    ndarray, complex, shape (n_radii, K)
    """
    if frames is not None:
        frames = np.asarray(frames, dtype=bool)
        spec = spec[frames]
        angle_rad = None if angle_rad is None else np.asarray(angle_rad)[frames]
    n = spec.shape[0]
    mean = spec.mean(axis=0)
    if angle_rad is None or n < 3 or not np.isfinite(angle_rad).all():
        return mean
    m = np.arange(spec.shape[2]) if harmonics is None else np.asarray(harmonics, dtype=np.float64)
    u = np.exp(-1j * m[None, :] * np.asarray(angle_rad, dtype=np.float64)[:, None])  # (n, K)
    a = u.mean(axis=0)  # (K,)
    sep = 1.0 - np.abs(a)
    use = sep > 0.5 * min_turn
    b2 = np.einsum("ik,irk->rk", np.conj(u), spec) / n
    det = np.where(use, 1.0 - np.abs(a) ** 2, 1.0)
    s_ls = (mean - a[None, :] * b2) / det[None, :]
    w = np.clip((sep - 0.5 * min_turn) / (0.5 * min_turn), 0.0, 1.0)
    return (mean + w[None, :] * (s_ls - mean)).astype(spec.dtype)


def pair_rotation(spec: np.ndarray, harmonics: np.ndarray, n_bins: int, iterations: int = 3
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Best rotation between consecutive frames from some angular harmonics, sub-bin exact.

    The circular cross-correlation summed over radii, restricted to
    ``harmonics``, is a trigonometric series in the lag; its highest sample
    is refined by a parabola and then by Newton steps on the series itself
    (exact interpolation of the sampled correlation, no parabola bias).

    Keeping only the multiples of a rotor's symmetry order ``N`` makes the
    correlation ``2 pi / N`` periodic (what an N-fold pattern tells anyway)
    and drops the side-bands that a warp fixed on screen (rolling shutter, an
    off-centre axis, perspective) puts between them, which would otherwise
    pull the peak towards zero lag.

    Parameters
    ----------
    spec : ndarray, complex, shape (n, n_radii, M)
        Spectra of the frames' moving part at the harmonics ``harmonics``.
    harmonics : ndarray of int, shape (M,)
        Harmonic numbers (``1 .. n_bins // 2``).
    n_bins : int
        Angular bins the spectra were taken over.

    Returns
    -------
    lag_rad : ndarray, shape (n,)
        Rotation from frame ``i - 1`` to frame ``i`` in ``[0, 2 pi)``, counter-clockwise
        positive; NaN for row 0 and where a frame has no moving part.
    height : ndarray, shape (n,)
        Normalised correlation at the peak (1: the turned image equals the previous one).
    """
    n = spec.shape[0]
    lag = np.full(n, np.nan)
    height = np.full(n, np.nan)
    harmonics = np.asarray(harmonics, dtype=np.int64)
    if n < 2 or harmonics.size == 0:
        return lag, height
    w = np.where((harmonics == 0) | (2 * harmonics == n_bins), 1.0, 2.0)
    energy = (w * np.einsum("irm,irm->im", spec.real, spec.real)).sum(axis=1)
    energy += (w * np.einsum("irm,irm->im", spec.imag, spec.imag)).sum(axis=1)
    energy /= n_bins
    x = np.einsum("irm,irm->im", spec[1:], np.conj(spec[:-1]))  # (n - 1, M)
    full = np.zeros((n - 1, n_bins // 2 + 1), np.complex128)
    full[:, harmonics] = x
    c = np.fft.irfft(full, n_bins, axis=1)
    norm = np.sqrt(energy[1:] * energy[:-1])
    good = norm > 1e-12
    rows = np.arange(n - 1)
    k0 = np.argmax(c, axis=1)
    y0, y1, y2 = c[rows, k0 - 1], c[rows, k0], c[rows, (k0 + 1) % n_bins]
    den = y0 - 2.0 * y1 + y2
    tau = k0 + np.where(den < 0, 0.5 * (y0 - y2) / np.where(den < 0, den, -1.0), 0.0)
    om = TWO_PI * harmonics / n_bins

    def series(t):
        xe = x * np.exp(1j * om[None, :] * t[:, None])
        return ((w * xe.real).sum(axis=1) / n_bins, -(w * om * xe.imag).sum(axis=1) / n_bins,
                -(w * om * om * xe.real).sum(axis=1) / n_bins)

    for _ in range(iterations):
        _, d1, d2 = series(tau)
        step = np.where(d2 < 0, -d1 / np.where(d2 < 0, d2, -1.0), 0.0)
        tau = tau + np.clip(step, -0.5, 0.5)
    val, _, _ = series(tau)
    lag[1:] = np.where(good, (tau % n_bins) * (TWO_PI / n_bins), np.nan)
    height[1:] = np.where(good, val / np.where(good, norm, 1.0), np.nan)
    return lag, height


def harmonic_power(spec: np.ndarray, per_frame: bool = False) -> np.ndarray:
    """Power of each angular harmonic, summed over frames and radii, shape ``(K,)``.

    ``per_frame``: summed over radii only, shape ``(n_frames, K)``.
    """
    out = "ik" if per_frame else "k"
    return np.einsum(f"ijk,ijk->{out}", spec.real, spec.real) + np.einsum(f"ijk,ijk->{out}", spec.imag, spec.imag)


def symmetry_order(power: np.ndarray, max_order: int = 64, fundamental: float = 0.25, contrast: float = 2.0) -> int:
    """How many times per turn a rotor's pattern repeats, from the power of its angular harmonics.

    The strongest harmonic of orders ``1..max_order`` is taken, then reduced to
    its smallest divisor that is itself strong (at least ``fundamental`` times
    its power) and whose own multiples stand out: an N-bladed pattern whose
    second harmonic outweighs the first is still N-fold. An order ``N`` is only
    taken where the mean power at its multiples is at least ``contrast`` times
    that at the other orders: a once-per-revolution feature (a hub mark, a
    taped blade) has power at every order, and where it outweighs the blades,
    its even orders made 10- and 7-blade rotors (and a 3-blade one with tape)
    look 2-fold; such a pattern does not repeat, and is 1-fold. Returns 1 for a
    pattern without symmetry.
    """
    p = np.asarray(power, dtype=np.float64)
    top = min(max_order, p.size - 1)
    if top < 1 or not np.isfinite(p[1:top + 1]).all() or not p[1:top + 1].max() > 0:
        return 1
    orders = np.arange(1, top + 1)

    def stands_out(d: int, but: int | None = None) -> bool:
        # the multiples of d (not those of ``but``) against the orders that are not multiples of d
        inside = orders[(orders % d == 0) & ((orders % but != 0) if but else True)]
        outside = orders[orders % d != 0]
        return inside.size == 0 or outside.size == 0 or p[inside].mean() >= contrast * p[outside].mean()

    m = 1 + int(np.argmax(p[1:top + 1]))
    for d in range(2, m):
        if m % d == 0 and p[d] >= fundamental * p[m] and stands_out(d, m):
            m = d
            break
    if m > 1 and not stands_out(m):
        return 1
    return m


def rotor_pattern(spec: np.ndarray, angle_rad: np.ndarray, harmonics: np.ndarray) -> np.ndarray:
    """Sum of the frames' angular spectra turned back by an angle track (the rotor's own pattern).

    For the right angle track the rotor's pattern adds up coherently while what
    is fixed on screen smears out; a track off by a multiple of 360/N deg per
    frame keeps the N-fold part coherent but smears what is seen once per
    revolution.

    Parameters
    ----------
    spec : ndarray, complex, shape (n, n_radii, M)
        Spectra at the harmonics ``harmonics``.
    angle_rad : ndarray, shape (n,)
        Rotation of each frame, counter-clockwise positive.
    harmonics : ndarray of int, shape (M,)

    Returns
    -------
    ndarray, complex, shape (n_radii, M)
    """
    turn = np.exp(1j * np.asarray(harmonics, dtype=np.float64)[None, :] *
                  np.asarray(angle_rad, dtype=np.float64)[:, None])  # (n, M)
    return np.einsum("irm,im->rm", spec, turn)
