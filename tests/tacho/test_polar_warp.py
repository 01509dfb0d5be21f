"""The polar method on rotors the scene renderer did not draw: procedural pictures warped into rotation.

:mod:`engine.synth.warp` shares no code with the scene renderer the method was developed on
(its own texture, exact rotational blur, rolling shutter, timestamp jitter, and the encoders'
own colour conversion). "Honest" means what it means there: no valid sample more than 2 %
off the true speed, and an alias left open stated with the true speed among the candidates.
"""

import cv2
import numpy as np
import pytest

from engine.synth import warp
from engine.tacho.models import TrackParams
from engine.tacho.pipeline import track_video
from engine.tacho.polar import track_polar


def _background(seed, h=360, w=640):
    rng = np.random.default_rng(seed)
    g = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 4.0)
    return np.clip(120 + 25 * g / g.std(), 0, 255)


def _clip(tmp_path, symmetry, kind, top, *, fps=30.0, mark=False, blades=True, seconds=4.0, direction=1, seed=0,
          radius=150.0, **camera):
    center = (330.0, 178.0)
    tex = warp.noise_texture(radius, symmetry=symmetry, seed=seed, blades=blades, mark=mark)
    motion = warp.make_motion(kind, top, seconds, direction=direction, seed=seed)
    cam = warp.Camera(fps=fps, seconds=seconds, seed=seed, **camera)
    path = str(tmp_path / f"warp_{symmetry}_{kind}_{seed}.mp4")
    warp.render_warped(path, _background(seed), tex, center, radius, motion, cam)
    return path, motion


def _lies(result, motion):
    truth = motion.speed(result.t_s)
    top = float(np.abs(truth).max())
    ok = result.valid
    err = np.abs(result.rev_per_s[ok] - truth[ok])
    return int((err > 0.02 * np.maximum(np.abs(truth[ok]), 0.05 * top)).sum()), truth, top


@pytest.mark.parametrize("codec,known_readout", [("h264", True), ("mp4v", False)])
def test_a_textured_rotor_running_up_is_right_where_valid(tmp_path, codec, known_readout):
    # 1-fold (noise, no blades): nothing to alias; a run-up from rest to 4 rev/s, filmed with a 15 ms
    # readout, 4 ms exposure, noise and flicker, written by libx264 (B-frames, jittered timestamps) or
    # OpenCV's mp4v; tracked as a user would, with the readout told or not (then half a period is taken).
    # (The flicker is 120 Hz, 60 Hz mains, at 30 fps: its bands stand still. Under 100 Hz bands, which roll,
    # this featureless rotor's auto-centre came out 7 px off and the track unusable, with no valid sample;
    # rolling bands on bladed rotors are test_flicker_bands_are_undone_and_the_rotor_followed's.)
    path, motion = _clip(tmp_path, 1, "runup", 4.0, blades=False, readout_s=0.015, exposure_s=0.004, noise_sigma=2.0,
                         flicker=0.02, flicker_hz=120.0, codec=codec, crf=23,
                         jitter_s=0.002 if codec == "h264" else 0.0)
    res = track_video(path, TrackParams(method="polar", readout_s=0.015 if known_readout else 0.0))
    assert res.meta.method == "polar" and res.meta.ambiguity is None
    t = np.asarray(res.ias.t_s)
    v = np.array([np.nan if x is None else x for x in res.ias.rev_per_s])
    ok = np.asarray(res.ias.valid)
    truth = motion.speed(t)
    top = float(np.abs(truth).max())
    assert not (np.abs(v[ok] - truth[ok]) > 0.02 * np.maximum(np.abs(truth[ok]), 0.05 * top)).any()
    assert ok.mean() > 0.35  # (not the start from rest, the filter's ends nor the turn into the plateau)
    assert float(np.sqrt(np.mean((v[ok] - truth[ok]) ** 2)) / top) < 0.003


