"""Honest results: the cross-check against the image's own rotation, and the verdict.

Truth comes from the renderer (known speed) and from constructed inputs whose
answer is known (noise, black, a still scene, a round hub without a screw).
"""

import os

import cv2
import numpy as np
import pytest

from engine.synth.video import preset, render_video, scene_params
from engine.tacho.evidence import PolarSampler, hexagon_shape, rotation_peaks
from engine.tacho.models import TrackParams
from engine.tacho.pipeline import track_video
from engine.tacho.quality import agreement, image_speed, timing_ok
from engine.tacho.templates import render_hexagon

from ..conftest import ROOT

REAL = os.path.join(os.path.dirname(ROOT), "shared", "real-videos")


def _arr(v):
    return np.array([np.nan if x is None else x for x in v], dtype=float)


def test_hexagon_shape_tells_a_hexagon_from_a_circle_and_noise():
    n = 161
    hexa = render_hexagon((n, n), 80.0, 80.0, 50.0, 0.3).astype(np.float32)
    circle = np.zeros((n, n), np.float32)
    cv2.circle(circle, (80, 80), 46, 1.0, -1, lineType=cv2.LINE_AA)
    noise = np.random.default_rng(0).random((n, n)).astype(np.float32)
    fit = (80.0, 80.0, 50.0, 0.3)
    assert hexagon_shape(hexa, fit) > 0.9
    assert abs(hexagon_shape(circle, fit)) < 0.2
    assert abs(hexagon_shape(noise, fit)) < 0.3
    # the same hexagon fitted 30 deg off follows the outline the wrong way round
    assert hexagon_shape(hexa, (80.0, 80.0, 50.0, 0.3 + np.pi / 6)) < -0.5
    # rotational motion blur (the hexagon smeared over 30 deg) keeps it a hexagon
    m = [cv2.getRotationMatrix2D((80.0, 80.0), a, 1.0) for a in np.linspace(-15, 15, 31)]
    smeared = np.mean([cv2.warpAffine(hexa, mi, (n, n)) for mi in m], axis=0).astype(np.float32)
    assert hexagon_shape(smeared, fit) > 0.5


def test_rotation_peaks_measure_a_turned_pattern_with_the_static_scene_removed():
    n, rng = 121, np.random.default_rng(1)
    base = cv2.GaussianBlur(rng.random((n, n)).astype(np.float32), (0, 0), 2.0)
    static = np.zeros((n, n), np.float32)
    static[20:40, 70:100] = 0.8  # a highlight fixed on screen
    sampler = PolarSampler(n)
    step_deg = 7.3
    frames = []
    for k in range(12):
        m = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), step_deg * k, 1.0)  # counter-clockwise on screen
        frames.append(sampler.sample(cv2.warpAffine(base, m, (n, n), borderMode=cv2.BORDER_REFLECT) + static))
    lags, heights = rotation_peaks(np.stack(frames))
    assert np.isnan(lags[0]).all()
    d = np.degrees((lags[1:, 0] + np.pi) % (2 * np.pi) - np.pi)
    np.testing.assert_allclose(d, step_deg, atol=0.15)
    assert (heights[1:, 0] > 0.8).all()


def test_rotation_peaks_are_not_pulled_towards_zero_by_light_fixed_on_screen():
    # a smooth turning pattern (a broad correlation peak) lit unevenly by light fixed on screen:
    # one half of the ROI in shadow. The turning part is seen through that envelope, whose overlap
    # with itself falls off with the lag; not divided out, it read 0.49 deg short of 43.1 deg/frame
    n, rng = 121, np.random.default_rng(3)
    base = cv2.GaussianBlur(rng.random((n, n)).astype(np.float32), (0, 0), 5.0)
    base = (base - base.mean()) / base.std() * 0.15 + 0.5
    xx = np.mgrid[0:n, 0:n][1].astype(np.float32)
    gain = cv2.GaussianBlur(np.where(xx > 60, 1.0, 0.15).astype(np.float32), (0, 0), 3.0)
    sampler = PolarSampler(n)
    step_deg = 43.1
    frames = []
    for k in range(40):
        m = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), step_deg * k, 1.0)
        turned = cv2.warpAffine(base, m, (n, n), borderMode=cv2.BORDER_REFLECT)
        frames.append(sampler.sample((turned * gain).astype(np.float32)))
    lags, heights = rotation_peaks(np.stack(frames))
    d = np.degrees((lags[1:, 0] + np.pi) % (2 * np.pi) - np.pi)
    assert abs(float(np.mean(d)) - step_deg) < 0.1, np.mean(d)
    # the heights stay the plain normalised correlation (1 for a perfect match)
    assert (heights[1:, 0] > 0.6).all() and (heights[1:, 0] <= 1.0 + 1e-6).all()


