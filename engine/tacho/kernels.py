"""Compiled inner loops of the template matcher (numba).

The tracker scores a few hundred template candidates per frame, each a few
hundred bilinear samples. Written with numpy, every candidate batch costs
some twenty array operations of a few microseconds each, and that overhead,
not arithmetic, dominated the frame time. These kernels fuse the sample
geometry, the bilinear gather and the weighted sums of one batch into one
loop. They compute exactly what the numpy reference does
(:func:`engine.tacho.templates.hex_band_samples` / :func:`engine.tacho.templates.logo_points`
followed by :func:`engine.tacho.templates.bilinear`; ``tests/test_kernels.py``
holds them to it), except that the bilinear weights are exact where
``cv2.remap`` rounds them to 1/32 px, and that the samples are summed in
fixed point (see below).

Compiled code is cached on disk (``cache=True``; ``NUMBA_CACHE_DIR`` moves
the cache where the package directory is read-only), so only the first
process after an install pays the compilation.

Reproducible by construction: the kernels are compiled without
``fastmath``, so every floating-point operation is IEEE-exact as written,
whatever numba and LLVM inline, vectorise or cache. With ``fastmath``, the
band GA compiled first (``warm()``, as every pool worker does) scored
candidates 1 ulp away from the same GA loaded from the cache by the next
process; on a video where the tracker is lost that grew into another track
(a cold and a warm cache 28-55 % RMS of the top speed apart). What
``fastmath`` bought was the vectorised sum over a line's samples: each
sample is therefore rounded to a multiple of :data:`FIXED_STEP` and summed
as an int64. Integer addition is associative, so the loop vectorises
without ``fastmath`` and its sum does not depend on the order (the
rounding, 1e-12 of a sample, is far below anything a fitness resolves).
The gather uses unsigned flat indices (no negative-index wraparound), which
won back the rest: the kernels are as fast as the ``fastmath`` ones were.
"""

from __future__ import annotations

import math

import numpy as np

from .ga import minimize, refine
from .templates import COS30, TAN30, BandGrid, LogoGrid, bilinear, hex_band_samples, logo_points

try:
    from numba import njit
except ImportError:  # pragma: no cover - numba is a base dependency; the numpy path stays correct
    njit = None


def band_scores_reference(img, params, t_frac, grid: BandGrid) -> np.ndarray:
    """The numpy formulation of :func:`band_scores` (the definition it is tested against)."""
    params = np.atleast_2d(np.asarray(params, dtype=np.float64))
    X, Y, w = hex_band_samples(params, params[:, 2] * t_frac, grid)
    per_line = bilinear(img, X, Y).sum(axis=2)  # (P, n_depth): samples of a line weigh the same
    n_line = X.shape[2]
    agree = (w * per_line).sum(axis=1) + n_line * np.where(w < 0, -w, 0.0).sum(axis=1)
    return agree / (n_line * np.abs(w).sum(axis=1))


def logo_sums_reference(img, inner_xy, axis_angle, params, grid: LogoGrid):
    """The numpy formulation of :func:`logo_sums`."""
    X, Y, w = logo_points(np.asarray(inner_xy, dtype=np.float64), axis_angle, params, grid)
    return w.sum(axis=1), (w * bilinear(img, X, Y)).sum(axis=1)


#: The fixed-point step the kernels round each (weighted) sample to before summing it as an int64.
FIXED_STEP = 2.0**-40
_FIXED_SCALE = 2.0**40

