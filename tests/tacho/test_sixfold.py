"""The six-fold rotation estimate and the angle-noise model, against analytic truth."""

import cv2
import numpy as np
import pytest

from engine.tacho.evidence import SIX_RADII, SixfoldSampler
from engine.tacho.ias import ias_lowpassed
from engine.tacho.quality import speed_noise
from engine.tacho.sixfold import SIXTY, sixfold_angles

SIZE = 160
R_HEAD = 36.0


def _hexagon(theta: float, rng: np.random.Generator, blur: float = 1.5) -> np.ndarray:
    """A bright hexagon (circumradius R_HEAD, a vertex at ``theta`` ccw) on a grey, noisy ground."""
    c = (SIZE - 1) / 2.0
    k = np.arange(6)
    pts = np.stack([c + R_HEAD * np.cos(theta + k * SIXTY), c - R_HEAD * np.sin(theta + k * SIXTY)], axis=1)
    img = np.full((SIZE * 8, SIZE * 8), 0.35, np.float32)
    cv2.fillPoly(img, [np.round(pts * 8).astype(np.int32)], 0.8, lineType=cv2.LINE_AA)
    img = cv2.resize(img, (SIZE, SIZE), interpolation=cv2.INTER_AREA)
    img = cv2.GaussianBlur(img, (0, 0), blur)
    return (img + rng.normal(0.0, 0.02, img.shape)).astype(np.float32)


def test_sixfold_angles_recover_the_rotation_mod_60_better_than_noisy_fits():
    rng = np.random.default_rng(7)
    n = 120
    true = np.radians(0.37 * np.arange(n) ** 1.3) % SIXTY  # any motion, mod 60 deg
    sampler = SixfoldSampler(SIZE)
    six = [sampler.sample(_hexagon(th, rng)) for th in true]
    # fits that scatter by 1.5 deg build the template and set the zero
    fits = (true + np.radians(rng.normal(0.0, 1.5, n))) % SIXTY
    est = sixfold_angles(np.arange(n), six, fits, R_HEAD, SIX_RADII * SIZE / 2.0)
    err = np.degrees((est - true + SIXTY / 2) % SIXTY - SIXTY / 2)
    err -= np.median(err)  # the zero is the fits' mean one
    assert np.abs(err).max() < 1.0, np.abs(err).max()
    assert np.std(err) < 0.4 * 1.5


def test_sixfold_angles_need_samples_and_fits():
    est = sixfold_angles(np.arange(5), [None] * 5, np.zeros(5), R_HEAD, SIX_RADII * SIZE / 2.0)
    assert np.isnan(est).all()


def test_angle_noise_model_predicts_the_low_passed_speed_scatter():
    rng = np.random.default_rng(3)
    fs, n, sigma = 30.0, 3000, np.radians(1.0)
    t = np.arange(n) / fs
    true = 2 * np.pi * 4.0 * t + 0.5 * np.sin(2 * np.pi * 0.2 * t)
    angle = true + rng.normal(0.0, sigma, n)  # each frame's angle measured on its own
    v = ias_lowpassed(t, angle, 50, 0.1)
    v0 = ias_lowpassed(t, true, 50, 0.1)
    actual = np.std((v - v0)[200:-200])
    predicted = np.nanmedian(speed_noise(t, angle, 50, 0.1, measured="angles"))
    assert 0.75 < predicted / actual < 1.33, (predicted, actual)
    # taken as white increments, the same scatter would be judged several times larger
    assert np.nanmedian(speed_noise(t, angle, 50, 0.1)) > 2.5 * actual


def _turning_polar(n: int, step_deg: float, logo: float, rng: np.random.Generator) -> np.ndarray:
    """Polar images (n, radii, bins) of a hexagon-like six-fold pattern with a faint one-off mark, turning."""
    bins, radii = 720, 8
    phi = 2 * np.pi * np.arange(bins) / bins
    out = np.empty((n, radii, bins), np.float32)
    for k in range(n):
        th = np.radians(step_deg * k)
        d = (phi - th - 1.0 + np.pi) % (2 * np.pi) - np.pi  # the mark sits at 1 rad in the rotor
        row = np.cos(6 * (phi - th)) + logo * np.exp(-0.5 * (d / 0.08) ** 2)
        out[k] = row[None, :] + rng.normal(0.0, 0.3, (radii, bins))
    return out


def test_a_faint_mark_tells_a_turn_from_its_sixty_degree_aliases():
    from engine.tacho.evidence import rotation_peaks
    from engine.tacho.quality import alias_evidence

    rng = np.random.default_rng(5)
    n, step = 120, 64.0  # a hexagon turning 64 deg per frame looks like one turning 4 deg
    lags, _h, aliases = rotation_peaks(_turning_polar(n, step, 0.5, rng), with_aliases=True)
    true_inc = np.full(n, np.radians(step))
    ok, bad = alias_evidence(true_inc, lags[:, 0], aliases, order=50)
    assert ok[30:-30].all() and not bad.any()
    for alias in (step - 60.0, step + 60.0, step - 180.0):
        ok, bad = alias_evidence(np.full(n, np.radians(alias)), lags[:, 0], aliases, order=50)
        assert bad[30:-30].all() and not ok.any(), alias


