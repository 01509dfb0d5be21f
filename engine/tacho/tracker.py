"""Three-stage GA-adaptive template tracker (paper section 2.5), frame by frame.

Stage 1 fits the outer hexagon (nut) to the binarised ROI, stage 2 the inner
hexagon (screw head) inside it, stage 3 the "8.8" logo inside the inner one,
on the diagonal that carries the most logo ink. The logo tells which vertex
of the inner hexagon is the marked one, hence the absolute shaft angle.

Profiles
--------
``paper``
    The paper's GA exactly: population 100, 5 % elite, 80 % crossover,
    shrinking Gaussian mutation (sigma0 = 1, c = 1), 40 generations, a cold
    start on every frame over the full search box.
``fast`` (default)
    Warm start from the previous frame's solution with a constant-acceleration
    angle prediction, a narrow search box, a small GA, a sub-pixel local
    refinement, and a cold-start fallback whenever a stage's fitness drops.

All positions inside this module are ROI pixel coordinates; the caller adds
the crop offset.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import ga
from .preprocess import binarize, ink_image, search_image
from .kernels import band_scores, ga_band, ga_logo, logo_costs, refine_band, refine_logo
from .templates import band_grid, bilinear, logo_grid

SIXTY = np.pi / 3
TWO_PI = 2.0 * np.pi
RECHECK_EVERY = 20  # frames between whole-range checks of a warm inner-hexagon track


def wrap(a: np.ndarray | float, period: float = TWO_PI) -> np.ndarray | float:
    """Wrap to ``[-period/2, period/2)``."""
    return (np.asarray(a) + period / 2) % period - period / 2


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings (see the module docstring for the profiles)."""

    profile: str = "fast"
    stages: int = 3
    seed: int = 0
    threshold: str = "adaptive"
    sensitivity: float = 0.7
    polarity: str = "bright"
    # search image of each hexagon stage: binarise the luminance or, with
    # ``invert``, its negative (a nut darker than its hub); the inner stage
    # may use another method than the outer one (None: the outer's). A
    # calibration pass (engine.tacho.calibrate) picks them per video.
    invert: bool = False
    inner_threshold: str | None = None
    inner_invert: bool | None = None
    # head_only: no nut to be seen (or none at all): stage 1 fits the screw
    # head itself, which then serves as the inner hexagon too
    head_only: bool = False
    # cold-start circumradius range of stage 1, fractions of the ROI side
    outer_r_range: tuple[float, float] = (0.22, 0.5)
    # the rotation axis in ROI px as calibration measured it (the image's own
    # rotation is sampled about it; None: the ROI's middle)
    axis: tuple[float, float] | None = None
    head_r_range: tuple[float, float] = (0.09, 0.34)
    blur_sigma_px: float = 0.8
    # band thickness as a fraction of the fitted circumradius; the outside
    # (zero) side of each band spans ``*_out`` of that thickness.
    outer_thickness: float = 0.2
    outer_out: float = 0.5
    inner_thickness: float = 0.2
    inner_out: float = 0.3
    # fast profile GA
    cold_ga: ga.GAConfig = ga.GAConfig(population=60, generations=25)
    warm_ga: ga.GAConfig = ga.GAConfig(population=16, generations=6, sigma0=0.35)
    logo_ga: ga.GAConfig = ga.GAConfig(population=8, generations=3, sigma0=0.35)
    refine_iterations: int = 3
    fallback_ratio: float = 0.85


@dataclass
class HexFit:
    x: float
    y: float
    r: float
    theta: float
    fitness: float


@dataclass
class LogoFit:
    axis: int
    sign: int
    s: float
    w: float
    wr: float
    r: float
    dtheta: float
    fitness: float
    margin: float


@dataclass
class FrameFit:
    """One frame's fitted templates (ROI coordinates)."""

    outer: HexFit | None = None
    inner: HexFit | None = None
    logo: LogoFit | None = None
    raw_angle_rad: float | None = None
    flags: list[str] = field(default_factory=list)
    n_evals: int = 0