if njit is not None:
    # no fastmath: it let the result depend on how (and in which caller) a loop was compiled
    _jit = njit(cache=True, nogil=True, fastmath=False)

    @_jit
    def _band_scores(img, params, t_frac, unit, depth, sign, depth_step, n_lam, out):
        h, w = img.shape
        # clamping to the image == border replicate; the 1e-9 keeps x0 + 1 inside
        x_max, y_max = w - 1.0 - 1e-9, h - 1.0 - 1e-9
        # unsigned flat indices: the clamp keeps them inside, and numba adds no
        # negative-index wraparound to the gather (img is C-contiguous: a view)
        flat = img.ravel()
        uw = np.uint64(w)
        one = np.uint64(1)
        n = unit.shape[1]
        for p in range(params.shape[0]):
            x, y, r, th = params[p, 0], params[p, 1], params[p, 2], params[p, 3]
            t = r * t_frac
            c = math.cos(th)
            s = math.sin(th)
            agree = 0.0
            total = 0.0
            for d in range(depth.size):
                rho = r * COS30 + depth[d] * t
                wd = sign[d] * (2.0 * rho * TAN30 / n_lam) * depth_step[d] * t
                rc, rs = rho * c, rho * s
                line = 0  # fixed point: an integer sum vectorises without fastmath, in any order
                for i in range(n):
                    a0 = unit[0, i]
                    b0 = unit[1, i]
                    X = min(max(x + (rc * a0 - rs * b0), 0.0), x_max)
                    Y = min(max(y - (rs * a0 + rc * b0), 0.0), y_max)
                    x0 = np.uint64(X)
                    y0 = np.uint64(Y)
                    fx = X - x0
                    fy = Y - y0
                    k = y0 * uw + x0
                    top = flat[k] + (flat[k + one] - flat[k]) * fx
                    bot = flat[k + uw] + (flat[k + uw + one] - flat[k + uw]) * fx
                    line += int((top + (bot - top) * fy) * _FIXED_SCALE)
                agree += wd * (line * FIXED_STEP)
                if wd < 0.0:
                    agree -= n * wd  # outside samples agree where the image is 0
                total += abs(wd)
            out[p] = agree / (n * total) if total > 0.0 else 0.0

    # The bilinear sample below is written out again in _logo_sums on
    # purpose: as a shared helper (inline="always") both kernels measured
    # twice as slow.
    @_jit
    def _logo_sums(img, cx, cy, axis_angle, params, basis_x, basis_y, weight, area, ink):
        h, w = img.shape
        x_max, y_max = w - 1.0 - 1e-9, h - 1.0 - 1e-9
        flat = img.ravel()
        uw = np.uint64(w)
        one = np.uint64(1)
        n = weight.size
        w_sum = 0.0
        for i in range(n):
            w_sum += weight[i]
        for p in range(params.shape[0]):
            s, wd, wr, rr, dth = params[p, 0], params[p, 1], params[p, 2], params[p, 3], params[p, 4]
            phi = axis_angle + dth
            c = math.cos(phi)
            sn = math.sin(phi)
            ur_x, ur_y, ut_x, ut_y = c, -sn, -sn, -c
            w1 = wr * wd
            w2 = (1.0 - wr) * wd
            kx0, kx1, kx2, kx3 = ur_x * rr, ur_x * s, -ut_x * w1, ut_x * w2
            ky0, ky1, ky2, ky3 = ur_y * rr, ur_y * s, -ut_y * w1, ut_y * w2
            s2 = s * s
            acc = 0  # fixed point, as in _band_scores
            for i in range(n):
                X = cx + kx0 * basis_x[0, i] + kx1 * basis_x[1, i] + kx2 * basis_x[2, i] \
                    + kx3 * basis_x[3, i] + s * basis_x[4, i]
                Y = cy + ky0 * basis_y[0, i] + ky1 * basis_y[1, i] + ky2 * basis_y[2, i] \
                    + ky3 * basis_y[3, i] + s * basis_y[4, i]
                X = min(max(X, 0.0), x_max)
                Y = min(max(Y, 0.0), y_max)
                x0 = np.uint64(X)
                y0 = np.uint64(Y)
                fx = X - x0
                fy = Y - y0
                k = y0 * uw + x0
                top = flat[k] + (flat[k + one] - flat[k]) * fx
                bot = flat[k + uw] + (flat[k + uw + one] - flat[k + uw]) * fx
                acc += int(weight[i] * (top + (bot - top) * fy) * _FIXED_SCALE)
            area[p] = w_sum * s2
            ink[p] = (acc * FIXED_STEP) * s2


def band_scores(img: np.ndarray, params: np.ndarray, t_frac: float, grid: BandGrid) -> np.ndarray:
    """Fitness in [0, 1] of two-sided hexagon bands on ``img`` (1 - SAD / area).

    The fraction of band samples where template and image agree: 1 inside
    the edge, 0 outside, each depth line weighted by its area — the paper's
    binary-template match restricted to the band's own neighbourhood.

    Parameters
    ----------
    img : ndarray, shape (H, W), float32
        Search image (1 inside the template's foreground, 0 outside).
    params : ndarray, shape (P, 4)
        Rows ``(x, y, r, theta)``, px and rad.
    t_frac : float
        Band thickness as a fraction of the circumradius.
    grid : BandGrid

    Returns
    -------
    ndarray, shape (P,)
    """
    if njit is None:
        return band_scores_reference(img, params, t_frac, grid)
    params = _f64(np.atleast_2d(params))
    out = np.empty(params.shape[0], np.float64)
    _band_scores(_f32(img), params, float(t_frac),
                 grid.unit_f64, grid.depth, grid.sign, grid.depth_step, float(grid.lam.size), out)
    return out


