"""The six-fold rotation estimate and the angle-noise model, against analytic truth."""

import cv2
import numpy as np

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