class FrameTracker:
    """Tracks one ROI stream frame after frame; holds the warm-start state.

    Parameters
    ----------
    size : int
        ROI side in px.
    config : TrackerConfig
    """

    def __init__(self, size: int, config: TrackerConfig = TrackerConfig()):
        self.size = int(size)
        self.cfg = config
        n = self.size
        # sample spacing about 2 px along the edges of the largest hexagons
        self.outer_grid = band_grid(n_lam=max(8, int(0.45 * n / 3.0)), n_in=3, n_out=2, out_fraction=config.outer_out)
        self.inner_grid = band_grid(n_lam=max(8, int(0.3 * n / 2.0)), n_in=3, n_out=2, out_fraction=config.inner_out)
        self.logo_grid = logo_grid()
        self.ink_window = max(3, int(0.027 * n) | 1)  # ~4 stroke widths: smooth light (a highlight) stays out
        self.reset()

    def reset(self) -> None:
        self.prev: FrameFit | None = None
        self.history_t: list[float] = []
        self.history_a: list[float] = []  # unwrapped absolute angle
        self.fit_history: dict[str, list[float]] = {"outer": [], "inner": [], "logo": []}
        self.outer_offset: float | None = None  # theta_outer - theta_inner, mod 60 deg
        self._coarse_cache = None
        self.outer_t: list[float] = []  # stage-1-only rotation history
        self.outer_a: list[float] = []

    # -- prediction ---------------------------------------------------------

    def predict_angle(self, t_s: float) -> float | None:
        """Constant-acceleration extrapolation of the absolute angle to ``t_s``."""
        ts, a = self.history_t[-6:], self.history_a[-6:]
        if len(ts) < 2:
            return None  # no velocity yet: search the full 60 deg
        ts_ = np.asarray(ts) - ts[-1]
        deg = 2 if len(ts) >= 4 else 1
        coef = np.polyfit(ts_, np.asarray(a), deg)
        return float(np.polyval(coef, t_s - ts[-1]))

    def _fit_ok(self, stage: str, value: float) -> bool:
        hist = self.fit_history[stage][-15:]
        if len(hist) < 3:
            return True
        # relative to recent fits, and to the good fits of a longer past: a warm
        # track that slid into a wrong basin drags the recent median down with it
        good = float(np.percentile(self.fit_history[stage][-60:], 90))
        return value >= self.cfg.fallback_ratio * float(np.median(hist)) and value >= 0.95 * good

    def _coarse(self, S: np.ndarray) -> np.ndarray:
        if self._coarse_cache is None or self._coarse_cache[0] is not S:
            import cv2

            self._coarse_cache = (S, cv2.GaussianBlur(S, (0, 0), max(1.5, 0.025 * self.size)))
        return self._coarse_cache[1]

    # -- stages -------------------------------------------------------------

    def _fit_hex(self, S, rng, lower, upper, t_frac, grid, init, warm, S_coarse=None) -> tuple[np.ndarray, float, int]:
        cfg = self.cfg

        def cost_on(img):
            return lambda P: 1.0 - band_scores(img, P, t_frac, grid)

        cost = cost_on(S)
        if cfg.profile == "paper":
            x, c, e = ga_band(S_coarse if S_coarse is not None else S, lower, upper, rng, ga.PAPER_GA, t_frac, grid)
            if S_coarse is None:
                return x, 1.0 - c, e
            return x, 1.0 - float(cost(x[None])[0]), e + 1
        n_evals = 0
        if not warm and S_coarse is not None:
            # cold start: the blurred image widens the basin so that a
            # population can find it; the sharp image then pins it down. A
            # deterministic scan of rotation x radius seeds the population, so
            # the basin is found even on a blurred, fast-turning frame.
            seeds = _grid_seeds(cost_on(S_coarse), lower, upper)
            x0, _, e = ga_band(S_coarse, lower, upper, rng, cfg.cold_ga, t_frac, grid, initial=seeds)
            n_evals += e
            half = np.array([3.0, 3.0, 0.08 * x0[2], np.radians(8.0)])
            lower = np.maximum(x0 - half, lower)
            upper = np.minimum(x0 + half, upper)
            init = x0
        # a cold start seeds every later warm start: spend more on pinning it down
        # (ga_band / refine_band: engine.tacho.ga's minimize / refine, compiled for this objective)
        gcfg = cfg.warm_ga if warm else cfg.cold_ga
        x0, _, e = ga_band(S, lower, upper, rng, gcfg, t_frac, grid, initial=None if init is None else init[None])
        step = (upper - lower) * 0.05
        iters = cfg.refine_iterations if warm else 2 * cfg.refine_iterations
        x, c, n_ref = refine_band(S, x0, step, lower, upper, iters, 0.5 if warm else 0.6, t_frac, grid)
        return x, 1.0 - c, n_evals + e + n_ref

    def _outer(self, S, rng, theta_pred: float | None) -> tuple[HexFit, int]:
        n = self.size
        # the ROI is centred on the rotation axis (given or found), so the nut is near the middle
        r_lo, r_hi = self.cfg.head_r_range if self.cfg.head_only else self.cfg.outer_r_range
        cold_lo = np.array([0.4 * n, 0.4 * n, r_lo * n, 0.0])
        cold_hi = np.array([0.6 * n, 0.6 * n, r_hi * n, SIXTY])
        prev = self.prev.outer if self.prev is not None and self.prev.outer is not None else None
        evals = 0
        if self.cfg.profile == "fast" and prev is not None and theta_pred is not None:
            th0 = theta_pred
            th0 = prev.theta + wrap(th0 - prev.theta, SIXTY)
            half = np.array([3.0, 3.0, 0.03 * prev.r, np.radians(6.0 if theta_pred is not None else 30.0)])
            centre = _snap(np.array([prev.x, prev.y, prev.r, th0]))
            x, f, evals = self._fit_hex(S, rng, centre - half, centre + half, self.cfg.outer_thickness,
                                        self.outer_grid, centre, warm=True)
            if self._fit_ok("outer", f):
                return HexFit(*x, f), evals
        x, f, e = self._fit_hex(S, rng, cold_lo, cold_hi, self.cfg.outer_thickness, self.outer_grid, None,
                                warm=False, S_coarse=self._coarse(S))
        return HexFit(*x, f), evals + e

    def _inner(self, S, rng, outer: HexFit, theta_pred: float | None, recheck: bool = False) -> tuple[HexFit, int]:
        prev = self.prev.inner if self.prev is not None and self.prev.inner is not None else None
        evals = 0
        if self.cfg.profile == "fast" and prev is not None and theta_pred is not None:
            th0 = theta_pred
            th0 = prev.theta + wrap(th0 - prev.theta, SIXTY)
            # the inner centre keeps its offset from the outer one (parallax)
            po = self.prev.outer
            cx = outer.x + (prev.x - po.x)
            cy = outer.y + (prev.y - po.y)
            half = np.array([1.5, 1.5, 0.03 * prev.r, np.radians(6.0 if theta_pred is not None else 30.0)])
            centre = _snap(np.array([cx, cy, prev.r, th0]))
            x, f, evals = self._fit_hex(S, rng, centre - half, centre + half, self.cfg.inner_thickness,
                                        self.inner_grid, centre, warm=True)
            if self._fit_ok("inner", f) and not recheck:
                return HexFit(*x, f), evals
            if recheck and self._fit_ok("inner", f):
                # a warm track that started wrong (e.g. a chunk's cold start on
                # a blurred frame) keeps a plausible fitness; now and then look
                # across the whole 60 deg for a better basin
                d = 0.04 * outer.r
                lo = np.array([cx - d, cy - d, 0.9 * prev.r, 0.0])
                hi = np.array([cx + d, cy + d, 1.1 * prev.r, SIXTY])
                cost = lambda P: 1.0 - band_scores(self._coarse(S), P, self.cfg.inner_thickness, self.inner_grid)  # noqa: E731
                seed = _grid_seeds(cost, lo, hi, n_theta=30, n_r=5, keep=1)[0]
                evals += 150
                if abs(float(wrap(seed[3] - x[3], SIXTY))) < np.radians(4.0):
                    return HexFit(*x, f), evals
                half2 = np.array([1.5, 1.5, 0.03 * prev.r, np.radians(6.0)])
                x2, f2, e2 = self._fit_hex(S, rng, seed - half2, seed + half2, self.cfg.inner_thickness,
                                           self.inner_grid, seed, warm=True)
                evals += e2
                return (HexFit(*x2, f2) if f2 > f else HexFit(*x, f)), evals
        d = 0.08 * outer.r
        lo = np.array([outer.x - d, outer.y - d, 0.45 * outer.r, 0.0])
        hi = np.array([outer.x + d, outer.y + d, 0.85 * outer.r, SIXTY])
        x, f, e = self._fit_hex(S, rng, lo, hi, self.cfg.inner_thickness, self.inner_grid, None,
                                warm=False, S_coarse=self._coarse(S))
        return HexFit(*x, f), evals + e

    def _logo(self, ink, rng, inner: HexFit, angle_pred: float | None) -> tuple[LogoFit, int]:
        """Fit the "8.8" logo by SAD on the ink (dark) image inside the inner hexagon."""
        cfg = self.cfg
        c = np.array([inner.x, inner.y])
        r_in = inner.r
        # mask: the inner hexagon's interior, shrunk away from its edge band
        a_mask = r_in * 0.866 * (1.0 - cfg.inner_thickness * 0.8)
        mg = _mask_points(c, inner.theta, a_mask)
        # logo strokes are dark on the bright face: score them on the relative
        # darkness, scaled so that the darkest strokes inside the mask read 1
        # (faint and strong logos alike)
        ink_mask = bilinear(ink, mg[0], mg[1])
        scale = max(float(np.percentile(ink_mask, 99.0)), 0.02) if ink_mask.size else 1.0
        K = np.minimum(ink * np.float32(1.0 / scale), 1.0)
        mask_ink = float(np.minimum(ink_mask / scale, 1.0).mean()) if ink_mask.size else 0.0
        mask_area = 2.0 * np.sqrt(3.0) * a_mask * a_mask

        def sad_cost(axis_angle):
            return lambda P: logo_costs(K, c, axis_angle, P, self.logo_grid, mask_ink, mask_area)

        def fit(axis_angle, lower, upper, gcfg, init):
            # engine.tacho.ga's minimize on sad_cost(axis_angle), compiled
            return ga_logo(K, lower, upper, rng, gcfg, c, axis_angle, self.logo_grid, mask_ink, mask_area, init)

        prev = self.prev.logo if self.prev is not None and self.prev.logo is not None else None
        # shape parameters (s, w, wr, |R''|, dtheta) relative to the inner radius
        if prev is not None:
            shape = np.round(np.array([prev.s, prev.w, prev.wr, abs(prev.r), prev.dtheta]) / _LOGO_GRID) * _LOGO_GRID
        else:
            shape = np.array([0.047 * r_in, 0.30 * r_in, 0.5, 0.55 * r_in, 0.0])
        lo = np.array([0.03 * r_in, 0.18 * r_in, 0.35, 0.35 * r_in, -np.radians(8)])
        hi = np.array([0.07 * r_in, 0.45 * r_in, 0.65, 0.8 * r_in, np.radians(8)])
        shape = np.clip(shape, lo, hi)
        # six hypotheses: vertex v = axis + 3 * (sign < 0); direction theta + v*60
        # all six in one batch: hypothesis v is the shape turned by v * 60 deg
        hyps = np.repeat(shape[None], 6, axis=0)
        hyps[:, 4] += np.arange(6) * SIXTY
        hyp_costs = sad_cost(inner.theta)(hyps)
        evals = 6
        order = np.argsort(hyp_costs)
        best_v = int(order[0])
        if cfg.profile == "paper" or prev is None:
            # full search on the best hypothesis' direction and its opposite
            best = None
            for v in (best_v, (best_v + 3) % 6):
                xv, cv, e = fit(inner.theta + v * SIXTY, lo, hi, ga.PAPER_GA if cfg.profile == "paper" else cfg.cold_ga,
                                shape[None])
                evals += e
                if best is None or cv < best[1]:
                    best = (xv, cv, v)
            x, cst, best_v = best
        else:
            axis_angle = inner.theta + best_v * SIXTY
            half = (hi - lo) * 0.15
            x0, _, e = fit(axis_angle, np.maximum(shape - half, lo), np.minimum(shape + half, hi), cfg.logo_ga,
                           shape[None])
            x, cst, n_ref = refine_logo(K, x0, half * 0.3, lo, hi, 1, 0.5, c, axis_angle, self.logo_grid,
                                        mask_ink, mask_area)
            evals += e + n_ref
        # confidence: how much better the chosen end is than any other
        others = [hyp_costs[v] for v in range(6) if v != best_v]
        margin = float(min(others) - hyp_costs[best_v])
        axis = best_v % 3
        sign = 1 if best_v < 3 else -1
        fit = LogoFit(axis=axis, sign=sign, s=x[0], w=x[1], wr=x[2], r=sign * x[3], dtheta=x[4],
                      fitness=float(1.0 - cst), margin=margin)
        return fit, evals

    # -- per frame ----------------------------------------------------------

    def _search(self, gray: np.ndarray, method: str, invert: bool) -> np.ndarray:
        src = np.float32(1.0) - gray if invert else gray
        return search_image(binarize(src, method, self.cfg.sensitivity, self.cfg.polarity), self.cfg.blur_sigma_px)

    def update(self, t_s: float, gray: np.ndarray, rng: np.random.Generator, index: int | None = None) -> FrameFit:
        """Fit all stages on one ROI frame (float luminance in [0, 1])."""
        cfg = self.cfg
        S = self._search(gray, cfg.threshold, cfg.invert)
        inner_method = cfg.threshold if cfg.inner_threshold is None else cfg.inner_threshold
        inner_invert = cfg.invert if cfg.inner_invert is None else cfg.inner_invert
        S_in = S if (inner_method, inner_invert) == (cfg.threshold, cfg.invert) else \
            self._search(gray, inner_method, inner_invert)
        fit = FrameFit()
        angle_pred = self.predict_angle(t_s) if cfg.profile == "fast" else None
        theta_in_pred = None if angle_pred is None else float(angle_pred % SIXTY)
        theta_out_pred = None
        if theta_in_pred is not None and self.outer_offset is not None:
            theta_out_pred = (theta_in_pred + self.outer_offset) % SIXTY
        elif cfg.stages == 1 and cfg.profile == "fast" and len(self.outer_t) >= 2:
            # centre-only tracking has no absolute angle: follow the nut's own
            # rotation, which is unambiguous below 30 deg per frame
            ts = np.asarray(self.outer_t[-6:])
            coef = np.polyfit(ts - ts[-1], np.asarray(self.outer_a[-6:]), 2 if ts.size >= 4 else 1)
            theta_out_pred = float(np.polyval(coef, t_s - ts[-1]) % SIXTY)
        fit.outer, e = self._outer(S, rng, theta_out_pred)
        fit.n_evals += e
        if cfg.stages == 1:
            th = fit.outer.theta
            if self.outer_a:
                th = self.outer_a[-1] + float(wrap(th - self.outer_a[-1], SIXTY))
            self.outer_t.append(t_s)
            self.outer_a.append(th)
            del self.outer_t[:-8], self.outer_a[:-8]
        if cfg.stages >= 2 and cfg.head_only:
            fit.inner = fit.outer
            self.outer_offset = 0.0
        elif cfg.stages >= 2:
            recheck = index is not None and index % RECHECK_EVERY == 0
            fit.inner, e = self._inner(S_in, rng, fit.outer, theta_in_pred, recheck)
            fit.n_evals += e
            off = float(wrap(fit.outer.theta - fit.inner.theta, SIXTY))
            if self.outer_offset is None:
                self.outer_offset = off % SIXTY
            else:  # slow circular average: the nut does not turn on the shaft
                cur = self.outer_offset
                self.outer_offset = float((cur + 0.1 * wrap(off - cur, SIXTY)) % SIXTY)
        if cfg.stages >= 3:
            ink = ink_image(gray, self.ink_window)
            fit.logo, e = self._logo(ink, rng, fit.inner, angle_pred)
            fit.n_evals += e
            v = fit.logo.axis + (0 if fit.logo.sign > 0 else 3)
            fit.raw_angle_rad = float((fit.inner.theta + v * SIXTY) % TWO_PI)
        elif cfg.stages == 2:
            base = fit.inner.theta
            if angle_pred is not None:
                base = base + SIXTY * np.round((angle_pred - base) / SIXTY)
            fit.raw_angle_rad = float(base % TWO_PI)

        # bookkeeping for the next frame
        for stage in ("outer", "inner", "logo"):
            f = getattr(fit, stage)
            if f is not None:
                self.fit_history[stage].append(f.fitness)
                del self.fit_history[stage][:-60]
        if fit.raw_angle_rad is not None:
            a = fit.raw_angle_rad
            if angle_pred is not None:
                # the hexagon fixes the angle mod 60 deg precisely; trust the
                # logo only for a sector when it is confident and plausible
                sector_pred = fit.inner.theta + SIXTY * np.round((angle_pred - fit.inner.theta) / SIXTY)
                a_logo = a + TWO_PI * np.round((angle_pred - a) / TWO_PI)
                confident = fit.logo is not None and fit.logo.margin > 0.002
                if not confident or abs(a_logo - angle_pred) > np.radians(30) and len(self.history_a) >= 4:
                    a_unwrapped = float(sector_pred)
                else:
                    a_unwrapped = float(a_logo)
            else:
                a_unwrapped = a
                if self.history_a:
                    a_unwrapped = a + TWO_PI * np.round((self.history_a[-1] - a) / TWO_PI)
            self.history_t.append(t_s)
            self.history_a.append(a_unwrapped)
            del self.history_t[:-8], self.history_a[:-8]
        self.prev = fit
        return fit


