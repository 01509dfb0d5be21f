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
* :func:`hexagon_contrast` measures whether a fitted hexagon is a hexagon in
  the image at all: the polarity-free edge evidence along its outline against
  the same outline turned by 30 deg (a round hub cap, noise or a blade
  pattern score alike at both, a hexagonal nut does not).

Only numpy and OpenCV: a worker imports this with the tracker.
Angles are radians, counter-clockwise positive as seen in the video.
"""

from __future__ import annotations

import cv2
import numpy as np

TWO_PI = 2.0 * np.pi
N_PEAKS = 4  # correlation peaks kept per frame pair
BLOCK_FRAMES = 240  # frames whose mean polar image is the static scene (aligned to multiples)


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

    def __init__(self, size: int, n_bins: int = 720, n_radii: int = 16, r_lo: float = 0.12, r_hi: float = 0.95):
        c = (size - 1) / 2.0
        half = size / 2.0
        r = np.linspace(r_lo * half, r_hi * half, n_radii)[:, None]
        phi = TWO_PI * np.arange(n_bins)[None, :] / n_bins
        self.map_x = (c + r * np.cos(phi)).astype(np.float32)
        self.map_y = (c - r * np.sin(phi)).astype(np.float32)
        # arc length per bin grows with the radius: weight rows by it so that
        # every px of the annulus counts about equally
        self.row_weight = np.sqrt(r[:, 0] / r[-1, 0]).astype(np.float32)[:, None]
        self.n_bins = n_bins

    def sample(self, gray: np.ndarray) -> np.ndarray:
        """Polar image, shape ``(n_radii, n_bins)``, float32."""
        p = cv2.remap(gray, self.map_x, self.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return p * self.row_weight


def _peaks(c: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` highest local maxima of a circular sequence, sub-bin by a parabola."""
    n = c.size
    left, right = np.roll(c, 1), np.roll(c, -1)
    idx = np.flatnonzero((c > left) & (c >= right))
    lags = np.full(k, np.nan)
    heights = np.full(k, np.nan)
    if idx.size == 0:
        return lags, heights
    top = idx[np.argsort(c[idx], kind="stable")[::-1][:k]]
    y0, y1, y2 = left[top], c[top], right[top]
    den = y0 - 2.0 * y1 + y2
    frac = np.where(den < 0, 0.5 * (y0 - y2) / np.where(den < 0, den, -1.0), 0.0)
    m = top.size
    lags[:m] = ((top + frac) % n) * (TWO_PI / n)
    heights[:m] = y1 - 0.25 * (y0 - y2) * frac
    return lags, heights


def rotation_peaks(polar: np.ndarray, k: int = N_PEAKS) -> tuple[np.ndarray, np.ndarray]:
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
    """
    n = polar.shape[0]
    lags = np.full((n, k), np.nan)
    heights = np.full((n, k), np.nan)
    if n < 2:
        return lags, heights
    moving = polar.astype(np.float64) - polar.mean(axis=0, dtype=np.float64)
    spec = np.fft.rfft(moving, axis=2)
    energy = (moving * moving).sum(axis=(1, 2))
    n_bins = polar.shape[2]
    for i in range(1, n):
        # c[m] = sum over radii and angles of cur(phi + m) prev(phi): a
        # pattern turned counter-clockwise by d bins peaks at m = d
        c = np.fft.irfft((spec[i] * np.conj(spec[i - 1])).sum(axis=0), n_bins)
        norm = np.sqrt(energy[i] * energy[i - 1])
        if not norm > 1e-12:
            continue
        lags[i], heights[i] = _peaks(c / norm, k)
    return lags, heights


class RotationEvidence:
    """Collects polar images per block of frames and yields their rotation peaks.

    Blocks are ``[b * BLOCK_FRAMES, (b + 1) * BLOCK_FRAMES)`` by absolute frame
    index, so a frame's evidence depends only on the frames of its block (and
    its predecessor), never on where a worker's chunk started.
    """

    def __init__(self, size: int):
        self.sampler = PolarSampler(size)
        self.block: int | None = None
        self.frames: list[int] = []
        self.polar: list[np.ndarray] = []
        self.before: np.ndarray | None = None  # the last frame of the previous block
        self.out: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def add(self, index: int, gray: np.ndarray) -> None:
        b = index // BLOCK_FRAMES
        if self.block is not None and b != self.block:
            self._flush()
        if self.block != b:
            self.block = b
        self.frames.append(index)
        self.polar.append(self.sampler.sample(gray))

    def _flush(self) -> None:
        if not self.frames:
            return
        stack = np.stack(self.polar)
        # the predecessor of the block's first frame is judged against this
        # block's static scene too (its own block may not be known here)
        lead = self.before is not None and self.before[0] == self.frames[0] - 1
        if lead:
            stack = np.concatenate([self.before[1][None], stack])
        lags, heights = rotation_peaks(stack)
        if lead:
            lags, heights = lags[1:], heights[1:]
        for j, idx in enumerate(self.frames):
            self.out[idx] = (lags[j], heights[j])
        self.before = (self.frames[-1], self.polar[-1])
        self.frames, self.polar = [], []

    def finish(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Flush the last block; ``{frame index: (lag_rad (k,), height (k,))}``."""
        self._flush()
        return self.out


