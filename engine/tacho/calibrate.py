"""Per-video choice of the search image each hexagon stage is fitted on.

The paper binarises the luminance with Bradley's adaptive threshold, which
sees a bright nut on a dark hub. Other machines differ: a nut only a little
brighter than its hub (the threshold then turns the whole hub into ones), a
nut darker than the hub, a head darker than the nut. Before tracking, a few
frames spread over the first seconds are fitted cold with each candidate
search image, and each stage keeps the one whose fits are most clearly
hexagons in the image itself (:func:`engine.tacho.evidence.hexagon_shape`,
which no search image can fool: it reads the image's own edges). The paper's
threshold is kept unless another candidate is clearly better.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from .evidence import hexagon_shape
from .tracker import FrameTracker, TrackerConfig

#: (method, invert) candidates, the paper's first
CANDIDATES: tuple[tuple[str, bool], ...] = (("adaptive", False), ("adaptive", True), ("sobel", False))
#: another candidate must beat the paper's by this much median contrast to be chosen
MARGIN = 0.08
N_FRAMES = 8
#: median contrast of a stage's fits for it to count as seen (as engine.tacho.quality's)
HEX_SEEN = 0.45
#: screw head / nut circumradius of a plausible screw (the inner search spans 0.45-0.85)
RATIO_RANGE = (0.5, 0.82)
#: stage-1 radius ranges (fractions of the ROI side) tried for the head alone, the full one first
HEAD_WINDOWS = ((0.09, 0.34), (0.09, 0.2), (0.15, 0.26), (0.22, 0.34))


@dataclass
class Calibration:
    config: TrackerConfig
    outer: tuple[str, bool]
    inner: tuple[str, bool]
    outer_contrast: dict
    inner_contrast: dict
    head_only: bool = False
    head_contrast: dict | None = None
    seen: bool = False  # a hexagonal screw head was seen in the calibration frames


def _name(c: tuple[str, bool]) -> str:
    return c[0] + ("-inverted" if c[1] else "")


def _fits(frames, size, cfg: TrackerConfig, seed: int) -> list:
    out = []
    for k, gray in enumerate(frames):
        tracker = FrameTracker(size, cfg)  # fresh: a cold fit on each frame
        fit = tracker.update(0.0, gray, np.random.default_rng([seed, 7919, k]))
        c = [hexagon_shape(gray, None if h is None else (h.x, h.y, h.r, h.theta)) for h in (fit.outer, fit.inner)]
        ratio = fit.inner.r / fit.outer.r if fit.inner is not None else np.nan
        head = fit.inner if fit.inner is not None else fit.outer
        out.append((c[0], c[1], ratio, head.x, head.y))
    return out


def fits_task(frames, size, config: dict, seed: int) -> list:
    """:func:`_fits` on a pool worker (top level, so that a spawned worker can unpickle it)."""
    return _fits(frames, size, TrackerConfig(**config), seed)


class _Here:
    """A future already computed here (calibration without an executor)."""

    def __init__(self, value):
        self._value = value

    def result(self):
        return self._value


class _Fitter:
    """Cold fits of the calibration frames per candidate config, here or on an executor.

    Every candidate's fits are independent and seeded per frame, so running them
    on a pool's workers gives the very same numbers as running them here, in any
    order; only the choice that needs earlier scores waits for them.
    """

    def __init__(self, frames, size: int, seed: int, executor=None):
        self.frames, self.size, self.seed, self.executor = frames, size, seed, executor

    def submit(self, cfg: TrackerConfig):
        if self.executor is None:
            return _Here(_fits(self.frames, self.size, cfg, self.seed))
        # shallow: the nested GA settings stay dataclasses
        config = {f.name: getattr(cfg, f.name) for f in fields(cfg)}
        return self.executor.submit(fits_task, self.frames, self.size, config, self.seed)


def _median(vals) -> float:
    # the upper quartile: a hexagon seen clearly in the slower frames counts,
    # though blur rounds it off in the fastest (a run-down starts at full speed)
    v = np.asarray(vals, dtype=float)
    return float(np.nanpercentile(v, 75)) if np.isfinite(v).any() else -1.0


def _pick(scores: dict, first=None):
    first = CANDIDATES[0] if first is None else first
    best = max(scores, key=lambda c: scores[c])
    return best if scores[best] > scores[first] + MARGIN else first


def calibrate(frames: list[np.ndarray], size: int, config: TrackerConfig, executor=None) -> Calibration:
    """Choose each hexagon stage's search image on a few ROI frames.

    Two layouts are tried: a nut with the screw head inside it (stage 1 the
    nut, stage 2 the head within 0.45-0.85 of its radius), and the head alone
    (stage 1 fits the head). The nut layout is kept when its head is seen in
    a screw's proportions to the nut and the head alone is not clearly
    better; the nut itself need not be seen (it only anchors the search).

    Parameters
    ----------
    frames : list of ndarray, shape (size, size), float32 luminance in [0, 1]
        ROI frames spread over the first seconds.
    size : int
        ROI side, px.
    config : TrackerConfig
        The run's settings; its search-image fields are replaced.
    executor : concurrent.futures.Executor, optional
        Runs the candidates' fits (e.g. the tracking pool, while it waits for
        its chunks); the result is the same as without.

    Returns
    -------
    Calibration
        The chosen config and the median contrast of every candidate, per stage.
    """
    fitter = _Fitter(frames, size, config.seed, executor)
    # all that does not depend on a choice is submitted at once: the nut layout's
    # outer stage and the head alone's radius bands
    outer_jobs = {c: fitter.submit(replace(config, stages=1, threshold=c[0], invert=c[1], inner_threshold=None,
                                           inner_invert=None, head_only=False)) for c in CANDIDATES}
    head_jobs = {}
    if config.stages >= 2:
        # the head alone, over the whole radius range and over narrower bands
        # of it: a round washer or a groove around the head is a disc that a
        # band template fits as well as the hexagon inside it, unless the
        # radius is held near the hexagon's
        head_jobs = {(c, window): fitter.submit(replace(config, stages=1, threshold=c[0], invert=c[1],
                                                        inner_threshold=None, inner_invert=None, head_only=True,
                                                        head_r_range=window))
                     for c in CANDIDATES for window in HEAD_WINDOWS}
    outer_scores = {c: _median([f[0] for f in job.result()]) for c, job in outer_jobs.items()}
    outer = _pick(outer_scores)
    inner_scores, ratio = {}, {}
    if config.stages >= 2:
        inner_jobs = {c: fitter.submit(replace(config, stages=2, threshold=outer[0], invert=outer[1],
                                               inner_threshold=c[0], inner_invert=c[1], head_only=False))
                      for c in CANDIDATES}
        for c, job in inner_jobs.items():
            fits = job.result()
            inner_scores[c] = _median([f[1] for f in fits])
            ratio[c] = _median([f[2] for f in fits])
        inner = _pick(inner_scores)
        # the head is what matters: the nut only anchors its search (its
        # outline may well be too faint or too round to be seen itself)
        nut_score = inner_scores[inner] if RATIO_RANGE[0] <= ratio[inner] <= RATIO_RANGE[1] else -1.0
    else:
        inner, nut_score = outer, outer_scores[outer]
    head_scores = {}
    if config.stages >= 2:
        head_scores = {key: _median([f[0] for f in job.result()]) for key, job in head_jobs.items()}
        head, window = _pick(head_scores, (CANDIDATES[0], HEAD_WINDOWS[0]))
        # the head alone when the nut layout does not see it, or sees it clearly worse
        best = head_scores[(head, window)]
        if best >= HEX_SEEN and (nut_score < HEX_SEEN or best > nut_score + MARGIN):
            chosen = replace(config, threshold=head[0], invert=head[1], inner_threshold=None, inner_invert=None,
                             head_only=True, head_r_range=window)
            return _with_axis(Calibration(chosen, head, head, _named(outer_scores), _named(inner_scores), True,
                                          {f"{_name(c)} r {w[0]:.2f}-{w[1]:.2f}": round(v, 3)
                                           for (c, w), v in head_scores.items()}, seen=True),
                              head_jobs[(head, window)].result())
    chosen = replace(config, threshold=outer[0], invert=outer[1], inner_threshold=inner[0], inner_invert=inner[1],
                     head_only=False)
    return _with_axis(Calibration(chosen, outer, inner, _named(outer_scores), _named(inner_scores), False,
                                  {f"{_name(c)} r {w[0]:.2f}-{w[1]:.2f}": round(v, 3)
                                   for (c, w), v in head_scores.items()}, seen=nut_score >= HEX_SEEN),
                      inner_jobs[inner].result() if config.stages >= 2 else outer_jobs[outer].result())


def _with_axis(cal: Calibration, fits: list) -> Calibration:
    """The rotation axis (ROI px): the median centre of the chosen layout's head over the frames it is seen in.

    ``fits``: the chosen layout's cold fits, as its candidate job made them. A
    stage's fit does not depend on the stages after it (they come later and
    draw their random numbers after it), so the candidate's fits with fewer
    stages are the chosen config's own: refitting them cost a round of the
    pool with one worker idle (tests/tacho/test_calibrate.py checks the two agree).
    """
    stage = 1 if cal.config.stages >= 2 and not cal.config.head_only else 0
    pts = np.array([(f[3], f[4]) for f in fits if np.nan_to_num(f[stage], nan=-1.0) >= HEX_SEEN])
    if len(pts) >= 2:
        axis = (float(np.round(np.median(pts[:, 0]), 2)), float(np.round(np.median(pts[:, 1]), 2)))
        cal.config = replace(cal.config, axis=axis)
    return cal


def _named(scores: dict) -> dict:
    return {_name(c): round(v, 3) for c, v in scores.items()}