def logo_sums(img: np.ndarray, inner_xy, axis_angle: float, params: np.ndarray,
              grid: LogoGrid) -> tuple[np.ndarray, np.ndarray]:
    """Area and ink-weighted area of "8.8" logo candidates on ``img``.

    Parameters
    ----------
    img : ndarray, shape (H, W), float32
        Ink image (1 on the strokes).
    inner_xy : (float, float)
        Inner-hexagon centre, px.
    axis_angle : float
        Direction of the chosen diagonal's end, rad.
    params : ndarray, shape (P, 5)
        Rows ``(s, w, wr, r, dtheta)`` as in :func:`engine.tacho.templates.logo_points`.

    Returns
    -------
    area, ink : ndarray, shape (P,)
        ``sum(w)`` and ``sum(w * img)`` over each candidate's sample points.
    """
    if njit is None:
        return logo_sums_reference(img, inner_xy, axis_angle, params, grid)
    params = _f64(np.atleast_2d(params))
    area = np.empty(params.shape[0], np.float64)
    ink = np.empty(params.shape[0], np.float64)
    _logo_sums(_f32(img), float(inner_xy[0]), float(inner_xy[1]),
               float(axis_angle), params, grid.basis_x, grid.basis_y, grid.weight, area, ink)
    return area, ink


# --- the GA and the refiner on the band objective, compiled ------------------
#
# engine.tacho.ga's minimize()/refine() spend more time in numpy call overhead per
# generation than the band kernel spends scoring. These are the same two
# algorithms step for step, on the band objective only; the random numbers
# are drawn in Python from the caller's Generator, in the very order
# ga.minimize draws them, so both give the same result for the same stream
# (tests/test_kernels.py checks it).


def draw_ga_randoms(rng: np.random.Generator, n: int, d: int, n_cross: int, n_mut: int, generations: int):
    """The random numbers :func:`engine.tacho.ga.minimize` would draw, in its order."""
    init = rng.random((n, d))
    m = 2 * n_cross + n_mut
    u_sel = np.empty(generations + 1)
    mask = np.empty((generations + 1, n_cross, d))
    normal = np.empty((generations + 1, n_mut, d))
    for g in range(1, generations + 1):
        u_sel[g] = rng.uniform(0.0, 1.0 / m)
        mask[g] = rng.random((n_cross, d))
        normal[g] = rng.standard_normal((n_mut, d))
    return init, u_sel, mask, normal


# The objective is picked by ``kind`` with its data in fixed slots (numba
# caches functions, not closures over other compiled functions):
#   BAND: A1 = unit, v1 = depth, v2 = sign, v3 = depth_step, f = (t_frac, n_lam)
#   LOGO: A1 = basis_x, A2 = basis_y, v1 = weight, f = (cx, cy, axis_angle, mask_ink, mask_area);
#         cost = (area - 2 ink + mask_ink mask_area) / mask_area, the SAD of the logo in its mask
BAND, LOGO = 0, 1