def _outline(x: float, y: float, r: float, theta: float, per_edge: int = 16):
    """Points along a hexagon's edges (ends left out) and their outward normals."""
    a = theta + np.arange(6) * (np.pi / 3)
    vx, vy = x + r * np.cos(a), y - r * np.sin(a)
    t = (np.arange(per_edge) + 0.5) / per_edge * 0.8 + 0.1
    px = vx[:, None] + (np.roll(vx, -1) - vx)[:, None] * t[None]
    py = vy[:, None] + (np.roll(vy, -1) - vy)[:, None] * t[None]
    na = a + np.pi / 6  # edge k's outward normal direction
    nx, ny = np.cos(na)[:, None], -np.sin(na)[:, None]
    return px.ravel(), py.ravel(), np.broadcast_to(nx, px.shape).ravel(), np.broadcast_to(ny, py.shape).ravel()


def _edge_along(gx: np.ndarray, gy: np.ndarray, x, y, r, theta) -> float:
    px, py, nx, ny = _outline(x, y, r, theta)
    mx, my = px.astype(np.float32)[None], py.astype(np.float32)[None]
    sx = cv2.remap(gx, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]
    sy = cv2.remap(gy, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[0]
    return float(np.mean(np.abs(sx * nx + sy * ny)))


def gradients(gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sobel gradients of a lightly smoothed grey image (float32)."""
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    return cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)


def hexagon_contrast(gx: np.ndarray, gy: np.ndarray, hexagon) -> float:
    """How much more edge a fitted hexagon has than the same outline turned by 30 deg.

    ``(s - s30) / s`` with ``s`` the mean polarity-free gradient across the
    outline (``|grad . normal|``) and ``s30`` the best of the outline turned by
    30 deg at circumradii 0.97-1.03 ``r``: a circle about the same centre (a
    round hub cap, wherever the fit put the hexagon on it) lies alike on both,
    while a hexagon's edges are crossed by the turned outline. About 0 for a
    circle, noise or a pattern without hexagonal edges; 0.5-0.9 for a visible
    hexagon. NaN without one.

    Parameters
    ----------
    gx, gy : ndarray
        Image gradients (:func:`gradients`).
    hexagon : tuple ``(x, y, r, theta)`` in the gradients' pixel coordinates.
    """
    if hexagon is None:
        return float("nan")
    x, y, r, theta = hexagon
    s = _edge_along(gx, gy, x, y, r, theta)
    if not s > 1e-6:
        return 0.0
    s30 = max(_edge_along(gx, gy, x, y, r * f, theta + np.pi / 6) for f in (0.97, 1.0, 1.03))
    return float((s - s30) / s)


_SHAPE_BINS = 180
_SHAPE_RADII = np.linspace(0.72, 1.2, 25)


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
    if hexagon is None:
        return float("nan")
    x, y, r, theta = hexagon
    if not r > 2.0:
        return float("nan")
    phi = TWO_PI * np.arange(_SHAPE_BINS) / _SHAPE_BINS
    rr = r * _SHAPE_RADII[:, None]
    mx = (x + rr * np.cos(phi)[None]).astype(np.float32)
    my = (y - rr * np.sin(phi)[None]).astype(np.float32)
    g = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    polar = cv2.remap(g, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    edge = np.abs(np.diff(polar, axis=0))
    if not edge.max() > 1e-6:
        return 0.0
    measured = r * 0.5 * (_SHAPE_RADII[1:] + _SHAPE_RADII[:-1])[np.argmax(edge, axis=0)]
    psi = (phi - theta) % (np.pi / 3) - np.pi / 6  # angle from the nearest edge middle (vertices at theta)
    expected = r * np.cos(np.pi / 6) / np.cos(psi)
    m = measured - measured.mean()
    e = expected - expected.mean()
    den = float(np.sqrt((m * m).sum() * (e * e).sum()))
    return float((m * e).sum() / den) if den > 0 else 0.0