def test_image_speed_confirms_a_right_track_and_rejects_a_wrong_one():
    fs, n = 30.0, 240
    t = np.arange(n) / fs
    true_inc = np.full(n, 2 * np.pi * 3.0 / fs)  # 3 rev/s
    lag = np.column_stack([true_inc % (2 * np.pi), (true_inc + 1.0) % (2 * np.pi)] + [np.full(n, np.nan)] * 2)
    height = np.column_stack([np.full(n, 0.9), np.full(n, 0.3)] + [np.full(n, np.nan)] * 2)
    right = image_speed(t, true_inc, lag, height)
    assert right.supported[1:].all()
    v_right = np.full(n, 3.0)
    assert agreement(v_right, right)[30:-30].all()
    wrong_inc = true_inc * 1.05  # a track 5 % fast (a fit that slides)
    wrong = image_speed(t, wrong_inc, lag, height)
    assert not agreement(np.full(n, 3.15), wrong)[30:-30].any()


@pytest.mark.parametrize("method, scene", [("hex", "noise"), ("hex", "black"), ("hex", "static"),
                                           ("hex", "round_hub"),
                                           # the default looks for any rotating part: a round hub is one
                                           ("auto", "noise"), ("auto", "black"), ("auto", "static")])
def test_scenes_without_a_turning_screw_are_unusable(tmp_path, method, scene):
    path = str(tmp_path / f"{scene}.mp4")
    render_video(path, preset("phone", width=640, height=360, seconds=2.0, seed=4, scene=scene))
    res = track_video(path, TrackParams(method=method))
    q = res.meta.quality
    assert q.verdict == "unusable", q
    assert np.mean(res.ias.valid) <= 0.05
    assert q.reasons and all(isinstance(r, str) and r for r in q.reasons)
    assert all(v is None for v in res.ias.rev_per_s)
    assert res.meta.method == ("hex" if method == "hex" else "polar")


def test_a_rendered_phone_video_is_confirmed_and_tells_no_lies(phone_clip):
    path, cfg, truth = phone_clip
    sp = scene_params(cfg)
    res = track_video(path, TrackParams(readout_s=sp.readout_s))
    q = res.meta.quality
    assert q.verdict in ("good", "degraded")
    t = np.asarray(res.ias.t_s)
    v, valid = _arr(res.ias.rev_per_s), np.asarray(res.ias.valid)
    true_v = sp.profile.rev_per_s(t)
    top = np.abs(true_v).max()
    assert valid.mean() > 0.5
    lies = valid & (np.abs(v - true_v) > 0.02 * np.maximum(np.abs(true_v), 0.05 * top))
    assert lies.sum() == 0


@pytest.mark.skipif(not os.path.isdir(REAL), reason="the shared real clips are not beside this checkout")
def test_real_clip_without_a_hex_screw_is_unusable_for_the_hex_method():
    res = track_video(os.path.join(REAL, "fanreal.mp4"), TrackParams(method="hex"), max_frames=90)
    q = res.meta.quality
    assert q.verdict == "unusable"
    assert not any(res.ias.valid)
    assert any("hexagonal" in r for r in q.reasons)


@pytest.mark.skipif(not os.path.isdir(REAL), reason="the shared real clips are not beside this checkout")
def test_real_fan_by_default_states_its_blade_alias_and_confirms_nothing():
    """The default (auto) finds no screw head on the ceiling fan and goes to polar: a 3-fold pattern at
    ~49.8 deg/frame is measured, but its alias is not known, so nothing is valid and 249 rpm clockwise
    (-249 counter-clockwise positive) is among the candidates."""
    res = track_video(os.path.join(REAL, "fanreal.mp4"), TrackParams())
    q = res.meta.quality
    assert res.meta.method == "polar" and "no hexagonal screw head" in res.meta.method_reason
    assert q.verdict == "degraded" and q.valid_fraction == 0.0 and not any(res.ias.valid)
    assert res.meta.ambiguity["symmetry"] == 3
    assert min(abs(c + 249.0) for c in res.meta.ambiguity["candidates_rpm"]) < 0.03 * 249.0