# Warm-start boxes are centred on grid-snapped values. Two runs whose states
# differ by a hair (a chunk tracked on another worker after its warm-up, vs
# the sequential run) then search the very same box with the very same random
# stream and give bit-identical fits, so the result does not depend on how
# the video was split. Grids: 0.25 px for positions and radii, 0.5 deg for angles.
_HEX_GRID = np.array([0.25, 0.25, 0.25, np.radians(0.5)])
_LOGO_GRID = np.array([0.05, 0.25, 0.01, 0.25, np.radians(0.5)])


def _grid_seeds(cost, lower: np.ndarray, upper: np.ndarray, n_theta: int = 30, n_r: int = 10,
                keep: int = 4) -> np.ndarray:
    """Best points of a rotation x radius scan at the box's centre position.

    Returns ``keep`` rows ``(x, y, r, theta)``, best first.
    """
    th = lower[3] + (np.arange(n_theta) + 0.5) / n_theta * (upper[3] - lower[3])
    rr = np.linspace(lower[2], upper[2], n_r)
    T, R = np.meshgrid(th, rr, indexing="ij")
    c = 0.5 * (lower + upper)
    P = np.column_stack([np.full(T.size, c[0]), np.full(T.size, c[1]), R.ravel(), T.ravel()])
    order = np.argsort(cost(P), kind="stable")
    return P[order[:keep]]


def _snap(p: np.ndarray) -> np.ndarray:
    return np.round(p / _HEX_GRID) * _HEX_GRID


def _mask_points(c: np.ndarray, theta: float, apothem: float, spacing: float = 2.0):
    """Grid points inside a hexagon of the given apothem (for mask statistics)."""
    r = apothem / 0.866
    g = np.arange(-r, r + 1e-9, spacing)
    X, Y = np.meshgrid(g, g)
    u = np.stack([X.ravel(), -Y.ravel()], axis=1)
    normals = np.stack([np.cos(theta + np.pi / 6 + np.arange(3) * SIXTY),
                        np.sin(theta + np.pi / 6 + np.arange(3) * SIXTY)], axis=1)
    inside = (np.abs(u @ normals.T) <= apothem).all(axis=1)
    return c[0] + X.ravel()[inside], c[1] + Y.ravel()[inside]
