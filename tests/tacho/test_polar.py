"""The general tachometer (``polar`` method): rendered rotors against the renderer's truth, and a real clip.

Rotors are the renderer's ``round_hub`` scene (a fan with a plain round cap, no screw) with 3-12
blades, with and without a once-per-revolution mark (a paint mark on the cap, reflective tape on a
blade), below and above the blade-pass aliasing limit (360/N/2 deg per frame), filmed with the
phone defects (rolling shutter, blur, wobble, autofocus, light drift and gradient, highlight,
noise, codec). "Right" means: the IAS of the valid samples within 0.3 % RMS of the top speed and
none of them more than 2 % off the true speed.
"""

import json
import os

import cv2
import numpy as np
import pytest

from engine.errors import BadParameter
from engine.synth.appearance import Appearance
from engine.synth.video import preset, render_frame, render_video, scene_params
from engine.tacho.evidence import AnnulusSampler, pair_rotation, static_spectrum, symmetry_order
from engine.tacho.polar import track_polar
from engine.tacho.quality import MIN_VALID_RUN

from ..conftest import ROOT

FANREAL = os.path.join(ROOT, "..", "shared", "real-videos", "fanreal.mp4")

_CLIPS: dict = {}


def _rotor(tmp_path_factory, name, n_blades, profile, rev_per_s, seconds=4.0, seed=1, direction=1, scene="round_hub",
           wobble_px=None, size=(1280, 720), shake_px=0.0, fps=30.0, **look):
    """A rendered rotor clip, 720p unless told (cached per test session), and its config."""
    if name not in _CLIPS:
        cfg = preset("phone", width=size[0], height=size[1], fps=fps, seconds=seconds, profile=profile,
                     max_rev_per_s=rev_per_s, seed=seed, direction=direction, scene=scene,
                     appearance=Appearance(n_blades=n_blades, **look), wobble_px=wobble_px, shake_px=shake_px)
        path = str(tmp_path_factory.mktemp("polar") / f"{name}.mp4")
        render_video(path, cfg)
        _CLIPS[name] = (path, cfg)
    return _CLIPS[name]


def _track(path, cfg, **kw):
    return track_polar(path, readout_s=scene_params(cfg).readout_s, **kw)


def _errors(result, cfg):
    """RMS error of the valid samples / top speed, and their largest error / true speed."""
    truth = scene_params(cfg).profile.rev_per_s(result.t_s)
    top = float(np.abs(truth).max())
    ok = result.valid
    assert ok.any()
    err = result.rev_per_s[ok] - truth[ok]
    return float(np.sqrt(np.mean(err ** 2)) / top), float(np.max(np.abs(err) / np.abs(truth[ok])))


def _median_rpm(cfg, result):
    return float(np.median(scene_params(cfg).profile.rev_per_s(result.t_s)) * 60.0)


# --- the building blocks ------------------------------------------------------------