def test_bias_check_holds_at_a_start_from_standstill():
    """A run-up from rest: the low-pass rounds the bend off; no sample it passes carries more than
    ~1 % of true smoothing bias (the truth is the analytic angle's own low-passed speed)."""
    from engine.tacho.ias import ias_lowpassed
    from engine.tacho.quality import SPEED_FLOOR_REL, smoothing_bias, unbiased

    fs, acc, top = 30.0, 5.0, 6.0  # rev/s^2 up to 6 rev/s
    t = np.arange(300) / fs
    passed = worst = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        t0 = 4.0 + rng.uniform(0, 1 / fs)
        tau = np.clip(t - t0, 0.0, top / acc)
        v = acc * tau
        angle = 2 * np.pi * (0.5 * acc * tau**2 + top * np.maximum(t - t0 - top / acc, 0.0))
        measured = angle + np.radians(rng.uniform(0.3, 2.0)) * rng.standard_normal(t.size)
        est = ias_lowpassed(t, measured, 50, 0.1)
        ok = unbiased(est, smoothing_bias(t, measured, 50, 0.1), top) & (np.abs(est) >= SPEED_FLOOR_REL * top)
        true_bias = np.abs(ias_lowpassed(t, angle, 50, 0.1) - v) / np.maximum(v, SPEED_FLOOR_REL * top)
        passed += int(ok.sum())
        worst = max(worst, float(true_bias[ok].max()))
    assert passed > 20 * 80  # the steady parts and most of the ramp pass
    assert worst <= 0.012


@pytest.mark.parametrize("n_frames", [3, 5])
def test_a_clip_of_a_few_frames_gets_a_verdict_not_a_traceback(tmp_path, n_frames):
    path = str(tmp_path / f"c{n_frames}.mp4")
    render_video(path, preset("phone", width=640, height=360, seconds=n_frames / 30.0, scene="round_hub"))
    for method in ("hex", "polar", "auto"):
        res = track_video(path, TrackParams(method=method), workers=1)
        q = res.meta.quality
        assert q.verdict in ("unusable", "degraded") and q.reasons and not any(res.ias.valid), (method, q)
        assert all("could be  rpm" not in r for r in q.reasons)  # no empty candidate list


def test_a_hand_held_screw_head_is_confirmed_by_its_rotation_about_the_seen_centre(tmp_path):
    """A hex screw at 3 rev/s filmed hand-held (2 px RMS of shake at 720p): about the fixed axis the
    image's rotation contradicts the right track in about half the frames (0.29 valid); measured
    about the centre each frame's fit saw as well, it confirms it (about 0.5 valid), and no valid
    sample is more than 2 % off."""
    cfg = preset("phone", width=1280, height=720, seconds=5, profile="constant", max_rev_per_s=3.0, seed=3,
                 shake_px=2.0)
    path = str(tmp_path / "hand_held.mp4")
    render_video(path, cfg)
    r = track_video(path, TrackParams(method="hex"))
    t = np.asarray(r.ias.t_s)
    v = np.array([np.nan if x is None else x for x in r.ias.rev_per_s])
    ok = np.asarray(r.ias.valid, bool)
    truth = scene_params(cfg).profile.rev_per_s(t)
    assert r.meta.quality.verdict != "unusable" and r.meta.quality.valid_fraction >= 0.4, r.meta.quality
    assert np.all(np.abs(v[ok] - truth[ok]) <= 0.02 * np.abs(truth[ok]))


def test_a_sample_is_timed_right_only_where_its_delay_uncertainty_cannot_move_it_by_one_percent():
    # a run-up at 6 rev/s^2 from 1 to 7 rev/s: a sample's speed moves by 6 * u for a time u off; each
    # sample has its own uncertainty (its rows' depth in the frame): it is kept while 6 u <= 1 % of its speed
    t = np.linspace(0.0, 1.0, 101)
    v = 1.0 + 6.0 * t
    u = np.linspace(0.0, 0.02, t.size)
    ok = timing_ok(t, v, u, top=7.0)
    expect = 6.0 * u <= 0.01 * v
    assert ok[1:-1].tolist() == expect[1:-1].tolist() and 0 < ok.sum() < ok.size
    # one uncertainty for all samples, and none at all
    assert timing_ok(t, v, 0.005, top=7.0)[1:-1].tolist() == (6.0 * 0.005 <= 0.01 * v)[1:-1].tolist()
    assert timing_ok(t, v, 0.0, top=7.0).all() and timing_ok(t, v, np.zeros(t.size), top=7.0).all()

