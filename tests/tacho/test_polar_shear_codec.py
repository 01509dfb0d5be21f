"""Two ways a fast run-up from rest misled the polar method, and what now tells them (truth: the renderer's).

* The rolling shutter's shear is undone frame by frame, each by its own speed. Warping the static scene
  (a highlight, the rim) with a speed that changes over the block made it move from frame to frame; the
  unsheared pairs then matched worse than the frames as read (peaks 0.83 against 0.94 on the clip below)
  and came out 2-5 deg a frame fast, valid. The scene that does not turn is now taken out before the warp.
* A codec predicts a frame from the one the rotor nearly repeats: at a third of a pitch a frame, every third
  pair's rotation came out 2 deg short (crf 32; exact at crf 18), the speed 2.4 % slow and valid. Errors
  that repeat every few pairs, large enough to move the speed by 1 %, are now tested for, and not confirmed.
"""

import numpy as np
import pytest

from engine.synth.appearance import Appearance
from engine.synth.video import preset, render_video, scene_params
from engine.tacho import polar
from engine.tacho.polar import track_polar

STILL_S, RAMP_S, HOLD_S = 3.4, 2.6, 2.4


@pytest.fixture(scope="module")
def fast_run_up(tmp_path_factory):
    # a 3-blade fan with a hub mark, still, then run up to 14 rev/s (84 deg a frame at 60 fps) in one block of
    # frames, blurred by an 11 ms exposure under a 10 ms rolling shutter
    look = Appearance(n_blades=3, hub_lum=0.44, background_lum=0.62, blade_lum=0.50, blade_texture=0.19,
                      blade_shade=-0.33, hub_mark_lum=0.22)
    cfg = preset("phone", width=640, height=360, fps=60.0, seconds=STILL_S + RAMP_S + HOLD_S, max_rev_per_s=14.0,
                 seed=4, quality=32, exposure_s=0.011, wobble_px=0.0, scene="round_hub", appearance=look,
                 profile="runup", profile_kw=dict(start_s=STILL_S, end_s=STILL_S + RAMP_S))
    path = str(tmp_path_factory.mktemp("shear") / "fast_run_up.mp4")
    render_video(path, cfg)
    return path, scene_params(cfg)


def _turning_peak(res) -> float:
    turning = np.abs(np.degrees(res.increment_rad)) > 3.0
    return float(np.nanmean(res.peak[turning]))


def test_the_unsheared_frames_match_as_well_as_the_frames_as_read(fast_run_up, monkeypatch):
    path, sp = fast_run_up
    as_read = _turning_peak(track_polar(path, readout_s=0.0))  # (no shear undone)
    res = track_polar(path, readout_s=sp.readout_s)
    assert res.stats["rolling_shutter_corrected_pairs"] > 100
    assert _turning_peak(res) > as_read - 0.02, (_turning_peak(res), as_read)
    truth = sp.profile.rev_per_s(res.t_s)
    ok = res.valid
    assert ok.mean() > 0.2
    assert np.all(np.abs(res.rev_per_s[ok] - truth[ok]) <= 0.02 * np.maximum(np.abs(truth[ok]), 0.7))
    # the counterfactual: the static scene warped with the rotor
    monkeypatch.setattr(polar, "STILL_SHIFT_BINS", np.inf)
    warped_too = _turning_peak(track_polar(path, readout_s=sp.readout_s))
    assert warped_too < as_read - 0.05, (warped_too, as_read)


def test_errors_repeating_every_few_pairs_are_found_where_they_are():
    rng = np.random.default_rng(9)
    n = 400
    rotation = np.full(n, np.radians(36.0))  # (rad a pair: a third of a 3-blade pitch)
    resid = rng.normal(0.0, np.radians(0.4), n)
    # every third pair 2 deg short over 30 pairs
    resid[150:180:3] -= np.radians(2.0)
    use = np.ones(n, bool)
    use[0] = False
    flag = polar._cyclic_errors(resid, use, rotation)
    assert flag[150:180].mean() > 0.9
    assert not flag[:130].any() and not flag[200:].any()
    # the same pattern under 3 % of the rotation peak to peak (one pair in three 1 % off) is no error to speak of
    small = rng.normal(0.0, np.radians(0.05), n)
    small[150:180:3] -= np.radians(0.5)
    assert not polar._cyclic_errors(small, use, rotation).any()


def test_noise_alone_seldom_looks_like_a_cycle():
    # (seeded noise 2 % of the rotation: scatter, not a cycle; a false find costs valid samples, not a lie)
    found = []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        n = 600
        rotation = np.full(n, np.radians(20.0))
        found.append(polar._cyclic_errors(rng.normal(0.0, 0.02 * np.radians(20.0), n), np.ones(n, bool),
                                          rotation).mean())
    assert np.mean(found) < 0.05, found


@pytest.mark.parametrize("q", [2, 4, 5])
def test_a_cycle_of_q_pairs_is_found(q):
    rng = np.random.default_rng(q)
    n = 600
    rotation = np.full(n, np.radians(20.0))
    resid = rng.normal(0.0, 0.01 * np.radians(20.0), n)
    resid[300:300 + 8 * q:q] += 0.02 * q * np.radians(20.0)  # (one pair in q: the speed 2 % off)
    flag = polar._cyclic_errors(resid, np.ones(n, bool), rotation)
    assert flag[300:300 + 8 * q].mean() > 0.8
    assert flag.mean() < 0.2
