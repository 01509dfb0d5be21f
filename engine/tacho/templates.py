"""Parametric templates: hexagon bands and the "8.8" logo (paper 2.4.1, Table 1).

A template is represented by sample points in continuous pixel coordinates
with an area weight each, so that scoring it on an image is a weighted sum of
bilinear samples: that costs only the template's own pixels, is vectorised
over a whole GA population at once, and resolves below the pixel grid.
Raster versions (OpenCV fixed-point drawing) exist for overlays and tests.

Conventions: image x to the right, y down; angles in radians,
counter-clockwise as seen in the image (a direction ``phi`` is the image
vector ``(cos phi, -sin phi)``). A hexagon ``(x, y, r, theta)`` has
circumradius ``r`` and its vertices at ``theta + k pi/3``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

TAN30 = np.tan(np.pi / 6)
COS30 = np.cos(np.pi / 6)


def hexagon_vertices(x: float, y: float, r: float, theta: float) -> np.ndarray:
    """Vertices of a hexagon, shape (6, 2), image coordinates."""
    a = theta + np.arange(6) * np.pi / 3
    return np.stack([x + r * np.cos(a), y - r * np.sin(a)], axis=1)


def hexagon_area(r: float) -> float:
    """Area of a regular hexagon of circumradius ``r``: ``3 sqrt(3) r^2 / 2``."""
    return 1.5 * np.sqrt(3.0) * r * r


def hex_band_area(r: float, thickness: float) -> float:
    """Area of the band between a hexagon and its inward offset by ``thickness``."""
    a = r * COS30
    a_in = max(a - thickness, 0.0)
    return 2.0 * np.sqrt(3.0) * (a * a - a_in * a_in)


@dataclass(frozen=True)
class BandGrid:
    """Normalised sample layout of a two-sided hexagon band.

    ``lam`` runs along each edge in (-1, 1); ``depth`` is the signed distance
    from the hexagon edge in units of the band thickness: negative inside
    (where the template is 1), positive outside (where it is 0).
    """

    lam: np.ndarray  # (n_lam,)
    depth: np.ndarray  # (n_depth,)
    sign: np.ndarray  # (n_depth,) +1 inside, -1 outside
    # derived, filled in by __post_init__: the band's sample directions at
    # theta = 0, shape (2, 6 * n_lam) (rows: cos-part, sin-part), and the
    # depth step each line stands for, in units of the thickness, (n_depth,)
    unit: np.ndarray | None = None
    unit_f64: np.ndarray | None = None
    depth_step: np.ndarray | None = None

    def __post_init__(self):
        beta0 = np.pi / 6 + np.arange(6)[:, None] * (np.pi / 3)
        lam = self.lam[None, :] * TAN30
        a0 = (np.cos(beta0) - lam * np.sin(beta0)).ravel()
        b0 = (np.sin(beta0) + lam * np.cos(beta0)).ravel()
        object.__setattr__(self, "unit_f64", np.ascontiguousarray(np.stack([a0, b0])))
        object.__setattr__(self, "unit", self.unit_f64.astype(np.float32))
        n_in = int((self.sign > 0).sum())
        n_out = self.sign.size - n_in
        out_span = float(self.depth[self.sign < 0].max() * 2 * n_out / (2 * n_out - 1)) if n_out else 0.0
        object.__setattr__(self, "depth_step",
                           np.where(self.sign > 0, 1.0 / n_in, (out_span / n_out) if n_out else 0.0))

    @property
    def n_points(self) -> int:
        return 6 * self.lam.size * self.depth.size


def band_grid(n_lam: int = 24, n_in: int = 4, n_out: int = 2, out_fraction: float = 0.5) -> BandGrid:
    """Sample layout: ``n_in`` depth lines inside the edge, ``n_out`` outside.

    The outer lines cover ``out_fraction`` of the band thickness.
    """
    lam = (np.arange(n_lam) + 0.5) / n_lam * 2.0 - 1.0
    d_in = -(np.arange(n_in) + 0.5) / n_in
    d_out = (np.arange(n_out) + 0.5) / n_out * out_fraction
    depth = np.concatenate([d_in, d_out])
    sign = np.concatenate([np.ones(n_in), -np.ones(n_out)])
    return BandGrid(lam=lam, depth=depth, sign=sign)


def hex_band_samples(params: np.ndarray, thickness: np.ndarray | float, grid: BandGrid):
    """Sample points of two-sided hexagon bands, grouped by depth line.

    Parameters
    ----------
    params : ndarray, shape (P, 4)
        Rows ``(x, y, r, theta)``.
    thickness : float or ndarray, shape (P,)
        Inner band thickness in px (the outer side spans ``out_fraction`` of it).
    grid : BandGrid

    Returns
    -------
    X, Y : ndarray, shape (P, n_depth, 6 * n_lam), float32
        Image coordinates of the samples, one row per depth line.
    w : ndarray, shape (P, n_depth)
        Signed area weight of each sample on a depth line (all samples of one
        line weigh the same): positive inside the edge, negative outside.
    """
    params = np.atleast_2d(np.asarray(params, dtype=np.float64))
    P = params.shape[0]
    x, y, r, th = (params[:, i] for i in range(4))
    t = np.broadcast_to(np.asarray(thickness, dtype=np.float64), (P,))
    nd = grid.depth.size
    rho = r[:, None] * COS30 + grid.depth[None, :] * t[:, None]  # (P, n_depth): apothem of each line
    c, s_ = np.cos(th)[:, None], np.sin(th)[:, None]
    # a point at edge direction beta = theta + beta0 is the theta = 0 point
    # rotated by theta: x + rho (c a0 - s b0), y - rho (s a0 + c b0); one
    # small matrix product gives all of them
    coef = np.empty((2, P, nd, 2), np.float32)
    coef[0, ..., 0], coef[0, ..., 1] = rho * c, -rho * s_
    coef[1, ..., 0], coef[1, ..., 1] = -rho * s_, -rho * c
    XY = (coef.reshape(-1, 2) @ grid.unit).reshape(2, P, nd, -1)
    X = XY[0] + x.astype(np.float32)[:, None, None]
    Y = XY[1] + y.astype(np.float32)[:, None, None]
    w = grid.sign[None, :] * (2.0 * rho * TAN30 / grid.lam.size) * (grid.depth_step[None, :] * t[:, None])
    return X, Y, w


def hex_band_points(params: np.ndarray, thickness: np.ndarray | float, grid: BandGrid):
    """Sample points of two-sided hexagon bands for a population, flattened.

    Returns
    -------
    X, Y : ndarray, shape (P, N)
        Image coordinates of the samples.
    w : ndarray, shape (P, N)
        Signed area weights: positive inside the edge, negative outside; the
        positive and negative weights each sum to their band's area.
    """
    X, Y, w = hex_band_samples(params, thickness, grid)
    P = X.shape[0]
    W = np.broadcast_to(w[:, :, None], X.shape)
    return X.reshape(P, -1).astype(np.float64), Y.reshape(P, -1).astype(np.float64), W.reshape(P, -1)


def bilinear(img: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a 2-D float32 image at (X, Y); outside points take the border value.

    ``cv2.remap`` does the gather in C, several times faster than numpy
    fancy indexing; it is the tracker's innermost loop.
    """
    X = np.asarray(X, dtype=np.float32)
    Y = np.asarray(Y, dtype=np.float32)
    shape = X.shape
    if X.ndim >= 2 and 0 < shape[-1] < 32767 and X.size // shape[-1] < 32767:
        # rows of points are maps for remap as they are: no copy, no padding
        out = cv2.remap(np.asarray(img, dtype=np.float32), X.reshape(-1, shape[-1]), Y.reshape(-1, shape[-1]),
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(shape)
    n = X.size
    # remap wants 2-D maps with sides below 32767: lay the points out in rows
    cols = _REMAP_COLS if n > _REMAP_COLS else max(n, 1)
    rows = -(-n // cols)
    pad = rows * cols - n
    Xf, Yf = X.ravel(), Y.ravel()
    if pad:
        Xf = np.concatenate([Xf, np.zeros(pad, np.float32)])
        Yf = np.concatenate([Yf, np.zeros(pad, np.float32)])
    out = cv2.remap(np.asarray(img, dtype=np.float32), Xf.reshape(rows, cols), Yf.reshape(rows, cols),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.ravel()[:n].reshape(shape)


_REMAP_COLS = 8192


# --- the "8.8" logo -------------------------------------------------------

# Proportions of the logo model relative to its size parameter s (Table 1 of
# the paper, re-expressed for a ring-shaped "8"): each "8" is two rings of
# outer radius RING_OUTER*s and hole RING_HOLE*s stacked along the radial
# direction with their centres CHAR_HALF_HEIGHT*s from the character centre;
# the dot has radius DOT*s and sits DOT_DROP*s towards the screw centre. The characters stand upright with their height
# along the diagonal, the text runs across it.
RING_OUTER = 1.4
RING_HOLE = 0.87
CHAR_HALF_HEIGHT = 1.33
DOT = 0.59
DOT_DROP = 2.14  # the dot sits on the baseline, towards the screw centre


@dataclass(frozen=True)
class LogoGrid:
    """Normalised polar sample layout of one ring and of the dot."""

    ring_r: np.ndarray  # (n,) radii in units of s
    ring_a: np.ndarray  # (n,) angles
    ring_w: np.ndarray  # (n,) area weights in units of s^2
    dot_r: np.ndarray
    dot_a: np.ndarray
    dot_w: np.ndarray
    # derived by __post_init__: every logo point is
    # inner + ur (R'' + h s) + ut (-m1 w1 + m2 w2) + s off, with per-point
    # constants h, m1, m2, off; rows (1, h, m1, m2, off_x) and (1, h, m1, m2, off_y)
    basis_x: np.ndarray | None = None
    basis_y: np.ndarray | None = None
    weight: np.ndarray | None = None  # (N,) area weights in units of s^2

    def __post_init__(self):
        n_ring, n_dot = self.ring_r.size, self.dot_r.size
        h = np.concatenate([np.full(n_ring, sg * CHAR_HALF_HEIGHT) for sg in (1, -1, 1, -1)]
                           + [np.full(n_dot, -DOT_DROP)])
        m1 = np.concatenate([np.ones(2 * n_ring), np.zeros(2 * n_ring + n_dot)])
        m2 = np.concatenate([np.zeros(2 * n_ring), np.ones(2 * n_ring), np.zeros(n_dot)])
        off_x = np.concatenate([np.tile(self.ring_r * np.cos(self.ring_a), 4), self.dot_r * np.cos(self.dot_a)])
        off_y = np.concatenate([np.tile(-self.ring_r * np.sin(self.ring_a), 4), -self.dot_r * np.sin(self.dot_a)])
        one = np.ones_like(h)
        object.__setattr__(self, "basis_x", np.stack([one, h, m1, m2, off_x]))
        object.__setattr__(self, "basis_y", np.stack([one, h, m1, m2, off_y]))
        object.__setattr__(self, "weight", np.concatenate([np.tile(self.ring_w, 4), self.dot_w]))


def _polar_grid(r0: float, r1: float, n_r: int, n_a: int):
    edges = np.linspace(r0, r1, n_r + 1)
    rr = 0.5 * (edges[:-1] + edges[1:])
    aa = (np.arange(n_a) + 0.5) * 2 * np.pi / n_a
    R, A = np.meshgrid(rr, aa, indexing="ij")
    W = (edges[1:] ** 2 - edges[:-1] ** 2)[:, None] * (np.pi / n_a) * np.ones_like(A)
    return R.ravel(), A.ravel(), W.ravel()


def logo_grid(n_r: int = 3, n_a: int = 20) -> LogoGrid:
    rr, ra, rw = _polar_grid(RING_HOLE, RING_OUTER, n_r, n_a)
    dr, da, dw = _polar_grid(0.0, DOT, 2, 8)
    return LogoGrid(rr, ra, rw, dr, da, dw)


def logo_points(inner: np.ndarray, axis_angle: float, params: np.ndarray, grid: LogoGrid):
    """Sample points of the "8.8" logo for a population.

    Parameters
    ----------
    inner : ndarray, shape (2,)
        Inner-hexagon centre (x, y) in px.
    axis_angle : float
        Direction (rad) of the chosen diagonal's end the sign of R'' refers to.
    params : ndarray, shape (P, 5)
        Rows ``(s, w, wr, r, dtheta)``: size, width (distance between the
        two "8" centres), width ratio ``w1 / w``, signed radial distance R''
        of the logo centre from the inner centre, deviation from the diagonal.

    Returns
    -------
    X, Y, w : ndarray, shape (P, N)
        Coordinates and (positive) area weights.
    """
    params = np.atleast_2d(np.asarray(params, dtype=np.float64))
    s, wd, wr, rr, dth = (params[:, i] for i in range(5))
    phi = axis_angle + dth
    c, sn = np.cos(phi), np.sin(phi)
    ur_x, ur_y, ut_x, ut_y = c, -sn, -sn, -c  # radial and tangential unit vectors
    w1, w2 = wr * wd, (1.0 - wr) * wd
    cx = np.stack([ur_x * rr, ur_x * s, -ut_x * w1, ut_x * w2, s], axis=1)
    cy = np.stack([ur_y * rr, ur_y * s, -ut_y * w1, ut_y * w2, s], axis=1)
    inner = np.asarray(inner, dtype=np.float64)
    X = inner[0] + cx @ grid.basis_x
    Y = inner[1] + cy @ grid.basis_y
    w = grid.weight[None, :] * (s * s)[:, None]
    return X, Y, w


def logo_circles(inner: np.ndarray, axis_angle: float, p: np.ndarray) -> list[tuple[float, float, float, float]]:
    """The logo's circles as ``(x, y, outer_radius, hole_radius)`` (for drawing)."""
    s, wd, wr, rr, dth = (float(v) for v in p)
    phi = axis_angle + dth
    ur = np.array([np.cos(phi), -np.sin(phi)])
    ut = np.array([-np.sin(phi), -np.cos(phi)])
    c = np.asarray(inner, dtype=np.float64) + rr * ur
    out = []
    for off in (-wr * wd, (1 - wr) * wd):
        for sgn in (1, -1):
            q = c + off * ut + sgn * CHAR_HALF_HEIGHT * s * ur
            out.append((q[0], q[1], RING_OUTER * s, RING_HOLE * s))
    d = c - DOT_DROP * s * ur
    out.append((d[0], d[1], DOT * s, 0.0))
    return out


# --- raster rendering (overlays, tests) -------------------------------------

_SHIFT = 8  # OpenCV fixed-point fractional bits: 1/256 px vertex precision


def _fixed(pts: np.ndarray) -> np.ndarray:
    return np.round(pts * (1 << _SHIFT)).astype(np.int32).reshape(-1, 1, 2)


def render_hex_band(shape: tuple[int, int], x: float, y: float, r: float, theta: float, thickness: float) -> np.ndarray:
    """Binary raster (uint8 0/1) of a hexagon band, sub-pixel vertices."""
    img = np.zeros(shape, np.uint8)
    cv2.fillPoly(img, [_fixed(hexagon_vertices(x, y, r, theta))], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    r_in = r - thickness / COS30
    if r_in > 0:
        cv2.fillPoly(img, [_fixed(hexagon_vertices(x, y, r_in, theta))], 0, lineType=cv2.LINE_8, shift=_SHIFT)
    return img


def render_hexagon(shape: tuple[int, int], x: float, y: float, r: float, theta: float) -> np.ndarray:
    """Binary raster (uint8 0/1) of a filled hexagon."""
    img = np.zeros(shape, np.uint8)
    cv2.fillPoly(img, [_fixed(hexagon_vertices(x, y, r, theta))], 1, lineType=cv2.LINE_8, shift=_SHIFT)
    return img
