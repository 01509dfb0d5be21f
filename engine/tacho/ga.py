"""A small real-coded genetic algorithm (paper section 2.4.3) and a local refiner.

Both minimise a vectorised objective ``f(X) -> costs`` where ``X`` has shape
(n, d): they know nothing about templates or images, so any problem can use
them. Selection, crossover and mutation follow MATLAB's ``ga`` defaults the
paper relied on: elitism, scattered crossover, shrinking Gaussian mutation
``sigma_g = sigma_{g-1} (1 - c g / G)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

Objective = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class GAConfig:
    """GA settings; the defaults are the paper's (MATLAB ``ga``) ones."""

    population: int = 100
    elite_fraction: float = 0.05
    crossover_fraction: float = 0.8
    sigma0: float = 1.0
    shrink: float = 1.0
    generations: int = 40


PAPER_GA = GAConfig()


@dataclass
class GAResult:
    x: np.ndarray
    cost: float
    n_evals: int
    best_per_generation: list[float] = field(default_factory=list)


def _rank_select(costs: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Stochastic uniform selection on rank-scaled fitness (MATLAB default)."""
    order = np.argsort(costs, kind="stable")
    ranks = np.empty(len(costs))
    ranks[order] = np.arange(1, len(costs) + 1)
    expectation = 1.0 / np.sqrt(ranks)
    cdf = np.cumsum(expectation / expectation.sum())
    step = 1.0 / n
    pointers = rng.uniform(0.0, step) + step * np.arange(n)
    return np.minimum(np.searchsorted(cdf, pointers), len(costs) - 1)


def minimize(
    objective: Objective,
    lower: np.ndarray,
    upper: np.ndarray,
    rng: np.random.Generator,
    config: GAConfig = PAPER_GA,
    initial: np.ndarray | None = None,
) -> GAResult:
    """Minimise ``objective`` inside the box ``[lower, upper]``.

    Parameters
    ----------
    objective : callable
        ``f(X)`` with ``X`` of shape (n, d) returns costs of shape (n,).
    lower, upper : ndarray, shape (d,)
        Bounds; the mutation scale is ``sigma * (upper - lower)``.
    rng : numpy Generator
        The only source of randomness (seed it for reproducible results).
    config : GAConfig
    initial : ndarray, shape (k, d), optional
        Individuals seeded into the first population (warm start); the rest
        is drawn uniformly in the box.

    Returns
    -------
    GAResult
    """
    lower = np.asarray(lower, dtype=np.float64)
    upper = np.asarray(upper, dtype=np.float64)
    d = lower.size
    n = int(config.population)
    span = upper - lower
    pop = lower + rng.random((n, d)) * span
    if initial is not None:
        init = np.clip(np.atleast_2d(initial)[:n], lower, upper)
        pop[: len(init)] = init
    costs = np.asarray(objective(pop), dtype=np.float64)
    n_evals = n
    n_elite = max(1, int(np.ceil(config.elite_fraction * n)))
    n_cross = int(round(config.crossover_fraction * (n - n_elite)))
    n_mut = n - n_elite - n_cross
    sigma = config.sigma0
    history = [float(costs.min())]
    for g in range(1, config.generations + 1):
        sigma = sigma * max(0.0, 1.0 - config.shrink * g / config.generations)
        order = np.argsort(costs, kind="stable")
        elite = pop[order[:n_elite]]
        parents = pop[_rank_select(costs, 2 * n_cross + n_mut, rng)]
        pa, pb = parents[:n_cross], parents[n_cross : 2 * n_cross]
        mask = rng.random((n_cross, d)) < 0.5
        kids_cross = np.where(mask, pa, pb)
        kids_mut = parents[2 * n_cross :] + rng.standard_normal((n_mut, d)) * (sigma * span)
        kids = np.clip(np.vstack([kids_cross, kids_mut]), lower, upper)
        kid_costs = np.asarray(objective(kids), dtype=np.float64)
        n_evals += len(kids)
        pop = np.vstack([elite, kids])
        costs = np.concatenate([costs[order[:n_elite]], kid_costs])
        history.append(float(costs.min()))
    best = int(np.argmin(costs))
    return GAResult(x=pop[best].copy(), cost=float(costs[best]), n_evals=n_evals, best_per_generation=history)


def refine(
    objective: Objective,
    x0: np.ndarray,
    step: np.ndarray,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    iterations: int = 3,
    shrink: float = 0.5,
) -> tuple[np.ndarray, float, int]:
    """Sub-grid local refinement by per-axis parabolic interpolation.

    Each iteration scores the centre and ``x +- step_i e_i`` in one batch,
    moves every coordinate to the vertex of its parabola (limited to one step)
    and keeps the move only if the batch-evaluated result is better. Steps
    shrink by ``shrink`` each iteration.

    Returns
    -------
    x : ndarray, shape (d,)
    cost : float
    n_evals : int
    """
    x = np.asarray(x0, dtype=np.float64).copy()
    step = np.asarray(step, dtype=np.float64).copy()
    d = x.size
    lo = np.full(d, -np.inf) if lower is None else np.asarray(lower, dtype=np.float64)
    hi = np.full(d, np.inf) if upper is None else np.asarray(upper, dtype=np.float64)
    eye = np.eye(d)
    n_evals = 0
    cost = None
    for _ in range(iterations):
        probes = np.vstack([x, x + eye * step, x - eye * step])
        probes = np.clip(probes, lo, hi)
        c = np.asarray(objective(probes), dtype=np.float64)
        n_evals += len(probes)
        c0, cp, cm = c[0], c[1 : d + 1], c[d + 1 :]
        curv = cp + cm - 2.0 * c0
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = np.where(curv > 1e-12, 0.5 * (cm - cp) / curv, np.where(cp < cm, 1.0, -1.0))
        delta = np.clip(delta, -1.0, 1.0) * step
        # also allow the best single probe in case the parabola model is poor
        cand = np.vstack([np.clip(x + delta, lo, hi), probes[np.argmin(c)]])
        cc = np.asarray(objective(cand), dtype=np.float64)
        n_evals += 2
        k = int(np.argmin(cc))
        if cc[k] < c0:
            x, cost = cand[k], float(cc[k])
        else:
            cost = float(c0)
        step = step * shrink
    if cost is None:
        cost = float(np.asarray(objective(x[None]))[0])
        n_evals += 1
    return x, cost, n_evals
