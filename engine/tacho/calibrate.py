"""Per-video choice of the search image each hexagon stage is fitted on.

The paper binarises the luminance with Bradley's adaptive threshold, which
sees a bright nut on a dark hub. Other machines differ: a nut only a little
brighter than its hub (the threshold then turns the whole hub into ones), a
nut darker than the hub, a head darker than the nut. Before tracking, a few
frames spread over the first seconds are fitted cold with each candidate
search image, and each stage keeps the one whose fits are most clearly
hexagons in the image itself (:func:`engine.tacho.evidence.hexagon_contrast`,
which no search image can fool: it reads the image's gradients). The paper's
threshold is kept unless another candidate is clearly better.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .evidence import gradients, hexagon_contrast
from .tracker import FrameTracker, TrackerConfig

#: (method, invert) candidates, the paper's first
CANDIDATES: tuple[tuple[str, bool], ...] = (("adaptive", False), ("adaptive", True), ("sobel", False))
#: another candidate must beat the paper's by this much median contrast to be chosen
MARGIN = 0.08
N_FRAMES = 6


@dataclass
class Calibration:
    config: TrackerConfig
    outer: tuple[str, bool]
    inner: tuple[str, bool]
    outer_contrast: dict
    inner_contrast: dict


def _name(c: tuple[str, bool]) -> str:
    return c[0] + ("-inverted" if c[1] else "")


def _contrast(frames, size, cfg: TrackerConfig, stage: str, seed: int) -> float:
    vals = []
    for k, gray in enumerate(frames):
        tracker = FrameTracker(size, cfg)  # fresh: a cold fit on each frame
        fit = tracker.update(0.0, gray, np.random.default_rng([seed, 7919, k]))
        h = getattr(fit, stage)
        gx, gy = gradients(gray)
        vals.append(hexagon_contrast(gx, gy, (h.x, h.y, h.r, h.theta)))
    return float(np.nanmedian(vals)) if np.isfinite(vals).any() else -1.0


def _pick(scores: dict) -> tuple[str, bool]:
    first = CANDIDATES[0]
    best = max(scores, key=lambda c: scores[c])
    return best if scores[best] > scores[first] + MARGIN else first


def calibrate(frames: list[np.ndarray], size: int, config: TrackerConfig) -> Calibration:
    """Choose each hexagon stage's search image on a few ROI frames.

    Parameters
    ----------
    frames : list of ndarray, shape (size, size), float32 luminance in [0, 1]
        ROI frames spread over the first seconds.
    size : int
        ROI side, px.
    config : TrackerConfig
        The run's settings; its ``threshold``/``invert`` fields are replaced.

    Returns
    -------
    Calibration
        The chosen config and the median contrast of every candidate, per stage.
    """
    outer_scores = {}
    for c in CANDIDATES:
        cfg = replace(config, stages=1, threshold=c[0], invert=c[1], inner_threshold=None, inner_invert=None)
        outer_scores[c] = _contrast(frames, size, cfg, "outer", config.seed)
    outer = _pick(outer_scores)
    inner_scores = {}
    if config.stages >= 2:
        for c in CANDIDATES:
            cfg = replace(config, stages=2, threshold=outer[0], invert=outer[1], inner_threshold=c[0],
                          inner_invert=c[1])
            inner_scores[c] = _contrast(frames, size, cfg, "inner", config.seed)
        inner = _pick(inner_scores)
    else:
        inner = outer
    chosen = replace(config, threshold=outer[0], invert=outer[1], inner_threshold=inner[0], inner_invert=inner[1])
    return Calibration(chosen, outer, inner, {_name(c): round(v, 3) for c, v in outer_scores.items()},
                       {_name(c): round(v, 3) for c, v in inner_scores.items()})
