"""Analytic speed profiles of the synthetic fan (ground truth of the renderer).

A profile is a speed magnitude ``m(t) >= 0`` in rev/s; the signed speed is
``direction * m(t)`` and the angle is its exact integral.  The magnitude is an
analytic, vectorised function; the integral is precomputed once on a fine grid
with Simpson's rule per interval and evaluated with cubic Hermite
interpolation (values *and* derivatives are known at the nodes), which keeps
the angle error far below 1e-9 rev for every profile here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from engine.errors import InputError

PROFILE_NAMES = ("runup", "steady", "rundown", "stopstart", "constant")

# The tracker low-passes at 0.1 * fs/2 = 1.5 Hz at 30 fps: speed fluctuations
# must stay well below that or the truth would contain what no tracker can see.
_FLUCT_HZ = (0.2, 0.5)

_GRID_DT_S = 1e-3


def _raised_cosine(t_s: np.ndarray, t0_s: float, t1_s: float) -> np.ndarray:
    """Smooth step 0 -> 1 between ``t0_s`` and ``t1_s`` (C1, zero slope at both ends)."""
    if t1_s <= t0_s:
        return (t_s >= t0_s).astype(np.float64)
    x = np.clip((t_s - t0_s) / (t1_s - t0_s), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _fluctuation(rng: np.random.Generator, amplitude: float, n: int = 2) -> Callable[[np.ndarray], np.ndarray]:
    """Relative slow speed ripple: sum of ``n`` sines, peak sum = ``amplitude``."""
    weights = rng.uniform(0.4, 1.0, n)
    amps = amplitude * weights / weights.sum()
    freqs_hz = rng.uniform(*_FLUCT_HZ, n)
    phases = rng.uniform(0.0, 2.0 * np.pi, n)

    def f(t_s: np.ndarray) -> np.ndarray:
        out = np.zeros_like(t_s, dtype=np.float64)
        for a, fr, ph in zip(amps, freqs_hz, phases):
            out += a * np.sin(2.0 * np.pi * fr * t_s + ph)
        return out

    return f


@dataclass(frozen=True)
class SpeedProfile:
    """Signed rotation speed and exactly integrated angle over ``[0, seconds]``.

    Attributes
    ----------
    name : str
        Profile name (one of :data:`PROFILE_NAMES`).
    seconds : float
        Duration covered by the precomputed integral, s.  Outside it the speed
        is held at its end value (extrapolated linearly in angle).
    direction : int
        +1 counter-clockwise as seen in the video, -1 clockwise.
    angle0_rad : float
        Angle at ``t_s = 0``, rad.
    """

    name: str
    seconds: float
    direction: int
    angle0_rad: float
    _magnitude: Callable[[np.ndarray], np.ndarray] = field(repr=False)
    _grid_t_s: np.ndarray = field(repr=False)
    _grid_m: np.ndarray = field(repr=False)
    _grid_rev: np.ndarray = field(repr=False)

    def rev_per_s(self, t_s: np.ndarray | float) -> np.ndarray:
        """Signed speed, rev/s, same shape as ``t_s`` (s)."""
        t = np.clip(np.asarray(t_s, dtype=np.float64), 0.0, self.seconds)
        return self.direction * self._magnitude(t)

    def angle_rad(self, t_s: np.ndarray | float) -> np.ndarray:
        """Angle, rad (unwrapped), same shape as ``t_s`` (s)."""
        t = np.asarray(t_s, dtype=np.float64)
        grid, m, rev = self._grid_t_s, self._grid_m, self._grid_rev
        tc = np.clip(t, 0.0, self.seconds)
        i = np.clip(np.searchsorted(grid, tc, side="right") - 1, 0, len(grid) - 2)
        h = grid[i + 1] - grid[i]
        x = (tc - grid[i]) / h
        # Cubic Hermite basis: exact for cubics, error ~ h^4 |m'''| / 384.
        h00 = (1 + 2 * x) * (1 - x) ** 2
        h10 = x * (1 - x) ** 2
        h01 = x * x * (3 - 2 * x)
        h11 = x * x * (x - 1)
        rev_t = h00 * rev[i] + h10 * h * m[i] + h01 * rev[i + 1] + h11 * h * m[i + 1]
        # Beyond the ends the speed is held, so the angle continues linearly.
        rev_t = rev_t + (t - tc) * np.where(t > self.seconds, m[-1], m[0])
        return self.angle0_rad + self.direction * 2.0 * np.pi * rev_t


def _magnitude_fn(name: str, seconds: float, v: float, rng: np.random.Generator, kw: dict) -> Callable:
    T = seconds
    if name == "constant":
        return lambda t: np.full_like(np.asarray(t, dtype=np.float64), v)
    if name == "steady":
        fl = _fluctuation(rng, float(kw.pop("fluctuation", 0.02)))
        return lambda t: v * (1.0 + fl(t))
    fl = _fluctuation(rng, float(kw.pop("fluctuation", 0.01)))
    if name == "runup":
        t0 = float(kw.pop("start_s", min(0.5, 0.05 * T)))
        t1 = float(kw.pop("end_s", 0.85 * T))
        return lambda t: v * _raised_cosine(t, t0, t1) * (1.0 + fl(t))
    if name == "rundown":
        t0 = float(kw.pop("start_s", 0.1 * T))
        t1 = float(kw.pop("end_s", T))
        floor = float(kw.pop("end_fraction", 0.03))
        return lambda t: v * (1.0 - (1.0 - floor) * _raised_cosine(t, t0, t1)) * (1.0 + fl(t))
    if name == "stopstart":
        still = float(kw.pop("standstill_s", min(1.0, 0.15 * T)))
        t_coast = float(kw.pop("coast_start_s", 0.2 * T))
        t_zero = t_coast + float(kw.pop("coast_s", 0.3 * T))
        t_go = t_zero + still
        t_full = t_go + float(kw.pop("start_s", 0.25 * T))

        def m(t):
            down = 1.0 - _raised_cosine(t, t_coast, t_zero)
            up = _raised_cosine(t, t_go, t_full)
            return v * np.where(t < t_go, down, up) * (1.0 + fl(t))

        return m
    raise InputError(f"unknown speed profile {name!r}; expected one of {', '.join(PROFILE_NAMES)}")


def make_profile(
    name: str,
    seconds: float,
    max_rev_per_s: float = 10.0,
    direction: int = +1,
    seed: int = 0,
    angle0_rad: float = 0.0,
    **kw,
) -> SpeedProfile:
    """Build a speed profile.

    Parameters
    ----------
    name : str
        ``runup`` (standstill -> max, raised cosine, +-1 % slow ripple),
        ``steady`` (max with +-2 % ripple at 0.2-0.5 Hz), ``rundown`` (max -> 3 %
        of max), ``stopstart`` (run, coast to 0, stand still ~1 s, start again),
        ``constant`` (exactly ``max_rev_per_s``).
    seconds : float
        Duration, s (> 0).
    max_rev_per_s : float
        Nominal top speed magnitude, rev/s (> 0).
    direction : {+1, -1}
        +1 counter-clockwise as seen in the video, -1 clockwise.
    seed : int
        Seed of the ripple frequencies and phases.
    angle0_rad : float
        Angle at t = 0, rad.
    **kw
        Profile specifics: ``fluctuation`` (relative peak ripple), ``start_s``,
        ``end_s`` (runup/rundown ramp), ``end_fraction`` (rundown floor),
        ``coast_start_s``, ``coast_s``, ``standstill_s``, ``start_s`` (stopstart).

    Returns
    -------
    SpeedProfile
    """
    if name not in PROFILE_NAMES:
        raise InputError(f"unknown speed profile {name!r}; expected one of {', '.join(PROFILE_NAMES)}")
    if not np.isfinite(seconds) or seconds <= 0:
        raise InputError(f"profile seconds must be > 0, got {seconds}")
    if not np.isfinite(max_rev_per_s) or max_rev_per_s <= 0:
        raise InputError(f"max_rev_per_s must be > 0, got {max_rev_per_s}")
    if direction not in (1, -1):
        raise InputError(f"direction must be +1 or -1, got {direction}")
    rng = np.random.default_rng([int(seed), 0x5EED01])
    kw = dict(kw)
    mag = _magnitude_fn(name, float(seconds), float(max_rev_per_s), rng, kw)
    if kw:
        raise InputError(f"unknown option(s) for profile {name!r}: {', '.join(sorted(kw))}")

    n = max(2, int(np.ceil(seconds / _GRID_DT_S)) + 1)
    grid = np.linspace(0.0, float(seconds), n)
    m = mag(grid)
    mid = mag(0.5 * (grid[1:] + grid[:-1]))
    # Simpson per interval: exact for cubics, so the accumulated error is tiny.
    inc = np.diff(grid) / 6.0 * (m[:-1] + 4.0 * mid + m[1:])
    rev = np.concatenate(([0.0], np.cumsum(inc)))
    return SpeedProfile(name, float(seconds), int(direction), float(angle0_rad), mag, grid, m, rev)
