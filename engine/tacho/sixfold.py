"""The hexagon's rotation mod 60 deg from the image's six-fold pattern, without binarising.

The GA fits a band template to a thresholded image: its cost counts pixels,
so the fitted rotation moves in steps of about a pixel at the corners (1-2
deg on a 30 px head) and jitters from frame to frame. The same rotation is in
the grey image's angular harmonics 6, 12, 18, 24 about the axis (what a
hexagon puts there; blades, a logo and a fixed highlight mostly do not, and
the static scene is removed per block). Each frame's harmonics are matched to
a template of the video's own head, built by turning every frame back by its
fitted rotation and averaging: fit errors average out in the template, and
the match is continuous in the angle.

:func:`sixfold_angles` gives that rotation; the pipeline keeps it, the fits'
or their weighted mean, whichever gives the steadier speed
(:func:`engine.tacho.quality.speed_noise`): a choice made by the video's own
noise, not by a rule for a look.

Angles are radians, counter-clockwise positive as seen in the video.
"""

from __future__ import annotations

import numpy as np

from .evidence import BLOCK_FRAMES, SIX_HARMONICS

SIXTY = np.pi / 3.0
#: the annulus used: these fractions of the fitted head radius
BAND = (0.5, 1.3)
_GRID = 1200  # search steps over 60 deg (0.05 deg), refined by a parabola


def _wrap60(x: np.ndarray) -> np.ndarray:
    return (x + SIXTY / 2.0) % SIXTY - SIXTY / 2.0


def sixfold_angles(index: np.ndarray, six: list, theta_rad: np.ndarray, head_r_px: float,
                   radii_px: np.ndarray) -> np.ndarray:
    """Rotation of the hexagon mod 60 deg per frame, in the fits' own frame of reference.

    Parameters
    ----------
    index : ndarray of int, shape (n,)
        Absolute frame indices (the static scene is removed per block of them).
    six : list of ndarray or None, length n
        Per frame the complex harmonics ``SIX_HARMONICS`` per radius,
        shape ``(len(radii_px), len(SIX_HARMONICS))``
        (:class:`engine.tacho.evidence.SixfoldSampler`).
    theta_rad : ndarray, shape (n,)
        The fitted head rotation (mod 60 deg; NaN unfitted): builds the
        template and sets the zero.
    head_r_px : float
        Fitted head circumradius, px.
    radii_px : ndarray
        The sampled radii, px.

    Returns
    -------
    ndarray, shape (n,)
        Rotation mod 60 deg, rad; NaN where a frame was not sampled.
    """
    n = len(six)
    out = np.full(n, np.nan)
    have = np.array([s is not None for s in six], bool)
    th = np.asarray(theta_rad, dtype=np.float64)
    rows = (radii_px >= BAND[0] * head_r_px) & (radii_px <= BAND[1] * head_r_px)
    if not (have.sum() >= 8 and rows.sum() >= 2 and np.isfinite(th[have]).sum() >= 8):
        return out
    F = np.zeros((n, int(rows.sum()), SIX_HARMONICS.size), np.complex128)
    F[have] = np.stack([s[rows] for s in six if s is not None]).astype(np.complex128)
    block = np.asarray(index) // BLOCK_FRAMES
    for b in np.unique(block[have]):
        sel = have & (block == b)
        F[sel] -= F[sel].mean(axis=0)
    m = SIX_HARMONICS.astype(np.float64)
    fit = have & np.isfinite(th)
    template = (F[fit] * np.exp(1j * m[None, None, :] * th[fit, None, None])).mean(axis=0)
    g = (F * np.conj(template)[None]).sum(axis=1)  # (n, harmonics)
    grid = np.arange(_GRID) * (SIXTY / _GRID)
    phase = np.exp(1j * m[:, None] * grid[None, :])  # (harmonics, grid)
    score = np.real(g @ phase)  # (n, grid): the match with the frame turned back by each angle
    j = np.argmax(score, axis=1)
    r = np.arange(n)
    y0, y1, y2 = score[r, (j - 1) % _GRID], score[r, j], score[r, (j + 1) % _GRID]
    den = y0 - 2.0 * y1 + y2
    frac = np.where(den < 0, 0.5 * (y0 - y2) / np.where(den < 0, den, -1.0), 0.0)
    out[have] = ((j + frac) * (SIXTY / _GRID))[have]
    return out


def jitter_rad(theta_rad: np.ndarray) -> float:
    """Robust frame-to-frame scatter of a rotation mod 60 deg (its second difference), rad."""
    u = np.unwrap(np.asarray(theta_rad, dtype=np.float64) * 6.0) / 6.0
    sd = u[1:-1] - 0.5 * (u[:-2] + u[2:])
    sd = sd[np.isfinite(sd)]
    if sd.size < 8:
        return float("nan")
    return float(1.4826 * np.median(np.abs(sd - np.median(sd))))


def fused(theta_a: np.ndarray, theta_b: np.ndarray) -> np.ndarray:
    """Inverse-variance mean of two rotations mod 60 deg (by their :func:`jitter_rad`); NaN-safe."""
    ja, jb = jitter_rad(theta_a), jitter_rad(theta_b)
    if not (np.isfinite(ja) and np.isfinite(jb)) or ja + jb <= 0:
        return np.asarray(theta_a, dtype=np.float64).copy()
    w = ja * ja / (ja * ja + jb * jb)
    a = np.asarray(theta_a, dtype=np.float64)
    b = np.asarray(theta_b, dtype=np.float64)
    return np.where(np.isfinite(b), np.where(np.isfinite(a), a + w * _wrap60(b - a), b), a)
