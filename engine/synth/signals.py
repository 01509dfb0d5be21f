"""Analytic test signals for order tracking (tests, benches, demos).

Speed profiles with a closed-form angle, shaft-locked components plus a
fixed-frequency line and noise, and tacho pulses rendered from the true
angle. Every stochastic step takes a seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Profile", "profile", "synth_signal", "render_tacho", "DEFAULT_ORDERS"]

#: (order, amplitude) of the shaft-locked components (as MATLAB's examples: 1, 2.5, 7.3).
DEFAULT_ORDERS = ((1.0, 1.0), (2.5, 0.5), (7.3, 0.2))


@dataclass(frozen=True)
class Profile:
    """A speed profile with its exact angle: ``angle_rev(t)``, ``rev_per_s(t)``."""

    kind: str
    duration_s: float
    v0: float
    v1: float
    fluct_amp: float = 0.0
    fluct_hz: float = 0.5

    def rev_per_s(self, t_s):
        t = np.asarray(t_s, dtype=float)
        T, a, b = self.duration_s, self.v0, self.v1
        if self.kind == "linear":
            return a + (b - a) * t / T
        if self.kind == "quadratic":
            return a + (b - a) * (t / T) ** 2
        if self.kind == "fluct":
            return a + self.fluct_amp * np.sin(2 * np.pi * self.fluct_hz * t)
        raise ValueError(self.kind)

    def angle_rev(self, t_s):
        t = np.asarray(t_s, dtype=float)
        T, a, b = self.duration_s, self.v0, self.v1
        if self.kind == "linear":
            return a * t + 0.5 * (b - a) * t**2 / T
        if self.kind == "quadratic":
            return a * t + (b - a) * t**3 / (3 * T**2)
        if self.kind == "fluct":
            w = 2 * np.pi * self.fluct_hz
            return a * t + self.fluct_amp * (1 - np.cos(w * t)) / w
        raise ValueError(self.kind)


def profile(kind: str, duration_s: float = 10.0) -> Profile:
    """Named profiles: ``runup`` (10->50 rev/s linear), ``runup_quad``
    (10->50 quadratic), ``rundown`` (50->10 linear), ``fluct`` (30 +- 6 rev/s
    at 0.5 Hz), ``const`` (30 rev/s)."""
    return {
        "runup": Profile("linear", duration_s, 10.0, 50.0),
        "runup_quad": Profile("quadratic", duration_s, 10.0, 50.0),
        "rundown": Profile("linear", duration_s, 50.0, 10.0),
        "fluct": Profile("fluct", duration_s, 30.0, 30.0, fluct_amp=6.0, fluct_hz=0.5),
        "const": Profile("linear", duration_s, 30.0, 30.0),
    }[kind]


def synth_signal(
    prof: Profile,
    fs_hz: float,
    *,
    orders=DEFAULT_ORDERS,
    fixed_hz: float | None = 120.0,
    fixed_amp: float = 0.5,
    noise_rms: float = 0.01,
    extra_orders=(),
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Shaft-locked orders + a fixed-frequency line + white noise.

    Returns
    -------
    t_s : ndarray, shape (n,)
    x : ndarray, shape (n,)
        sum_k A_k sin(2 pi o_k theta(t) + phi_k) + B sin(2 pi F t) + noise.
    """
    rng = np.random.default_rng(seed)
    n = int(round(prof.duration_s * fs_hz))
    t = np.arange(n) / fs_hz
    th = prof.angle_rev(t)
    x = np.zeros(n)
    for o, a in tuple(orders) + tuple(extra_orders):
        x += a * np.sin(2 * np.pi * o * th + rng.uniform(0, 2 * np.pi))
    if fixed_hz:
        x += fixed_amp * np.sin(2 * np.pi * fixed_hz * t + 0.3)
    if noise_rms:
        x += rng.normal(0.0, noise_rms, n)
    return t, x


def render_tacho(
    prof: Profile,
    fs_hz: float,
    *,
    pulses_per_rev: int = 1,
    jitter_s: float = 0.0,
    drop: tuple[int, ...] = (),
    extra: tuple[float, ...] = (),
    rise_samples: float = 3.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Tacho pulse train rendered from the true angle.

    Pulse k rises at the instant theta = (k + 0.25) / pulses_per_rev (plus
    Gaussian ``jitter_s``), ramps linearly over ``rise_samples`` samples to 1,
    stays high for a third of the pulse period and falls. ``drop`` removes
    pulses by index (missed pulses); ``extra`` adds spurious pulses at those
    times (s).

    Returns
    -------
    x : ndarray, shape (n,)
    t_rise_s : ndarray
        True rise-centre times of the kept pulses (s).
    """
    rng = np.random.default_rng(seed)
    n = int(round(prof.duration_s * fs_hz))
    t = np.arange(n) / fs_hz
    th = prof.angle_rev(t) * pulses_per_rev
    k = np.arange(int(np.floor(th[-1] - 0.25)) + 1)
    tk = np.interp(k + 0.25, th, t)
    # refine the inverse (np.interp of a sampled angle is only ~1e-9 s accurate)
    for _ in range(3):
        tk -= (prof.angle_rev(tk) * pulses_per_rev - (k + 0.25)) / (prof.rev_per_s(tk) * pulses_per_rev)
    tk = tk + rng.normal(0.0, jitter_s, tk.size) if jitter_s else tk
    keep = np.ones(tk.size, bool)
    keep[list(drop)] = False
    starts = np.sort(np.concatenate([tk[keep], np.asarray(extra, float)]))
    period = np.interp(starts, t, 1.0 / (prof.rev_per_s(t) * pulses_per_rev))
    x = np.zeros(n)
    rise = rise_samples / fs_hz
    width = period / 3.0
    for s, w in zip(starts, width):
        i0 = max(0, int(np.floor((s - rise) * fs_hz)))
        i1 = min(n, int(np.ceil((s + w + rise) * fs_hz)) + 1)
        tt = t[i0:i1]
        up = np.clip((tt - (s - rise / 2)) / rise, 0, 1)
        down = np.clip(((s + w + rise / 2) - tt) / rise, 0, 1)
        x[i0:i1] = np.maximum(x[i0:i1], np.minimum(up, down))
    return x, tk[keep]