def test_a_bladed_rotor_above_the_aliasing_limit_is_stated_ambiguous_with_the_truth_listed(tmp_path):
    # 5 blades at 4.5 rev/s and 30 fps: 54 deg a frame, past half the 72 deg pitch; no mark, no standstill
    path, motion = _clip(tmp_path, 5, "constant", 4.5, readout_s=0.01, exposure_s=0.003, noise_sigma=1.5, seed=4)
    res = track_polar(path, readout_s=0.01)
    assert res.symmetry == 5
    assert res.ambiguous and not res.valid.any()
    true_rpm = 60.0 * float(np.median(motion.speed(res.t_s)))
    assert min(abs(c - true_rpm) for c in res.candidates_rpm) < 0.03 * abs(true_rpm)


def test_a_bladed_rotor_running_up_from_rest_is_followed_through_its_aliases(tmp_path):
    # 4 blades from rest to 6 rev/s at 30 fps (72 deg a frame, past the 45 deg limit), clockwise: the
    # standstill settles the alias
    path, motion = _clip(tmp_path, 4, "runup", 6.0, direction=-1, readout_s=0.012, exposure_s=0.002,
                         noise_sigma=1.0, seed=6, seconds=5.0)
    res = track_polar(path, readout_s=0.012)
    assert res.symmetry == 4
    lies, truth, _ = _lies(res, motion)
    assert lies == 0
    assert not res.ambiguous
    late = res.t_s > 4.0
    assert res.valid[late].mean() > 0.5


@pytest.mark.parametrize("n_blades, tilt_deg, axis_deg", [(2, 30.0, 35.0), (1, 25.0, 120.0)])
def test_a_rotor_seen_obliquely_is_unwrapped_along_its_ellipses(tmp_path, n_blades, tilt_deg, axis_deg):
    # a marked 2-blade and a 1-blade rotor at 1.5 rev/s seen 25-30 deg off square: sampled on circles,
    # its angles are foreshortened by up to 1/cos(tilt) - 1 (15 % at 30 deg), twice a turn. The tilt is
    # found from the frames' std map (its rim and the blades' inner ends are ellipses) and the annulus
    # taken along them. (Without the tilt both came out unusable.)
    path, motion = _clip(tmp_path, n_blades, "constant", 1.5, mark=n_blades > 1, readout_s=0.01, exposure_s=0.003,
                         noise_sigma=1.5, tilt_deg=tilt_deg, tilt_axis_deg=axis_deg, seed=7, radius=165.0)
    res = track_polar(path, readout_s=0.01)
    tilt, axis = res.tilt
    assert abs(tilt - tilt_deg) <= 3.0 and abs((axis - axis_deg + 90.0) % 180.0 - 90.0) <= 6.0, res.tilt
    lies, truth, top = _lies(res, motion)
    assert lies == 0 and res.valid.mean() > 0.6
    ok = res.valid
    assert float(np.sqrt(np.mean((res.rev_per_s[ok] - truth[ok]) ** 2)) / top) < 0.003


def test_a_rotor_seen_square_on_is_sampled_on_circles(tmp_path):
    path, _ = _clip(tmp_path, 3, "constant", 1.5, readout_s=0.01, exposure_s=0.003, noise_sigma=1.5, seed=8)
    assert track_polar(path, readout_s=0.01).tilt is None


@pytest.mark.parametrize("case", ["tilted", "banded"])
def test_two_workers_sample_a_rotor_as_one_does(tmp_path, monkeypatch, case):
    # a tilted rotor (the workers sample along its ellipses) and one under flicker bands (the workers hand
    # over the side rows the gain is read from); long enough for the parallel decode (two blocks and more)
    from engine.tacho import _polar_parallel

    camera = dict(tilt_deg=28.0, tilt_axis_deg=60.0) if case == "tilted" else dict(flicker=0.3)
    path, _ = _clip(tmp_path, 3, "ripple", 1.5, readout_s=0.01, exposure_s=0.003, noise_sigma=1.5, seed=9,
                    radius=165.0, seconds=17.0, **camera)
    calls = []
    real = _polar_parallel.track_segments
    monkeypatch.setattr(_polar_parallel, "track_segments", lambda *a, **k: calls.append(1) or real(*a, **k))
    one = track_polar(path, readout_s=0.01, workers=1)
    assert not calls
    two = track_polar(path, readout_s=0.01, workers=2)
    assert calls  # (the workers decoded it)
    if case == "tilted":
        assert one.tilt is not None and one.tilt == two.tilt
    else:
        assert one.lighting and one.lighting == two.lighting
    for name in ("frame", "t_s", "angle_rad", "rev_per_s", "valid"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)