def test_without_a_mark_no_alias_is_confirmed():
    from engine.tacho.evidence import rotation_peaks
    from engine.tacho.quality import alias_evidence

    rng = np.random.default_rng(6)
    n, step = 120, 64.0
    lags, _h, aliases = rotation_peaks(_turning_polar(n, step, 0.0, rng), with_aliases=True)
    for inc in (step, step - 60.0):
        ok, bad = alias_evidence(np.full(n, np.radians(inc)), lags[:, 0], aliases, order=50)
        assert ok.mean() < 0.05 and bad.mean() < 0.05, (inc, ok.mean(), bad.mean())


def _steady_track(n=300, fs=30.0, rev_per_s=5.0, alias_from=None):
    """A steadily turning vertex angle; from frame ``alias_from`` on, 60 deg per frame slower (an alias)."""
    inc = np.full(n, 2 * np.pi * rev_per_s / fs)
    if alias_from is not None:
        inc[alias_from:] -= np.pi / 3
    inc[0] = 0.0
    angle = np.cumsum(inc)
    v = np.gradient(angle) * fs / (2 * np.pi)
    return angle, v


def test_a_speed_is_doubted_unless_the_wobble_or_the_logo_vouches_for_its_alias():
    from engine.tacho.quality import alias_doubt

    n = 300
    angle, v = _steady_track(n)
    nan6 = np.full((n, 6), np.nan)
    none = np.zeros(n, bool)
    # nothing vouches: every sample is in doubt
    assert alias_doubt(angle, v, v, none, np.full(n, np.nan), None, np.full(n, np.nan), nan6).all()
    # the wobble agrees in the first third: along the jump-free track, all of it is vouched for
    first = np.arange(n) < 100
    assert not alias_doubt(angle, v, v, first, np.full(n, np.nan), None, np.full(n, np.nan), nan6).any()
    # a wobble 60 % off contradicts the track there, and the doubt reaches the low-pass's length around
    wob = np.where(np.arange(n) > 200, 0.4 * v, v)
    d = alias_doubt(angle, v, wob, np.ones(n, bool), np.full(n, np.nan), None, np.full(n, np.nan), nan6, order=50)
    assert d[180:].all() and not d[:140].any()
    # confident logo readings agreeing with the track vouch as well
    seen = np.zeros(n, bool)
    seen[::20] = True
    assert not alias_doubt(angle, v, v, none, angle, seen, np.full(n, np.nan), nan6).any()


def test_a_voucher_does_not_carry_across_an_alias_jump():
    from engine.tacho.quality import alias_doubt

    n = 300
    angle, v = _steady_track(n, alias_from=150)
    nan6 = np.full((n, 6), np.nan)
    first = np.arange(n) < 100
    d = alias_doubt(angle, v, v, first, np.full(n, np.nan), None, np.full(n, np.nan), nan6, order=50)
    assert not d[:100].any() and d[150:].all()


def _head(theta: float, groove: bool, hexagon: bool = True) -> np.ndarray:
    """A bright head (a hexagon, or a disc) inside a dark groove ring, supersampled, slightly blurred."""
    k, c = 8, (SIZE - 1) / 2.0
    img = np.full((SIZE * k, SIZE * k), 0.5, np.float32)
    if groove:
        cv2.circle(img, (int(c * k), int(c * k)), int(1.15 * R_HEAD * k), 0.05, -1, lineType=cv2.LINE_AA)
    if hexagon:
        j = np.arange(6)
        pts = np.stack([c + R_HEAD * np.cos(theta + j * SIXTY), c - R_HEAD * np.sin(theta + j * SIXTY)], axis=1)
        cv2.fillPoly(img, [np.round(pts * k).astype(np.int32)], 0.62, lineType=cv2.LINE_AA)
    else:
        cv2.circle(img, (int(c * k), int(c * k)), int(0.93 * R_HEAD * k), 0.62, -1, lineType=cv2.LINE_AA)
    img = cv2.resize(img, (SIZE, SIZE), interpolation=cv2.INTER_AREA)
    return cv2.GaussianBlur(img, (0, 0), 1.0)


def test_a_head_next_to_a_strong_round_groove_is_still_seen_as_a_hexagon():
    from engine.tacho.evidence import hexagon_edges, hexagon_seen, hexagon_shape

    c = (SIZE - 1) / 2.0
    th = np.radians(17.0)
    fit = (c, c, R_HEAD, th)
    grooved = _head(th, groove=True)
    assert hexagon_edges(grooved, fit) > 0.6
    assert hexagon_seen(grooved, fit) == pytest.approx(max(hexagon_shape(grooved, fit), hexagon_edges(grooved, fit)), abs=1e-6)
    # a round head in the same groove, and a hexagon fit turned by 30 deg, are not hexagons there
    assert hexagon_edges(_head(th, groove=True, hexagon=False), fit) < 0.2
    assert hexagon_edges(grooved, (c, c, R_HEAD, th + np.radians(30.0))) < 0.0
    rng = np.random.default_rng(1)
    assert abs(hexagon_edges(rng.random((SIZE, SIZE)).astype(np.float32), fit)) < 0.2
