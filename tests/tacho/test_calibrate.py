"""Calibration reuses a candidate's cold fits for the chosen config's axis: that is only
right if a stage's fit does not depend on the stages after it. Checked on rendered frames."""

from dataclasses import replace

import numpy as np

from engine.tacho import calibrate as C
from engine.tacho.pipeline import tracker_config
from engine.tacho.models import TrackParams
from engine.tacho.roi import default_size, rotation_center
from engine.tacho.video import crop_for, iter_frames, probe


def _frames(path, n=3):
    info = probe(path)
    cx, cy, _ = rotation_center(path, info, None, None)
    crop = crop_for(cx, cy, default_size(info.height), info.width, info.height)
    frames = [fr.image for fr in iter_frames(path, crop=crop, stop=60, step=20)][:n]
    return frames, crop.size


def test_a_stage_fits_the_same_whatever_stages_follow(phone_clip):
    path, _cfg, _truth = phone_clip
    frames, size = _frames(path)
    cfg = tracker_config(TrackParams(method="hex", profile="fast"))
    nut3 = np.array(C._fits(frames, size, replace(cfg, stages=3), cfg.seed))
    nut2 = np.array(C._fits(frames, size, replace(cfg, stages=2), cfg.seed))
    # (outer contrast, inner contrast, head centre x, y): the inputs of the axis and the scores
    np.testing.assert_array_equal(nut3[:, [0, 1, 3, 4]], nut2[:, [0, 1, 3, 4]])
    head = replace(cfg, head_only=True, inner_threshold=None, inner_invert=None, head_r_range=C.HEAD_WINDOWS[1])
    head3 = np.array(C._fits(frames, size, replace(head, stages=3), cfg.seed))
    head1 = np.array(C._fits(frames, size, replace(head, stages=1), cfg.seed))
    np.testing.assert_array_equal(head3[:, [0, 3, 4]], head1[:, [0, 3, 4]])
    # and the head was fitted at all (an all-NaN comparison would pass for nothing)
    assert np.isfinite(nut3[:, 3]).all() and np.isfinite(head3[:, 3]).all()


def test_the_axis_is_the_chosen_configs_own(phone_clip):
    path, _cfg, _truth = phone_clip
    frames, size = _frames(path, n=C.N_FRAMES)
    cfg = tracker_config(TrackParams(method="hex", profile="fast", stages=2))
    cal = C.calibrate(frames, size, cfg)
    assert cal.seen and cal.config.axis is not None
    # what the axis was before the reuse: the chosen config fitted again, cold
    fits = C._fits(frames, size, replace(cal.config, axis=None), cfg.seed)
    stage = 0 if cal.config.head_only else 1
    pts = np.array([(f[3], f[4]) for f in fits if np.nan_to_num(f[stage], nan=-1.0) >= C.HEX_SEEN])
    assert cal.config.axis == (round(float(np.median(pts[:, 0])), 2), round(float(np.median(pts[:, 1])), 2))
