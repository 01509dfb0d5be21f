"""The once-per-turn alias test of the hex path, on rendered frames through the worker's own sampling.

A hexagon turning 59 deg per frame looks to any six-fold evidence like one
turning -1 deg: continuity follows the still-looking alias. A faint mark on
the head (10 % contrast, too faint for a logo fit) summed over the frames
along the right track tells them apart; along the wrong ones it cancels.
"""

import cv2
import numpy as np

from engine.tacho.evidence import MARK_HARMONICS, RotationEvidence
from engine.tacho.quality import mark_alias, mark_realias

SIZE = 160
R_HEAD = 36.0
SIXTY = np.pi / 3.0


def _frame(theta: float, rng: np.random.Generator, mark: float, highlight: bool) -> np.ndarray:
    """A bright hexagon (a vertex at ``theta`` ccw), a dark dot of relative contrast ``mark`` on it, noise,
    and optionally a highlight fixed on screen."""
    k, c = 8, (SIZE - 1) / 2.0
    img = np.full((SIZE * k, SIZE * k), 0.35, np.float32)
    j = np.arange(6)
    pts = np.stack([c + R_HEAD * np.cos(theta + j * SIXTY), c - R_HEAD * np.sin(theta + j * SIXTY)], axis=1)
    cv2.fillPoly(img, [np.round(pts * k).astype(np.int32)], 0.8, lineType=cv2.LINE_AA)
    if mark:
        mx, my = c + 0.6 * R_HEAD * np.cos(theta + 0.4), c - 0.6 * R_HEAD * np.sin(theta + 0.4)
        cv2.circle(img, (int(mx * k), int(my * k)), int(4 * k), 0.8 * (1 - mark), -1, lineType=cv2.LINE_AA)
    img = cv2.resize(img, (SIZE, SIZE), interpolation=cv2.INTER_AREA)
    if highlight:
        yy, xx = np.mgrid[:SIZE, :SIZE]
        img += 0.3 * np.exp(-((xx - c - 12) ** 2 + (yy - c + 8) ** 2) / (2 * 6.0 ** 2))
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return (img + rng.normal(0.0, 0.02, img.shape)).astype(np.float32)


def _marks(angles: np.ndarray, mark: float, highlight: bool, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ev = RotationEvidence(SIZE)
    for i, th in enumerate(angles):
        ev.add(i, _frame(th, rng, mark, highlight))
    out = ev.finish()
    return np.stack([out[i][3] for i in range(angles.size)])


N = 120
STEP = np.radians(59.0)
TRUE = STEP * np.arange(N)
STILL_LOOKING = TRUE - SIXTY * np.arange(N)  # -1 deg per frame: the same hexagon in every frame


def test_a_faint_mark_confirms_the_right_alias_and_moves_a_still_looking_one_to_it():
    marks = _marks(TRUE, mark=0.1, highlight=True, seed=1)
    ok, bad, st = mark_alias(TRUE, marks, MARK_HARMONICS)
    assert ok[1:].all() and not bad.any(), st
    # every other alias is contradicted
    for j in range(1, 6):
        ok, bad, st = mark_alias(TRUE + j * SIXTY * np.arange(N), marks, MARK_HARMONICS)
        assert bad[1:].all() and not ok.any(), (j, st)
    moved, n_moves = mark_realias(STILL_LOOKING, marks, MARK_HARMONICS)
    assert n_moves == 1
    np.testing.assert_allclose(np.diff(moved), STEP, atol=1e-9)


def test_without_a_mark_a_static_highlight_decides_nothing():
    # what is fixed on screen stands still along the still-looking alias; it must not vouch for it
    marks = _marks(TRUE, mark=0.0, highlight=True, seed=2)
    for track in (TRUE, STILL_LOOKING):
        ok, bad, st = mark_alias(track, marks, MARK_HARMONICS)
        assert not ok.any() and not bad.any(), st
    moved, n_moves = mark_realias(STILL_LOOKING, marks, MARK_HARMONICS)
    assert n_moves == 0 and np.array_equal(moved, STILL_LOOKING)


def test_each_stretch_is_judged_on_its_own():
    # the track follows the truth, then slips to the still-looking alias (a 60 deg jump per frame)
    slip = 70
    track = TRUE.copy()
    track[slip:] = TRUE[slip] + (STEP - SIXTY) * np.arange(N - slip)
    marks = _marks(TRUE, mark=0.1, highlight=False, seed=3)
    ok, bad, st = mark_alias(track, marks, MARK_HARMONICS)
    # (frame ``slip`` is still reached by a true turn: the new stretch starts after it)
    assert ok[1:slip + 1].all() and bad[slip + 1:].all() and not (ok & bad).any(), st
    moved, n_moves = mark_realias(track, marks, MARK_HARMONICS)
    assert n_moves == 1
    np.testing.assert_allclose(np.diff(moved), STEP, atol=1e-9)


def test_an_instant_of_validity_between_failures_is_not_kept():
    from engine.tacho.quality import MIN_VALID_RUN, without_short_runs

    v = np.zeros(40, bool)
    v[2:4] = True  # 2 samples: a marginal pass
    v[10:10 + MIN_VALID_RUN] = True  # just long enough
    v[30:] = True  # up to the end
    out = without_short_runs(v)
    assert not out[:10].any()
    assert out[10:10 + MIN_VALID_RUN].all() and out[30:].all()
    assert out.sum() == MIN_VALID_RUN + 10


def test_a_creeping_rotor_is_not_moved_to_the_half_turn_alias():
    # at 5 deg per frame the track's own class is left out (what is fixed on screen would stand
    # nearly still along it), but along the alias 180 deg per frame off the rotor's even harmonics
    # add up just as well: that alone must not move the track there (seen near a stop-start's rest)
    creep = np.radians(5.0) * np.arange(N)
    marks = _marks(creep, mark=0.3, highlight=False, seed=4)
    ok, bad, st = mark_alias(creep, marks, MARK_HARMONICS)
    assert not bad.any(), st
    moved, n_moves = mark_realias(creep, marks, MARK_HARMONICS)
    assert n_moves == 0 and np.array_equal(moved, creep)
