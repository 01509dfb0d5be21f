"""Flicker bands: a rolling shutter under mains lighting puts a gain on whole rows, which rolls through the frames.

:func:`engine.tacho.evidence.lighting_gain` reads it off two groups of columns beside the
annulus (:func:`engine.tacho.video.side_rows`) and must find it where both groups show it, and
nothing where only one changes (a shake, a thing moving beside the rotor) or the change is
noise-sized. The truth here is the gain put in.
"""

import numpy as np
import pytest

from engine.tacho.evidence import BAND_MIN_RMS, lighting_gain
from engine.tacho.video import SIDE_MIN_PX, Crop, side_rows


def _scene(rng, n_rows):
    # (two groups of columns, each with its own rows' profile: walls, tiles, a gradient)
    base = rng.uniform(60, 200, (2, 1))
    return np.clip(base + np.cumsum(rng.normal(0, 3, (2, n_rows)), axis=1), 20, 235)


def _bands(n, n_rows, amp, cycles=1.7, step=2 * np.pi / 3, seed=0):
    # the gain each frame's rows see: a sinusoid over the frame, its phase rolling on by ``step`` a frame (a third
    # of a turn: 100 Hz light at 30 fps, 3 1/3 flicker periods a frame)
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi) + step * np.arange(n)[:, None]
    return 1.0 + amp * np.sin(2 * np.pi * cycles * np.arange(n_rows)[None, :] / n_rows + ph)


@pytest.mark.parametrize("amp,step", [(0.03, 2 * np.pi / 3), (0.3, 2 * np.pi / 3), (0.3, 0.8 * 2 * np.pi),
                                      (0.1, 0.43)])
def test_a_rolling_band_is_found_as_the_gain_put_in(amp, step):
    # (steps: 100 Hz at 30 fps, 120 Hz at 25 fps, and a slow roll)
    rng = np.random.default_rng(1)
    n, n_rows = 60, 400
    gain = _bands(n, n_rows, amp, step=step)
    side = _scene(rng, n_rows)[None] * gain[:, None, :] + rng.normal(0, 0.5, (n, 2, n_rows))
    found = lighting_gain(side)
    assert found is not None
    g, rms = found
    assert g.shape == (n, n_rows)
    # what is left once it is undone is, but for a gain on each whole frame (left to the measurement), the
    # same in every frame (a fixed shading, as a lamp to one side gives, which the static scene holds), to
    # within a twentieth of the bands' amplitude and the rows' noise (0.5 levels in ~100, smoothed over ~7
    # rows: 0.2 %)
    left = np.log(gain / g)
    left -= left.mean(axis=1, keepdims=True)
    assert float(np.sqrt(np.mean((left - left.mean(axis=0)) ** 2))) < 0.05 * amp + 0.0025
    assert rms == pytest.approx(amp / np.sqrt(2), rel=0.15)


def test_a_change_on_one_side_only_is_no_lighting():
    # a shake (each frame's rows shifted by a px or two) over other content on each side: the two disagree
    rng = np.random.default_rng(2)
    n, n_rows = 60, 400
    scene = _scene(rng, n_rows + 10)
    shift = rng.integers(-2, 3, n)
    side = np.stack([scene[:, 5 + s: 5 + s + n_rows] for s in shift]) + rng.normal(0, 0.5, (n, 2, n_rows))
    assert float(np.abs(np.log(side / np.median(side, axis=0))).max()) > 3 * BAND_MIN_RMS  # (it does change)
    assert lighting_gain(side) is None
    # and a lamp beside the rotor switched on and off in one group's rows only
    side = np.repeat(_scene(rng, n_rows)[None], n, axis=0)
    side[::2, 0, 100:200] *= 1.2
    assert lighting_gain(side) is None


def test_no_gain_is_undone_where_the_light_is_steady_or_nothing_is_seen():
    rng = np.random.default_rng(3)
    n, n_rows = 60, 400
    steady = _scene(rng, n_rows)[None] * _bands(n, n_rows, 0.3 * BAND_MIN_RMS)[:, None, :]
    assert lighting_gain(steady + rng.normal(0, 0.5, steady.shape)) is None
    # a gain on the whole frame (slow drift, global flicker): left to the measurement
    drift = 1.0 + 0.06 * np.sin(np.arange(n) / 5.0)
    assert lighting_gain(_scene(rng, n_rows)[None] * drift[:, None, None]) is None
    dark = 5.0 * _bands(n, n_rows, 0.3)[:, None, :] * np.ones((1, 2, 1))
    assert lighting_gain(dark) is None  # (rows below the levels counted: noise)
    assert lighting_gain(np.full((n, 2, n_rows), np.nan)) is None  # (no columns beside the crop)


def test_side_rows_are_the_rows_means_beside_the_crop():
    rng = np.random.default_rng(4)
    plane = rng.integers(0, 256, (120, 300), dtype=np.uint8)
    crop = Crop(100, 10, 100)
    got = side_rows(plane, crop)
    rows = plane[10:110].astype(np.float64)
    assert np.allclose(got[0], rows[:, :100].mean(axis=1), atol=1e-3)
    assert np.allclose(got[1], rows[:, 200:].mean(axis=1), atol=1e-3)
    # one side too narrow: the other's inner and outer halves
    crop = Crop(SIDE_MIN_PX - 1, 10, 100)
    got = side_rows(plane, crop)
    a, b = crop.x0 + 100, 300
    mid = (a + b) // 2
    assert np.allclose(got[0], rows[:, a:mid].mean(axis=1), atol=1e-3)
    assert np.allclose(got[1], rows[:, mid:b].mean(axis=1), atol=1e-3)
    # no room on either side
    assert np.isnan(side_rows(plane[:, :110], Crop(5, 10, 100))).all()