if njit is not None:

    @_jit
    def _costs(kind, img, P, A1, A2, v1, v2, v3, f):
        n = P.shape[0]
        out = np.empty(n)
        if kind == BAND:
            _band_scores(img, P, f[0], A1, v1, v2, v3, f[1], out)
            return 1.0 - out
        area = np.empty(n)
        ink = np.empty(n)
        _logo_sums(img, f[0], f[1], f[2], P, A1, A2, v1, area, ink)
        return (area - 2.0 * ink + f[3] * f[4]) / f[4]

    @_jit
    def _stable_argsort(a):
        # insertion sort: populations are small, and it must be stable like numpy's
        n = a.size
        order = np.arange(n)
        for i in range(1, n):
            k = order[i]
            j = i - 1
            while j >= 0 and a[order[j]] > a[k]:
                order[j + 1] = order[j]
                j -= 1
            order[j + 1] = k
        return order

    @_jit
    def _ga(kind, img, lower, upper, pop, u_sel, mask, normal, sigma0, shrink, n_elite, A1, A2, v1, v2, v3, f):
        n, d = pop.shape
        n_cross = mask.shape[1]
        n_mut = normal.shape[1]
        m = 2 * n_cross + n_mut
        generations = u_sel.size - 1
        span = upper - lower
        costs = _costs(kind, img, pop, A1, A2, v1, v2, v3, f)
        n_evals = n
        sigma = sigma0
        kids = np.empty((n_cross + n_mut, d))
        for g in range(1, generations + 1):
            sigma = sigma * max(0.0, 1.0 - shrink * g / generations)
            order = _stable_argsort(costs)
            # rank-scaled stochastic uniform selection
            expectation = np.empty(n)
            for k in range(n):
                expectation[order[k]] = 1.0 / math.sqrt(k + 1.0)
            total = 0.0
            for k in range(n):
                total += expectation[k]
            cdf = np.empty(n)
            run = 0.0
            for k in range(n):
                run += expectation[k] / total
                cdf[k] = run
            parents = np.empty(m, np.int64)
            step = 1.0 / m
            j = 0
            for k in range(m):  # pointers increase: one merge pass (searchsorted, side left)
                p = u_sel[g] + step * k
                while j < n and cdf[j] < p:
                    j += 1
                parents[k] = min(j, n - 1)
            for k in range(n_cross):
                for j in range(d):
                    a = pop[parents[k], j] if mask[g, k, j] < 0.5 else pop[parents[n_cross + k], j]
                    kids[k, j] = min(max(a, lower[j]), upper[j])
            for k in range(n_mut):
                for j in range(d):
                    a = pop[parents[2 * n_cross + k], j] + normal[g, k, j] * (sigma * span[j])
                    kids[n_cross + k, j] = min(max(a, lower[j]), upper[j])
            kid_costs = _costs(kind, img, kids, A1, A2, v1, v2, v3, f)
            n_evals += kids.shape[0]
            new_pop = np.empty_like(pop)
            new_costs = np.empty(n)
            for k in range(n_elite):
                new_pop[k] = pop[order[k]]
                new_costs[k] = costs[order[k]]
            new_pop[n_elite:] = kids
            new_costs[n_elite:] = kid_costs
            pop = new_pop
            costs = new_costs
        best = np.argmin(costs)
        return pop[best].copy(), costs[best], n_evals

    @_jit
    def _refine(kind, img, x, step, lower, upper, iterations, shrink, A1, A2, v1, v2, v3, f):
        d = x.size
        x = x.copy()
        step = step.copy()
        n_evals = 0
        cost = np.nan
        for _ in range(iterations):
            probes = np.empty((2 * d + 1, d))
            for k in range(2 * d + 1):
                probes[k] = x
            for i in range(d):
                probes[1 + i, i] += step[i]
                probes[1 + d + i, i] -= step[i]
            for k in range(2 * d + 1):
                for i in range(d):
                    probes[k, i] = min(max(probes[k, i], lower[i]), upper[i])
            c = _costs(kind, img, probes, A1, A2, v1, v2, v3, f)
            n_evals += 2 * d + 1
            cand = np.empty((2, d))
            for i in range(d):
                c0, cp, cm = c[0], c[1 + i], c[1 + d + i]
                curv = cp + cm - 2.0 * c0
                if curv > 1e-12:
                    delta = 0.5 * (cm - cp) / curv
                else:
                    delta = 1.0 if cp < cm else -1.0
                delta = min(max(delta, -1.0), 1.0) * step[i]
                cand[0, i] = min(max(x[i] + delta, lower[i]), upper[i])
            cand[1] = probes[np.argmin(c)]
            cc = _costs(kind, img, cand, A1, A2, v1, v2, v3, f)
            n_evals += 2
            k = np.argmin(cc)
            if cc[k] < c[0]:
                x = cand[k].copy()
                cost = cc[k]
            else:
                cost = c[0]
            step = step * shrink
        return x, cost, n_evals


_NONE2 = np.zeros((1, 1))
_NONE1 = np.zeros(1)


def _band_slots(grid: BandGrid, t_frac: float):
    return (grid.unit_f64, _NONE2, grid.depth, grid.sign, grid.depth_step,
            np.array([float(t_frac), float(grid.lam.size)]))


def _logo_slots(grid: LogoGrid, inner_xy, axis_angle: float, mask_ink: float, mask_area: float):
    return (grid.basis_x, grid.basis_y, grid.weight, _NONE1, _NONE1,
            np.array([float(inner_xy[0]), float(inner_xy[1]), float(axis_angle), float(mask_ink), float(mask_area)]))


def _f64(a) -> np.ndarray:
    """float64, C-contiguous: every call site passes the one specialisation each kernel is compiled for."""
    return np.ascontiguousarray(a, dtype=np.float64)


def _f32(img) -> np.ndarray:
    return np.ascontiguousarray(img, dtype=np.float32)