def test_the_annulus_is_sampled_as_a_bilinear_remap_of_the_frame_would_sample_it():
    # (it gathers only the pixels its samples touch: the same numbers as OpenCV's remap of the whole
    # image in float, for a decoder's bytes, a float image, a crop's view of its frame and past its edges)
    rng = np.random.default_rng(3)
    frame = (rng.random((120, 200)) * 255).astype(np.uint8)
    crop = frame[10:110, 40:140]  # a view: rows 200 px apart
    sampler = AnnulusSampler(np.array([5.0, 20.0, 37.5, 49.9, 60.0]), 720, (49.3, 50.8))  # the last past the edge
    as_float = crop.astype(np.float32) / np.float32(255.0)
    ref = cv2.remap(as_float, sampler.map_x, sampler.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    for image in (crop, np.ascontiguousarray(crop), as_float):
        np.testing.assert_allclose(sampler.sample(image), ref * sampler.row_weight, atol=1e-6, rtol=0)
        np.testing.assert_allclose(sampler.sample(image, weighted=False), ref, atol=1e-6, rtol=0)
    sampler.sample_at(crop, 30.0, 31.0)  # the taps follow a moved centre
    moved = cv2.remap(as_float, sampler.map_x, sampler.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    np.testing.assert_allclose(sampler.sample(crop, weighted=False), moved, atol=1e-6, rtol=0)


def test_pair_rotation_is_sub_degree_with_the_static_scene_removed():
    n, rng = 241, np.random.default_rng(4)
    base = cv2.GaussianBlur(rng.random((n, n)).astype(np.float32), (0, 0), 2.0)
    static = np.zeros((n, n), np.float32)
    static[30:60, 150:200] = 0.8  # a highlight fixed on screen
    c = (n - 1) / 2.0
    sampler = AnnulusSampler(np.linspace(15, 110, 24), 720, (c, c))
    for step_deg in (7.3, 33.33, -0.77):
        frames = []
        for k in range(16):
            m = cv2.getRotationMatrix2D((c, c), step_deg * k, 1.0)  # counter-clockwise on screen
            frames.append(sampler.sample(cv2.warpAffine(base, m, (n, n), flags=cv2.INTER_CUBIC,
                                                        borderMode=cv2.BORDER_REFLECT) + static))
        spec = np.fft.rfft(np.stack(frames), axis=2)
        harm = np.arange(1, spec.shape[2])
        lag, height = pair_rotation(spec[:, :, harm] - static_spectrum(spec[:, :, harm]), harm, 720)
        assert np.isnan(lag[0])
        d = np.degrees((lag[1:] + np.pi) % (2 * np.pi) - np.pi)
        assert np.abs(d - step_deg).max() < 0.05 * max(1.0, abs(step_deg)) + 0.02, step_deg
        assert np.all(height[1:] > 0.9)


def test_a_failed_static_split_is_caught_by_the_frame_differences():
    """A block in which a 12-blade rotor turns 8.4 deg per frame blurred (6 % of its contrast) for 72
    frames, then stands still sharp for 48: the sharp rotor at rest is in the block's mean and, less
    that mean, outweighs the blurred one in every frame, and the static split reads it still (0 mod
    30 deg). Frame differences hold nothing fixed on screen and read 8.4 deg: those pairs are not
    trusted. A block turning sharp throughout, speeding up, is read right and trusted."""
    from engine.tacho.polar import _Measure

    n_bins, rows = 720, 8
    rng = np.random.default_rng(11)
    phi = 2 * np.pi * np.arange(n_bins) / n_bins
    phase = {m: rng.uniform(0, 2 * np.pi, rows)[:, None] for m in (12, 24, 36)}
    static = np.repeat(0.3 * np.exp(-((phi - 1.0) / 0.2) ** 2)[None], rows, axis=0)  # a highlight

    def frame(theta, contrast):
        blades = sum(contrast * a * np.cos(m * (phi[None] - theta) + phase[m]) for m, a in ((12, 1.0), (24, 0.5),
                                                                                          (36, 0.3)))
        return static + blades + 0.002 * rng.standard_normal((rows, n_bins))

    def measured(angles, contrasts):
        meas = _Measure(np.linspace(20.0, 40.0, rows), n_bins, (50.0, 50.0), probing=False, symmetry=12)
        stack = np.stack([frame(a, c) for a, c in zip(angles, contrasts)]).astype(np.float32)
        meas.add_block(np.arange(stack.shape[0]), np.arange(stack.shape[0]) / 60.0, stack)
        lag = np.degrees(np.asarray(meas.lag))
        return (lag + 15.0) % 30.0 - 15.0, np.asarray(meas.diff_doubt)

    step = np.radians(8.4)
    lag, doubt = measured([step * i if i < 72 else 0.0 for i in range(120)], [0.06] * 72 + [1.0] * 48)
    assert np.abs(lag[2:70]).max() < 1.0  # the failure: read still
    assert doubt[2:70].all()  # and caught
    assert not doubt[75:].any() and np.abs(lag[75:]).max() < 0.1  # at rest: still, and trusted
    angles = np.cumsum(np.radians(np.linspace(2.0, 13.0, 120)))  # speeding up, sharp
    lag, doubt = measured(angles, [1.0] * 120)
    true = np.degrees(np.diff(angles))
    assert np.abs(lag[1:] - ((true + 15.0) % 30.0 - 15.0)).max() < 0.05
    assert not doubt.any()


def test_symmetry_order_is_the_blade_count():
    p = np.zeros(100)
    p[[3, 6, 9]] = [5.0, 7.0, 1.0]  # the second harmonic of a 3-blade pattern is the strongest
    assert symmetry_order(p) == 3
    p = np.zeros(100)
    p[[12, 24, 1, 5]] = [9.0, 3.0, 0.5, 0.4]  # 12-fold with a weak once-per-rev part
    assert symmetry_order(p) == 12
    assert symmetry_order(np.zeros(50)) == 1
    # a once-per-revolution feature (a hub mark): power at every order, more at the first few. Its
    # second order, strong beside a 10-blade rotor's tenth, is no 2-fold symmetry (seen: tuning draw 12,
    # its orders 1..6 at 0.1-0.43 of the tenth, taken for 2-fold); and where the feature outweighs the
    # blades at every order the pattern does not repeat (seen: a 3-blade rotor with a taped blade whose
    # second order was the strongest, held-out draw 2809, taken for 2-fold)
    mark = 0.9 / (1.0 + np.arange(100) / 4.0) ** 2
    p = mark.copy()
    p[1] *= 0.1  # (the first order: mostly taken out with a shaking camera's translation)
    p[[10, 20]] += [1.0, 0.18]
    assert p[2] >= 0.25 * p[10] and symmetry_order(p) == 10
    p = mark.copy()
    p[1] *= 0.1
    p[[3, 6, 9]] += [0.1, 0.06, 0.02]
    p[2] = 1.5 * p[3]
    assert np.argmax(p[1:33]) == 1 and symmetry_order(p) == 1
    p = np.full(100, 0.01)
    p[[2, 4, 6]] = [3.0, 2.0, 1.0]  # a clean 2-fold pattern
    assert symmetry_order(p) == 2
    # a 36-spoke wheel or a 40-tooth gear: orders past 32 are looked at (with them left out, a 40-fold
    # pattern came out 32-fold, and its stated candidates missed the true speed)
    for n in (36, 40, 64):
        p = np.full(200, 0.01)
        p[[n, 2 * n]] = [2.0, 0.5]
        assert symmetry_order(p) == n


@pytest.mark.parametrize("n_blades", [7, 10, 12])
def test_symmetry_is_told_through_the_rolling_shutter_shear(n_blades):
    """A fast rotor under a rolling shutter is seen warped, phi -> phi - beta(r) sin phi: its power moves
    to the sidebands N +- 1 (and beyond), and the strongest harmonic is no longer N; unsheared it is."""
    import scipy.fft

    from engine.tacho.evidence import harmonic_power
    from engine.tacho.polar import _sheared_out_power

    phi = np.linspace(0, 2 * np.pi, 1440, endpoint=False)
    radii = np.linspace(60.0, 200.0, 8)
    rng = np.random.default_rng(n_blades)
    for beta_outer in (0.6, 0.9):
        stack = []
        for _ in range(40):
            th = rng.uniform(0, 2 * np.pi)
            src = phi[None, :] - beta_outer * (radii / radii.max())[:, None] * np.sin(phi)[None, :]
            stack.append(0.5 + 0.4 * np.cos(n_blades * (src - th)) + 0.1 * np.cos(2 * n_blades * (src - th)))
        stack = np.asarray(stack, np.float32)
        spec = scipy.fft.rfft(stack, axis=2)
        raw = harmonic_power(spec - spec.mean(axis=0))
        assert symmetry_order(raw) != n_blades  # what the shear does to the plain test
        assert symmetry_order(_sheared_out_power(stack, radii)) == n_blades
    # no shear: nothing to undo
    stack = np.asarray([0.5 + 0.4 * np.cos(n_blades * (phi[None, :] - rng.uniform(0, 6.3))) * np.ones((8, 1))
                        for _ in range(40)], np.float32)
    assert _sheared_out_power(stack, radii) is None


def test_marks_render_where_the_truth_angle_points():
    look = dict(width=640, height=360, seconds=1.0, profile="constant", max_rev_per_s=1.0, seed=3, scene="round_hub")
    plain = preset("clean", **look, appearance=Appearance(n_blades=5), angle0_rad=0.0)
    marked = preset("clean", **look, appearance=Appearance(n_blades=5, hub_mark_lum=0.02, tape_lum=0.95),
                    angle0_rad=0.0)
    a = cv2.cvtColor(render_frame(plain, 0.0), cv2.COLOR_RGB2GRAY).astype(float)
    b = cv2.cvtColor(render_frame(marked, 0.0), cv2.COLOR_RGB2GRAY).astype(float)
    cx, cy = scene_params(marked).center_xy
    cap = scene_params(marked).look.cap_1080 * 360 / 1080
    darker = np.argwhere(b < a - 40)  # the paint mark
    assert darker.size
    yx = darker.mean(axis=0)
    # at angle 0 (+x), 0.55 cap radii from the axis
    assert abs(yx[1] - (cx + 0.55 * cap)) < 2.0 and abs(yx[0] - cy) < 2.0
    assert np.count_nonzero(b > a + 60) > 20  # the tape on one blade


# --- rendered rotors -------------------------------------------------------------------


@pytest.mark.parametrize("name, n_blades, rev_per_s, direction", [
    ("runup3", 3, 2.0, 1),    # top 24 deg/frame: below the 60 deg/frame limit
    ("runup5", 5, 5.0, -1),   # top 60 deg/frame clockwise: above the 36 deg/frame limit
])
def test_runup_from_standstill_is_followed_through_the_aliases(tmp_path_factory, name, n_blades, rev_per_s, direction):
    path, cfg = _rotor(tmp_path_factory, name, n_blades, "runup", rev_per_s, direction=direction)
    r = _track(path, cfg)
    assert r.symmetry == n_blades and r.symmetry_source == "detected"
    # (the renderer's hub wobbles once per turn: a genuine once-per-revolution feature, which must agree)
    assert not r.ambiguous and r.resolved_by in ("standstill", "once-per-revolution feature"), r.reason
    assert "standstill" in r.reason
    assert r.verdict in ("good", "degraded")
    assert r.valid.mean() > 0.4
    rms, worst = _errors(r, cfg)
    assert rms <= 0.003 and worst <= 0.02, (rms, worst)
    # the hex path's rule holds here too: no valid stretch shorter than MIN_VALID_RUN samples
    edges = np.flatnonzero(np.diff(np.r_[0, r.valid.astype(int), 0]))
    assert np.all(edges[1::2] - edges[::2] >= MIN_VALID_RUN)


def test_a_toothed_wheel_running_up_through_a_strobe_speed_is_followed_from_rest(tmp_path_factory):
    """40 teeth (9 deg apart) running up from rest to 12 deg per frame: at 9 deg per frame the wheel looks
    still too, for about 0.4 s. That stretch is blurred where the rest is sharp, so it is no rival to the
    standstill (before: two "standstills" at different aliases, none believed, and the clip ambiguous)."""
    path, cfg = _rotor(tmp_path_factory, "runup40", 40, "runup", 1.0)
    r = _track(path, cfg)
    assert r.symmetry == 40 and not r.ambiguous and r.resolved_by == "standstill", r.reason
    truth = scene_params(cfg).profile.rev_per_s(r.t_s)
    with np.errstate(divide="ignore", invalid="ignore"):  # (the wheel starts from rest: truth 0 there)
        err = np.abs(r.rev_per_s - truth) / np.abs(truth)
    # the speed followed through every alias (one off would be 9 deg per frame, 75 % at the top)
    turning = np.abs(truth) * 360.0 / cfg.fps > 3.0
    assert turning.sum() > 60 and float(np.nanmax(err[turning])) < 0.02
    # and confirmed where it turns 3 deg per frame or more, and more than 0.9 deg (a tenth of a tooth) from
    # a whole number of teeth per frame (within 3 deg of one, as for a coarse pattern, is two thirds of
    # every speed here: the clip was unusable)
    assert r.verdict in ("good", "degraded") and r.valid.mean() > 0.3
    assert not (r.valid & ~(err <= 0.02)).any()


@pytest.mark.parametrize("name, n_blades, rev_per_s, look", [
    ("mark7", 7, 3.5, dict(hub_mark_lum=0.05)),  # 42 deg/frame, limit 25.7
    ("tape12", 12, 2.0, dict(tape_lum=0.95)),    # 24 deg/frame, limit 15
])
def test_once_per_revolution_feature_resolves_the_alias(tmp_path_factory, name, n_blades, rev_per_s, look):
    path, cfg = _rotor(tmp_path_factory, name, n_blades, "steady", rev_per_s, seconds=3.0, **look)
    r = _track(path, cfg)
    assert r.symmetry == n_blades
    assert not r.ambiguous and r.resolved_by == "once-per-revolution feature", r.reason
    assert r.verdict == "good"
    rms, worst = _errors(r, cfg)
    assert rms <= 0.003 and worst <= 0.02, (rms, worst)


def test_rolling_shutter_shear_is_undone_for_the_resolved_alias_and_bounded(tmp_path_factory, monkeypatch):
    """The blocks wait on disk until the alias is resolved; then only that alias is unsheared.
    Past the disk bound they are not kept: the pairs keep their uncorrected rotation, and the answer
    stays within the same error bounds on this clip (its shear is small)."""
    import engine.tacho.polar as polar

    path, cfg = _rotor(tmp_path_factory, "mark7", 7, "steady", 3.5, seconds=3.0, hub_mark_lum=0.05)
    r = _track(path, cfg)
    assert not r.ambiguous
    assert r.stats["rolling_shutter_corrected_pairs"] >= 0.8 * r.valid.sum() > 0
    rms, worst = _errors(r, cfg)
    assert rms <= 0.003 and worst <= 0.02, (rms, worst)
    monkeypatch.setattr(polar, "MAX_SPILL_BYTES", 0)
    bare = _track(path, cfg)
    assert bare.stats["rolling_shutter_corrected_pairs"] == 0 and not bare.ambiguous
    rms0, worst0 = _errors(bare, cfg)
    assert rms0 <= 0.003 and worst0 <= 0.02, (rms0, worst0)


def test_hand_held_shake_does_not_hide_the_blades(tmp_path):
    """A shaking camera moves the whole image: its first harmonic then changes every frame, more than
    faint blades do (about the luminance of what is behind them); the blade count is still found, and
    the speed is right. (Without the shake removed this clip came out as a rotor without symmetry.)"""
    cfg = preset("phone", width=1280, height=720, seconds=4.0, profile="rundown", max_rev_per_s=1.54, seed=2017,
                 direction=-1, scene="round_hub", quality=25, exposure_s=0.0073, wobble_px=0.0, shake_px=2.0,
                 appearance=Appearance(n_blades=7, hub_lum=0.54, background_lum=0.57, blade_lum=0.58,
                                       blade_texture=0.24, blade_shade=0.22))
    path = str(tmp_path / "shaky7.mp4")
    render_video(path, cfg)
    r = _track(path, cfg)
    assert r.symmetry == 7
    assert not r.ambiguous and r.verdict in ("good", "degraded")
    rms, worst = _errors(r, cfg)
    assert rms <= 0.003 and worst <= 0.02, (rms, worst)


@pytest.mark.parametrize("name, n_blades, rev_per_s, direction", [
    ("plain4", 4, 5.0, 1),    # 60 deg/frame, above the 45 deg/frame limit
    ("plain6", 6, 1.0, -1),   # 12 deg/frame clockwise, below the limit: still nothing to tell the aliases apart
    # 117.6 deg/frame: 588 rpm is the 7th alias from standstill of 10 within half a turn per frame (36 deg,
    # 180 rpm apart), and every one of them is listed (the listing once stopped at six)
    ("plain10", 10, 9.8, 1),
    ("spokes36", 36, 1.5, -1),  # a 36-spoke wheel, 18 deg/frame clockwise: past the 5 deg/frame limit
])
def test_symmetric_rotor_without_evidence_is_ambiguous(tmp_path_factory, name, n_blades, rev_per_s, direction):
    # wobble_px=0: the renderer's hub otherwise wobbles once per turn, a (genuine) once-per-revolution feature
    path, cfg = _rotor(tmp_path_factory, name, n_blades, "steady", rev_per_s, seconds=3.0, direction=direction,
                       wobble_px=0.0)
    r = _track(path, cfg)
    true_rpm = _median_rpm(cfg, r)
    assert r.symmetry == n_blades
    assert r.ambiguous and r.resolved_by is None
    # measured but not settled: degraded, stating the candidates, with no sample valid
    assert r.verdict == "degraded" and not r.valid.any() and r.quality.valid_fraction == 0.0
    assert "ambiguous" in r.reason and "rpm_range" in r.reason
    assert min(abs(c - true_rpm) for c in r.candidates_rpm) <= 0.01 * abs(true_rpm), (true_rpm, r.candidates_rpm)
    # a steady rotor is followed without a break: the candidates describe (nearly) the whole clip
    t0, t1 = r.candidates_t_s
    assert r.t_s[0] <= t0 < t1 <= r.t_s[-1] and t1 - t0 >= 0.8 * (r.t_s[-1] - r.t_s[0])


def test_a_mark_does_not_settle_an_alias_it_cannot_judge(tmp_path_factory):
    # 8 blades and a strip of tape at 0.56 rev/s, 30 fps: the true alias turns 6.7 deg a frame, too little
    # for the mark's test to count its pairs (what is fixed on screen would add up along it), so it has no
    # coherence of its own. The alias 180 deg a frame faster was taken instead (27 times the speed, valid)
    path, cfg = _rotor(tmp_path_factory, "tape8_slow", 8, "constant", 0.56, seconds=4.0, seed=28, wobble_px=0.0,
                       blade_lum=0.57, background_lum=0.68, hub_lum=0.13, blade_texture=0.08, blade_shade=0.13,
                       tape_lum=0.95)
    r = _track(path, cfg)
    assert r.symmetry == 8
    truth = scene_params(cfg).profile.rev_per_s(r.t_s)
    assert not (np.abs(r.rev_per_s[r.valid] - truth[r.valid]) > 0.02 * np.abs(truth[r.valid])).any()
    if r.ambiguous:
        true_rpm = _median_rpm(cfg, r)
        assert min(abs(c - true_rpm) for c in r.candidates_rpm) <= 0.01 * abs(true_rpm), r.candidates_rpm


@pytest.mark.parametrize("name, profile, tol", [("shear3", "constant", 0.005), ("rundown3", "rundown", 0.01)])
def test_each_candidate_is_the_stretch_median_with_its_own_rolling_shutter_shear(tmp_path_factory, name, profile,
                                                                                 tol):
    # 3 blades at 13 rev/s, 30 fps, the phone's 20 ms readout: 156 deg a frame, and 94 deg turned while a frame
    # is read out. That shear biases the rotation read by several degrees a frame unless it is undone, and how
    # much shear to undo depends on the true speed, which here is left open: the candidate of the true alias
    # was 2.4 % off (and a 14 rev/s 3-blade draw's 5 %: not listed). Running down, the strong pairs are mostly
    # the first and faster ones: their median alone was 3 % above the stretch's
    path, cfg = _rotor(tmp_path_factory, name, 3, profile, 13.0, seconds=3.0 if profile == "constant" else 4.0,
                       seed=3, size=(640, 360), wobble_px=None if profile == "constant" else 0.0)
    r = _track(path, cfg)
    assert r.symmetry == 3 and r.ambiguous and not r.valid.any(), r.reason
    t0, t1 = r.candidates_t_s
    within = (r.t_s >= t0) & (r.t_s <= t1)
    true_rpm = float(np.median(scene_params(cfg).profile.rev_per_s(r.t_s[within])) * 60.0)
    assert min(abs(c - true_rpm) for c in r.candidates_rpm) <= tol * abs(true_rpm), (true_rpm, r.candidates_rpm)


def _guarded(tmp_path_factory, name, n_blades, profile, rev_per_s, guard, **kw):
    return _rotor(tmp_path_factory, name, n_blades, profile, rev_per_s, wobble_px=0.0,
                  guard_wires=guard[0], guard_rings=guard[1], guard_lum=guard[2], guard_wire_px=guard[3], **kw)


def test_a_guard_in_front_of_the_rotor_is_seen_through_not_taken_for_a_mark(tmp_path_factory, monkeypatch):
    """The rotor seen through a fan guard's 23 wires is its pattern times theirs: harmonics of the one mixed
    with the other's, which turn with the rotor at other rates. Along an alias 5 blades a frame off, they
    looked like a once-per-revolution feature (coherence 3.8 against 0.1): "good", at 4.6 times the speed.
    Filled from around them, the wires mix nothing in; the tape alone does not settle the alias here."""
    import engine.tacho.evidence as evidence

    path, cfg = _guarded(tmp_path_factory, "guard11", 11, "constant", 0.59, (23, 5, 0.52, 3.8), seed=13,
                         direction=-1, seconds=4.0, hub_lum=0.59, background_lum=0.39, blade_lum=0.16,
                         blade_texture=0.16, blade_shade=-0.03, tape_lum=0.92)

    def lies(r):
        truth = scene_params(cfg).profile.rev_per_s(r.t_s)
        return int((r.valid & ~(np.abs(r.rev_per_s - truth) <= 0.02 * np.abs(truth))).sum())

    r = _track(path, cfg)
    truth_rpm = _median_rpm(cfg, r)
    assert r.occluded_share > 0.03
    assert lies(r) == 0
    assert r.ambiguous and min(abs(c - truth_rpm) for c in r.candidates_rpm) <= 0.01 * abs(truth_rpm)
    # the counterfactual: the wires left as they are
    monkeypatch.setattr(evidence, "OCCLUDED_STD_REL", 0.0)
    bare = _track(path, cfg)
    assert bare.occluded_share == 0.0 and lies(bare) > 0


def test_a_rotor_behind_a_guard_running_up_is_right_where_valid(tmp_path_factory):
    path, cfg = _guarded(tmp_path_factory, "guard5", 5, "runup", 3.0, (48, 4, 0.15, 3.0), seed=5)
    r = _track(path, cfg)
    assert r.occluded_share > 0.05
    assert not r.ambiguous and r.resolved_by == "standstill" and r.valid.mean() > 0.4
    rms, worst = _errors(r, cfg)
    assert rms <= 0.003 and worst <= 0.02, (rms, worst)


def test_rpm_range_resolves_an_ambiguous_rotor(tmp_path_factory):
    path, cfg = _rotor(tmp_path_factory, "plain4", 4, "steady", 5.0, seconds=3.0, wobble_px=0.0)
    true_rpm = 5.0 * 60.0
    r = _track(path, cfg, rpm_range=(0.8 * true_rpm, 1.2 * true_rpm), symmetry=4)
    assert r.symmetry_source == "given"
    assert not r.ambiguous and r.resolved_by == "rpm_range", r.reason
    assert r.candidates_rpm and abs(r.candidates_rpm[0] - true_rpm) < 0.02 * true_rpm
    rms, worst = _errors(r, cfg)
    assert rms <= 0.003 and worst <= 0.02, (rms, worst)
    # an rpm_range holding no alias says so
    r2 = _track(path, cfg, rpm_range=(350.0, 400.0))
    assert r2.ambiguous and "rpm_range" in r2.reason and not r2.valid.any()
    # a range of magnitudes, either direction, in one pass: the 450 rpm alias spacing puts +300 and -150 rpm
    # both within 100..350 rpm, which is no answer; 250..350 holds only +300
    both = _track(path, cfg, rpm_range=(100.0, 350.0), either_direction=True, symmetry=4)
    assert both.ambiguous and not both.valid.any()
    got = sorted(both.candidates_rpm)
    assert len(got) == 2 and abs(got[0] + 150.0) < 6.0 and abs(got[1] - 300.0) < 6.0, got
    one = _track(path, cfg, rpm_range=(250.0, 350.0), either_direction=True, symmetry=4)
    assert not one.ambiguous and one.resolved_by == "rpm_range" and "either direction" in one.reason
    assert abs(one.median_rpm - true_rpm) < 0.02 * true_rpm


@pytest.mark.parametrize("scene", ["noise", "black"])
def test_noise_and_black_are_unusable(tmp_path_factory, scene):
    # (small: random pixels make a large file that decodes slowly)
    path, cfg = _rotor(tmp_path_factory, scene, 5, "constant", 2.0, seconds=1.5, scene=scene, size=(640, 360))
    r = track_polar(path)
    assert r.verdict == "unusable" and not r.valid.any()
    assert not r.ambiguous
    assert any("no consistent rotation" in x for x in r.reasons)


def test_bad_parameters(tmp_path_factory):
    path, _ = _rotor(tmp_path_factory, "black", 5, "constant", 2.0, seconds=1.5, scene="black", size=(640, 360))
    for kw in (dict(rpm_range=(300, 200)), dict(radii=(50, 20)), dict(symmetry=0), dict(center_x=-5, center_y=10),
               dict(center_x=100.0), dict(lowpass_cutoff=1.5)):
        with pytest.raises(BadParameter):
            track_polar(path, max_frames=10, **kw)


# --- a real phone clip ---------------------------------------------------------------------


@pytest.mark.skipif(not os.path.exists(FANREAL), reason="real clip ../shared/real-videos/fanreal.mp4 not present")
def test_real_ceiling_fan():
    # a hand-held clip of a 3-blade ceiling fan from below, turning clockwise at about 249 rpm
    # (49.8 deg/frame at 30 fps), i.e. -249 rpm counter-clockwise positive
    hinted = track_polar(FANREAL, rpm_range=(-300.0, -200.0))
    assert hinted.symmetry == 3 and not hinted.ambiguous and hinted.resolved_by == "rpm_range"
    assert hinted.verdict in ("good", "degraded") and hinted.valid.mean() > 0.5
    assert abs(abs(hinted.median_rpm) - 249.0) <= 0.03 * 249.0, hinted.median_rpm
    assert hinted.median_rpm < 0  # clockwise
    free = track_polar(FANREAL)
    assert free.ambiguous and free.verdict == "degraded" and not free.valid.any()
    assert min(abs(c + 249.0) for c in free.candidates_rpm) <= 0.03 * 249.0, free.candidates_rpm
    assert "ambiguous" in free.reason
    # the summary as JSON: meta.polar's fields as a track result carries them, and the candidates
    d = json.loads(json.dumps(free.as_dict(), allow_nan=False))
    assert {k: d[k] for k in free.meta_polar()} == free.meta_polar()
    assert d["symmetry"] == 3 and d["resolved_by"] is None and d["candidates_rpm"] == list(free.candidates_rpm)


def test_polar_blocks_kept_on_disk_round_trip_however_small(monkeypatch):
    import engine.tacho.polar as polar

    sp = polar._Spill()
    try:
        tiny = np.arange(2 * 1 * 720, dtype=np.float32).reshape(2, 1, 720) / 1440.0  # under any write buffer
        big = np.random.default_rng(0).random((30, 24, 1440), dtype=np.float32)
        sp.put(tiny, {})
        sp.put(big, {})
        assert np.allclose(sp.get(0), tiny, atol=1e-3) and np.allclose(sp.get(1), big, atol=1e-3)
        monkeypatch.setattr(polar, "MAX_SPILL_BYTES", sp.bytes)  # the bound reached: the next is left out
        sp.put(tiny, {})
        assert len(sp.blocks) == 2 and sp.full
    finally:
        sp.close()


def test_a_strobing_rotor_is_not_taken_for_one_at_rest(tmp_path_factory, monkeypatch):
    """10 blades at 72.7 deg/frame: 0.7 deg/frame from two blade pitches, the rotor looks nearly still
    all the time. Without motion into or out of the "standstill" nothing says it is one."""
    import engine.tacho.polar as polar

    path, cfg = _rotor(tmp_path_factory, "strobe10", 10, "steady", 72.7 * 30.0 / 360.0, seconds=3.0,
                       wobble_px=0.0)
    r = _track(path, cfg)
    assert r.ambiguous and r.resolved_by is None and not r.valid.any(), r.reason
    assert min(abs(c - _median_rpm(cfg, r)) for c in r.candidates_rpm) <= 0.03 * abs(_median_rpm(cfg, r))
    # the guard is what stops it: without it the "standstill" settles the wrong alias
    monkeypatch.setattr(polar, "STILL_EXIT_DEG_PER_FRAME", 0.0)
    fooled = _track(path, cfg)
    followed_rpm = float(np.median(fooled.increment_rad[1:])) * fooled.fps * 60.0 / (2 * np.pi)
    assert fooled.resolved_by == "standstill" and abs(followed_rpm) < 0.1 * abs(_median_rpm(cfg, r))
    assert not fooled.valid.any()  # (and the 3 deg/frame floor keeps its samples from being a lie)


def test_a_blurred_strobe_running_down_is_not_a_standstill(tmp_path, monkeypatch):
    """12 blades running down from 59 deg/frame (two blade pitches, minus 1) to 2 deg/frame. Followed
    from the start, it looks like a rotor at rest that then speeds up the other way, 60 deg/frame
    off: the motion out of the "standstill" is there, along the wrong alias. What tells them apart
    is blur: at 59 deg/frame the blades are smeared over most of a pitch, at rest they are sharp."""
    import engine.tacho.polar as polar

    look = Appearance(n_blades=12, hub_lum=0.541, background_lum=0.274, blade_lum=0.419, blade_texture=0.144,
                      blade_shade=-0.29)
    cfg = preset("phone", width=640, height=360, fps=60.0, seconds=5.0, profile="rundown", max_rev_per_s=9.78,
                 seed=2507, quality=22, exposure_s=0.00756, scene="round_hub", appearance=look)
    path = str(tmp_path / "strobe12down.mp4")
    render_video(path, cfg)
    r = _track(path, cfg)
    assert r.resolved_by != "standstill" and not r.valid.any(), r.reason
    assert "blurred" in r.reason
    # without the blur check the "standstill" settles the alias 60 deg/frame off (10 rev/s; believed, with
    # valid samples, while the continuity still followed the median of the last speeds)
    monkeypatch.setattr(polar, "STILL_SHARP_RATIO", 0.0)
    fooled = _track(path, cfg)
    truth = scene_params(cfg).profile.rev_per_s(fooled.t_s)
    assert fooled.resolved_by == "standstill"
    fin = np.isfinite(fooled.rev_per_s)
    assert fin.any() and np.median(np.abs(fooled.rev_per_s[fin] - truth[fin])) > 1.0


def test_a_rotor_creeping_under_3_deg_per_frame_is_not_confirmed(tmp_path_factory):
    # 2 deg/frame at 30 fps = 10 rpm; the range settles the alias, so only the floor can refuse it
    path, cfg = _rotor(tmp_path_factory, "creep5", 5, "steady", 2.0 * 30.0 / 360.0, seconds=3.0)
    r = _track(path, cfg, rpm_range=(5.0, 15.0))
    assert not r.ambiguous and r.resolved_by == "rpm_range", r.reason
    assert not r.valid.any()
    assert any("less than 3 deg per frame" in x for x in r.quality.reasons), r.quality.reasons


def test_a_rotor_near_a_strobe_is_not_confirmed_whatever_settles_its_alias(tmp_path_factory):
    """An 11-blade rotor with a hub mark running down from 5.3 rev/s at 60 fps: it starts 1 deg/frame
    short of one blade pitch per frame, so the image sees the blades creep back, and the static
    scene's residue makes the same absolute error in that creep as in a slow rotor (seen: 4 % fast,
    valid, resolved by the mark). The mark settles the alias; the creep is still not confirmed."""
    path, cfg = _rotor(tmp_path_factory, "nearstrobe11", 11, "rundown", 5.3, seconds=4.0, seed=3, hub_mark_lum=0.9,
                       fps=60.0)
    r = _track(path, cfg)
    assert not r.ambiguous and r.resolved_by == "once-per-revolution feature", r.reason
    truth = scene_params(cfg).profile.rev_per_s(r.t_s)
    pitch_deg = 360.0 / 11
    creep = np.abs((truth * 360.0 / 60.0 + 0.5 * pitch_deg) % pitch_deg - 0.5 * pitch_deg)
    near = (creep < 2.5) & (np.abs(truth) * 360.0 / 60.0 > 3.0)
    assert near.sum() > 20
    assert not (r.valid & near).any()
    assert any("whole number of its repeats" in x for x in r.quality.reasons), r.quality.reasons
    rms, worst = _errors(r, cfg)
    assert worst <= 0.02, worst

def test_a_measurement_bias_is_not_confirmed_where_the_annulus_halves_disagree(tmp_path):
    """A 10-blade rotor whose hub mark alone moves enough to be tracked (a small annulus, no symmetry),
    running down at 60 fps under a long exposure and heavy compression (crf 31): below 1 rev/s its
    rotation read 2-3 % slow and valid (held-out rotor draw 2712). The inner and the outer half of the
    annulus' rows read speeds 1-4 % apart there: those samples are not confirmed."""
    look = Appearance(n_blades=10, blade_lum=0.3202, background_lum=0.2634, hub_lum=0.6594, blade_texture=0.0704,
                      blade_shade=-0.3129, hub_mark_lum=0.9939)
    cfg = preset("phone", width=1920, height=1080, fps=60.0, seconds=5.0, profile="rundown", max_rev_per_s=10.37,
                 direction=-1, seed=2712, scene="round_hub", appearance=look, quality=31, exposure_s=0.00946,
                 wobble_px=0.0)
    path = str(tmp_path / "hubmark_crf31.mp4")
    render_video(path, cfg)
    r = _track(path, cfg)
    assert r.symmetry == 1, r.reason
    truth = scene_params(cfg).profile.rev_per_s(r.t_s)
    top = float(np.abs(truth).max())
    ok = r.valid & np.isfinite(r.rev_per_s)
    assert ok.mean() > 0.5
    err = np.abs(r.rev_per_s[ok] - truth[ok]) / np.maximum(np.abs(truth[ok]), 0.05 * top)
    assert err.max() <= 0.02, err.max()
    assert r.quality.stats["halves_differ_fraction"] > 0


def test_a_rotor_with_only_a_paint_mark_stays_one_fold(tmp_path_factory):
    """Blades as grey as the wall behind them and one dark mark on the hub: no symmetry. The shake
    removal of the symmetry test takes out only the first harmonic's part along the mean image's
    radial slope, not the mark."""
    path, cfg = _rotor(tmp_path_factory, "mark_only", 3, "steady", 1.2, seconds=3.0, seed=5, wobble_px=0.0,
                       blade_lum=0.5, background_lum=0.5, blade_texture=0.0, blade_shade=0.0, blade_radial=0.0,
                       hub_mark_lum=0.05)
    r = _track(path, cfg)
    assert r.symmetry == 1 and r.resolved_by == "no symmetry"
    rms, worst = _errors(r, cfg)
    assert rms <= 0.003 and worst <= 0.02, (rms, worst)



def test_a_blurred_rotor_coasting_to_a_stop_is_not_confirmed_where_the_static_split_moves_it(tmp_path):
    """A heavily blurred hex hub (one of the family's seeded looks) coasting from 2.4 rev/s to a stop at
    60 fps: over the block that holds the stop the rotation is measured about 14 % slow (the sharp rotor
    at rest and the blurred one turning are not one pattern). Refitting the static scene on the turning
    frames moves that speed by far more than 1 %: those samples are not confirmed, and the verdict says
    why; nothing valid is more than 2 % off."""
    from engine.synth.appearance import random_appearance

    cfg = preset("phone", width=1920, height=1080, fps=60.0, seconds=6.0, profile="stopstart", max_rev_per_s=2.4,
                 seed=5023, appearance=random_appearance(5023))
    path = str(tmp_path / "coast.mp4")
    render_video(path, cfg)
    r = _track(path, cfg)
    truth = scene_params(cfg).profile.rev_per_s(r.t_s)
    top = float(np.abs(truth).max())
    off = np.abs(r.rev_per_s - truth) > 0.02 * np.maximum(np.abs(truth), 0.05 * top)
    assert np.sum(off & np.isfinite(r.rev_per_s)) > 20  # the biased block is there to be caught
    assert not (r.valid & off).any()
    assert any("static scene" in x for x in r.quality.reasons), r.quality.reasons


@pytest.mark.parametrize("top_deg", [60.0, 120.0, 180.0])
def test_continuity_follows_a_fast_run_up_through_the_aliases_without_a_break(top_deg):
    # a 4-fold rotor (90 deg pitch) run up from rest to top_deg a frame along a smoothstep of 40 frames
    # (at most 1.5 * top / 40 deg a frame per frame: 6.75 for 180, a 0-450 rpm start in 1.3 s at 30 fps),
    # read modulo the pitch with 0.3 deg of noise: every pair is trusted, in one segment, on the true alias
    from engine.tacho.polar import _Continuity

    rng = np.random.default_rng(0)
    n_sym, dt = 4, 1.0 / 30.0
    x = np.clip(np.arange(70) / 40.0, 0.0, 1.0)
    true = np.radians(top_deg * x * x * (3 - 2 * x))
    cont = _Continuity()
    cont.step(np.nan, 1.0, dt, n_sym)  # (the first frame)
    for inc in true:
        cont.step(float(np.mod(inc + np.radians(rng.normal(0, 0.3)), 2 * np.pi / n_sym)), 0.9, dt, n_sym)
    assert all(cont.strong[1:]) and not any(cont.jump)
    assert set(cont.seg) == {0}
    assert np.abs(np.degrees(np.asarray(cont.inc[1:]) - true)).max() < 1.5



def test_continuity_keeps_a_run_up_on_its_alias_across_a_doubted_stretch_at_half_pitch():
    # a 4-fold rotor run up at 0.8 deg a frame per frame (the --from-rest draw 1004: 0 to 84 deg a frame at
    # 60 fps), its pairs doubted (no peak) for the 10 frames about half its 90 deg pitch: the trusted speeds
    # on either side of the doubt extend one trend, and the run-up stays one segment on the true alias (it
    # broke into four stretches, each a jump off the speed from before the doubt, and came out unusable)
    from engine.tacho.polar import _Continuity

    rng = np.random.default_rng(1)
    n_sym, dt = 4, 1.0 / 60.0
    true = np.radians(np.clip(0.8 * (np.arange(110) - 5), 0.0, 84.0))
    doubted = (np.degrees(true) > 40.0) & (np.degrees(true) < 49.0)
    cont = _Continuity()
    cont.step(np.nan, 1.0, dt, n_sym)
    for inc, doubt in zip(true, doubted):
        lag = float(np.mod(inc + np.radians(rng.normal(0, 0.3)), 2 * np.pi / n_sym))
        cont.step(lag, 0.0 if doubt else 0.95, dt, n_sym)
    trusted = np.asarray(cont.strong[1:])
    assert trusted.sum() >= len(true) - doubted.sum() - 1 and not any(cont.jump)
    assert set(cont.seg) == {0}
    assert np.abs(np.degrees(np.asarray(cont.inc[1:]) - true)[trusted]).max() < 1.5

def test_the_coherence_of_pair_rotations_tells_a_measured_rotation_from_noise():
    from engine.tacho.polar import _pair_coherence

    n_sym, t = 5, np.arange(300) / 30.0
    # a run-up to 40 deg a frame, seen modulo the pattern's 72 deg: each pair's rotation follows on from the last
    lag = np.mod(np.radians(40.0) * t / t[-1], 2 * np.pi / n_sym)
    assert _pair_coherence(lag, np.arange(1, 300), n_sym) > 0.99
    # pair rotations at random over the pattern's angle: no rotation measured
    noise = np.random.default_rng(3).uniform(0, 2 * np.pi / n_sym, 300)
    assert _pair_coherence(noise, np.arange(1, 300), n_sym) < 0.2


def test_a_rotor_too_faint_for_its_noise_states_no_candidates(tmp_path, monkeypatch):
    """A 5-blade rotor with a strip of tape, at 10.5 rev/s clockwise (above its blade-pass limit), in poor light:
    its blades 14 % and its wall 25 % bright under sensor noise of 12.5 grey levels. Its pairs' rotation is
    noise (correlation peak 0.37), and every alias of their median with it: the candidates it stated missed the
    truth by 23 %. It is unusable, and states none."""
    from engine.synth.video import SynthConfig
    from engine.tacho import polar

    look = Appearance(hub_lum=0.16979257489295316, background_lum=0.24530684895921379,
                      blade_lum=0.14126003317209224, n_blades=5, blade_texture=0.22988372833896265,
                      blade_shade=-0.3722140035243163, tape_lum=0.8593109951137294)
    cfg = SynthConfig(width=1280, height=720, seconds=5.0, profile="steady", max_rev_per_s=10.5, direction=-1, seed=15,
                      quality=22, exposure_s=0.0005545408800936768, noise_sigma=12.48395549545833, appearance=look,
                      scene="round_hub")
    path = str(tmp_path / "faint.mp4")
    render_video(path, cfg)
    r = _track(path, cfg)
    assert r.verdict == "unusable" and not r.ambiguous and not r.candidates_rpm and not r.valid.any()
    assert "not measured consistently" in r.reason, r.reason
    # what it said before: candidates, none within 3 % of the truth
    monkeypatch.setattr(polar, "CANDIDATE_COHERENCE", 0.0)
    before = _track(path, cfg)
    true_rpm = 60.0 * float(np.median(scene_params(cfg).profile.rev_per_s(before.t_s)))
    assert before.ambiguous and before.candidates_rpm
    assert min(abs(c - true_rpm) for c in before.candidates_rpm) > 0.03 * abs(true_rpm)