@pytest.mark.parametrize("n_blades, kind, top, seed", [(2, "constant", 1.5, 0), (3, "runup", 3.0, 2)])
def test_flicker_bands_are_undone_and_the_rotor_followed(tmp_path, monkeypatch, n_blades, kind, top, seed):
    # 30 % mains flicker (100 Hz) through a 20 ms rolling shutter, 2 ms exposure: bands over the frame that roll
    # by a third of their period a frame. Read off the columns beside the annulus and undone, the marked
    # 2-blade rotor is resolved and the 3-blade run-up followed from rest; left in, neither gave a valid sample.
    from engine.tacho import evidence

    path, motion = _clip(tmp_path, n_blades, kind, top, mark=True, seed=seed, readout_s=0.02,
                         exposure_s=0.002, noise_sigma=1.5, flicker=0.3)
    res = track_polar(path, readout_s=0.02)
    assert res.lighting and all(r > 0.1 for _, r in res.lighting)  # (0.3 sinc(0.2) / sqrt 2: 0.2)
    lies, truth, top_rps = _lies(res, motion)
    assert lies == 0 and res.valid.mean() > 0.35
    ok = res.valid
    assert float(np.sqrt(np.mean((res.rev_per_s[ok] - truth[ok]) ** 2)) / top_rps) < 0.003
    monkeypatch.setattr(evidence, "BAND_MIN_RMS", np.inf)  # (the bands left in: what the correction is for)
    left = track_polar(path, readout_s=0.02)
    assert not left.lighting and not left.valid.any()


def test_steady_light_leaves_the_frames_as_they_are(tmp_path, monkeypatch):
    # no flicker: no gain is undone, and the result is the one without the correction at all
    from engine.tacho import evidence

    path, _ = _clip(tmp_path, 3, "constant", 1.5, readout_s=0.01, exposure_s=0.003, noise_sigma=1.5, seed=8,
                    shake_px=1.0)
    res = track_polar(path, readout_s=0.01)
    assert res.lighting == []
    monkeypatch.setattr(evidence, "BAND_MIN_RMS", np.inf)
    np.testing.assert_array_equal(track_polar(path, readout_s=0.01).angle_rad, res.angle_rad)


def test_rolling_bands_do_not_pass_for_a_mark(tmp_path, monkeypatch):
    # an 8-blade rotor with a mark at 1.64 rev/s, 60 fps, under 30 % flicker bands (100 Hz: 1 2/3 periods a
    # frame). The bands' low angular harmonics, moving from frame to frame as the rotor does not, are the
    # mark's: left in, the mark test settled on a wrong alias and the result was `good`, 90 % valid, every
    # valid sample wrong (seen on the held-out warp draw 1000 too: 101 lies). Undone, no lie.
    from engine.tacho import evidence

    path, motion = _clip(tmp_path, 8, "constant", 1.64, mark=True, fps=60.0, seed=0, readout_s=0.015,
                         exposure_s=0.0024, noise_sigma=1.5, flicker=0.3)
    res = track_polar(path, readout_s=0.015)
    assert res.lighting
    lies, truth, top = _lies(res, motion)
    assert lies == 0 and res.valid.mean() > 0.5
    ok = res.valid
    assert float(np.sqrt(np.mean((res.rev_per_s[ok] - truth[ok]) ** 2)) / top) < 0.003
    monkeypatch.setattr(evidence, "BAND_MIN_RMS", np.inf)
    left = track_polar(path, readout_s=0.015)
    assert _lies(left, motion)[0] > 0  # (what the bands did: the reason this test exists)