def _run_ga(kind, slots, img, lower, upper, rng, config, initial):
    lower = _f64(lower)
    upper = _f64(upper)
    n, d = int(config.population), lower.size
    n_elite = max(1, int(np.ceil(config.elite_fraction * n)))
    n_cross = int(round(config.crossover_fraction * (n - n_elite)))
    n_mut = n - n_elite - n_cross
    init, u_sel, mask, normal = draw_ga_randoms(rng, n, d, n_cross, n_mut, int(config.generations))
    pop = lower + init * (upper - lower)
    if initial is not None:
        ini = np.clip(np.atleast_2d(initial)[:n], lower, upper)
        pop[: len(ini)] = ini
    x, cost, n_evals = _ga(kind, _f32(img), lower, upper, _f64(pop), u_sel, mask, normal,
                           float(config.sigma0), float(config.shrink), int(n_elite), *slots)
    return x, float(cost), int(n_evals)


def _run_refine(kind, slots, img, x0, step, lower, upper, iterations, shrink):
    img = _f32(img)
    x, cost, n_evals = _refine(kind, img, _f64(x0), _f64(step), _f64(lower), _f64(upper), int(iterations),
                               float(shrink), *slots)
    if not np.isfinite(cost):  # no iteration: score the start
        cost = float(_costs(kind, img, _f64(x[None]), *slots)[0])
        n_evals += 1
    return x, float(cost), int(n_evals)


def ga_band(img, lower, upper, rng, config, t_frac: float, grid: BandGrid, initial=None):
    """:func:`engine.tacho.ga.minimize` of ``1 - band_scores`` (same algorithm, same random stream).

    Returns
    -------
    x : ndarray, shape (4,)
    cost : float
    n_evals : int
    """
    if njit is None:
        res = minimize(lambda P: 1.0 - band_scores(img, P, t_frac, grid), lower, upper, rng, config, initial)
        return res.x, res.cost, res.n_evals
    return _run_ga(BAND, _band_slots(grid, t_frac), img, lower, upper, rng, config, initial)


def refine_band(img, x0, step, lower, upper, iterations: int, shrink: float, t_frac: float, grid: BandGrid):
    """:func:`engine.tacho.ga.refine` of ``1 - band_scores``: ``(x, cost, n_evals)``."""
    if njit is None:
        return refine(lambda P: 1.0 - band_scores(img, P, t_frac, grid), x0, step, lower, upper, iterations, shrink)
    return _run_refine(BAND, _band_slots(grid, t_frac), img, x0, step, lower, upper, iterations, shrink)


def logo_costs(img, inner_xy, axis_angle, params, grid: LogoGrid, mask_ink: float, mask_area: float) -> np.ndarray:
    """SAD cost of logo candidates in their mask: ``(area - 2 ink + mask_ink mask_area) / mask_area``."""
    area, ink = logo_sums(img, inner_xy, axis_angle, params, grid)
    return (area - 2.0 * ink + mask_ink * mask_area) / mask_area


def ga_logo(img, lower, upper, rng, config, inner_xy, axis_angle, grid: LogoGrid, mask_ink, mask_area, initial=None):
    """:func:`engine.tacho.ga.minimize` of :func:`logo_costs` (same algorithm, same random stream)."""
    if njit is None:
        res = minimize(lambda P: logo_costs(img, inner_xy, axis_angle, P, grid, mask_ink, mask_area),
                       lower, upper, rng, config, initial)
        return res.x, res.cost, res.n_evals
    return _run_ga(LOGO, _logo_slots(grid, inner_xy, axis_angle, mask_ink, mask_area), img, lower, upper, rng,
                   config, initial)


def refine_logo(img, x0, step, lower, upper, iterations, shrink, inner_xy, axis_angle, grid: LogoGrid,
                mask_ink, mask_area):
    """:func:`engine.tacho.ga.refine` of :func:`logo_costs`: ``(x, cost, n_evals)``."""
    if njit is None:
        return refine(lambda P: logo_costs(img, inner_xy, axis_angle, P, grid, mask_ink, mask_area),
                      x0, step, lower, upper, iterations, shrink)
    return _run_refine(LOGO, _logo_slots(grid, inner_xy, axis_angle, mask_ink, mask_area), img, x0, step,
                       lower, upper, iterations, shrink)


def warm() -> float:
    """Compile (first run after an install) or load (later) every kernel; returns the seconds it took."""
    import time

    from .ga import GAConfig
    from .templates import band_grid, logo_grid

    t0 = time.perf_counter()
    img, lo, hi, grid = np.zeros((8, 8), np.float32), np.zeros(4), np.ones(4), band_grid(8, 2, 1)
    x, _, _ = ga_band(img, lo, hi, np.random.default_rng(0), GAConfig(4, generations=1), 0.2, grid)
    refine_band(img, x, hi * 0.1, lo, hi, 1, 0.5, 0.2, grid)
    logo_sums(img, (4.0, 4.0), 0.0, np.array([[1.0, 2.0, 0.5, 1.0, 0.0]]), logo_grid())
    return time.perf_counter() - t0
