"""Synthetic video renderer: profiles, determinism, files, geometry, CLI."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from engine.errors import InputError
from engine.synth.video import (
    PROFILE_NAMES, make_profile, preset, read_truth, render_frame, render_video, scene_params,
)

REPO = Path(__file__).resolve().parents[2]
SMALL = dict(width=320, height=240)


# --- profiles -----------------------------------------------------------------

@pytest.mark.parametrize("name", PROFILE_NAMES)
def test_angle_derivative_is_speed(name):
    p = make_profile(name, 6.0, max_rev_per_s=12.0, seed=4)
    t = np.linspace(0.01, 5.99, 3001)
    h = 1e-4
    d_rev = (p.angle_rad(t + h) - p.angle_rad(t - h)) / (2 * h) / (2 * np.pi)
    assert np.max(np.abs(d_rev - p.rev_per_s(t))) < 1e-4


@pytest.mark.parametrize("name", PROFILE_NAMES)
def test_angle_is_accurate_integral(name):
    # independent quadrature: trapezoid on a grid 10x finer than the renderer's
    p = make_profile(name, 4.0, max_rev_per_s=14.0, seed=1)
    t = np.linspace(0.0, 4.0, 400_001)
    r = p.rev_per_s(t)
    ref = np.concatenate(([0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))))
    got = (p.angle_rad(t) - p.angle0_rad) / (2 * np.pi)
    assert np.max(np.abs(got - ref)) < 1e-6


def test_profile_shapes():
    up = make_profile("runup", 10.0, 10.0)
    assert abs(up.rev_per_s(0.0)) < 1e-12 and up.rev_per_s(9.9) > 9.5
    down = make_profile("rundown", 10.0, 10.0)
    assert down.rev_per_s(0.0) > 9.5 and down.rev_per_s(10.0) < 0.5
    ss = make_profile("stopstart", 10.0, 10.0)
    t = np.linspace(0, 10, 10001)
    still = np.abs(ss.rev_per_s(t)) < 1e-12
    assert 0.9 < still.sum() * 1e-3 < 1.2 and ss.rev_per_s(9.9) > 9.5
    steady = make_profile("steady", 20.0, 10.0, seed=3)
    r = steady.rev_per_s(np.linspace(0, 20, 20001))
    assert 0.005 < (r.max() - r.min()) / 20 <= 0.02


def test_constant_is_exactly_60_degrees_per_frame():
    p = make_profile("constant", 2.0, max_rev_per_s=5.0)
    step_deg = np.degrees(np.diff(p.angle_rad(np.arange(61) / 30.0)))
    np.testing.assert_allclose(step_deg, 60.0, atol=1e-9)


def test_direction_negates():
    t = np.linspace(0, 5, 501)
    ccw = make_profile("runup", 5.0, direction=1, seed=2)
    cw = make_profile("runup", 5.0, direction=-1, seed=2)
    np.testing.assert_allclose(cw.angle_rad(t), -ccw.angle_rad(t), atol=1e-12)
    np.testing.assert_allclose(cw.rev_per_s(t), -ccw.rev_per_s(t), atol=1e-12)


def test_bad_profile_input():
    with pytest.raises(InputError):
        make_profile("sawtooth", 1.0)
    with pytest.raises(InputError):
        make_profile("runup", -1.0)
    with pytest.raises(InputError):
        make_profile("runup", 1.0, wiggle=3)
    with pytest.raises(InputError):
        preset("phone", fps=-3)
    with pytest.raises(InputError):
        preset("nope")


# --- determinism ---------------------------------------------------------------

def test_same_seed_same_frame_different_seed_differs():
    a = render_frame(preset("phone", seed=5, **SMALL), 0.4)
    b = render_frame(preset("phone", seed=5, **SMALL), 0.4)
    c = render_frame(preset("phone", seed=6, **SMALL), 0.4)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()


def test_same_seed_same_video_and_truth(tmp_path):
    cfg = preset("phone", seconds=0.5, seed=9, **SMALL)
    ta = render_video(tmp_path / "a.mp4", cfg)
    tb = render_video(tmp_path / "b.mp4", cfg)
    assert (tmp_path / "a.mp4").read_bytes() == (tmp_path / "b.mp4").read_bytes()
    assert (tmp_path / "a.mp4.truth.csv").read_bytes() == (tmp_path / "b.mp4.truth.csv").read_bytes()
    tc = render_video(tmp_path / "c.mp4", preset("phone", seconds=0.5, seed=10, **SMALL))
    assert not np.array_equal(ta.angle_rad, tc.angle_rad)
    np.testing.assert_array_equal(ta.angle_rad, tb.angle_rad)


def test_a_frame_hook_draws_into_the_encoded_frames_and_leaves_the_truth_alone(tmp_path):
    cfg = preset("phone", seconds=0.3, fps=10, seed=9, **SMALL)
    plain = render_video(tmp_path / "plain.mp4", cfg)
    seen = []

    def black_corner(i, i420):
        seen.append(i)
        i420[:40, :60] = 0  # (luma rows come first)

    hooked = render_video(tmp_path / "hooked.mp4", cfg, frame_hook=black_corner)
    assert seen == list(range(len(plain.t_s)))
    np.testing.assert_array_equal(hooked.angle_rad, plain.angle_rad)
    a, b = cv2.VideoCapture(str(tmp_path / "plain.mp4")), cv2.VideoCapture(str(tmp_path / "hooked.mp4"))
    for _ in seen:
        fa, fb = (cv2.cvtColor(c.read()[1], cv2.COLOR_BGR2GRAY).astype(float) for c in (a, b))
        assert fb[4:36, 4:56].mean() < 20 < fa[4:36, 4:56].mean()  # the corner is black where the hook drew
        assert np.abs(fb[80:, 100:] - fa[80:, 100:]).mean() < 2.0  # and the rest the scene's


# --- files -----------------------------------------------------------------------

def _decode(path):
    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened()
    n, ms, shape = 0, [], None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        shape = frame.shape
        ms.append(cap.get(cv2.CAP_PROP_POS_MSEC))
        n += 1
    cap.release()
    return n, shape, np.array(ms)


@pytest.mark.parametrize("name,codec", [("v.mp4", None), ("v.avi", None), ("v.mkv", "hevc"), ("v.mov", "mpeg4")])
def test_video_decodes_with_opencv(tmp_path, name, codec):
    path = tmp_path / name
    truth = render_video(path, preset("phone", seconds=0.5, fps=30, codec=codec, **SMALL))
    n, shape, ms = _decode(path)
    assert n == len(truth.frame) == 15
    assert shape == (240, 320, 3)
    np.testing.assert_allclose(ms / 1000.0, truth.t_s, atol=1e-3)
    back = read_truth(str(path) + ".truth.csv")
    np.testing.assert_array_equal(back.frame, truth.frame)
    np.testing.assert_allclose(back.angle_rad, truth.angle_rad, atol=1e-11)
    np.testing.assert_allclose(back.inner_x, truth.inner_x, atol=1e-6)


@pytest.mark.parametrize("name,codec", [("v.mp4", "h264"), ("v.mkv", "hevc"), ("v.mov", "mpeg4")])
def test_vfr_timestamps_match_truth(tmp_path, name, codec):
    path = tmp_path / name
    truth = render_video(path, preset("vfr", seconds=2.0, codec=codec, drop_fraction=0.05, **SMALL))
    assert len(truth.frame) == 57  # 60 nominal, 3 dropped
    steps = np.diff(truth.t_s) * 30
    assert steps.max() > 1.5 and np.std(steps[steps < 1.5]) > 0.02  # drops and jitter are there
    n, _, ms = _decode(path)
    assert n == len(truth.frame)
    np.testing.assert_allclose(ms / 1000.0, truth.t_s, atol=1e-3)


def test_avi_rejects_vfr(tmp_path):
    with pytest.raises(InputError):
        render_video(tmp_path / "v.avi", preset("vfr", seconds=0.3, **SMALL))
    assert not (tmp_path / "v.avi").exists()


# --- geometry (measured with thresholds and moments, not the renderer's code) -----

def _face_mask(grey):
    """Filled screw face: the largest region brighter than the nut."""
    face = (grey > 175).astype(np.uint8)
    contours, _ = cv2.findContours(face, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(face)
    cv2.drawContours(filled, [max(contours, key=cv2.contourArea)], -1, 1, thickness=-1)
    return filled


def _measure_screw(rgb):
    """Inner hexagon centre and the direction of the heavier logo along its diagonal."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    filled = _face_mask(grey)
    m = cv2.moments(filled, binaryImage=True)
    cx, cy = m["m10"] / m["m00"], m["m01"] / m["m00"]
    inside = cv2.erode(filled, np.ones((7, 7), np.uint8)).astype(bool)
    ys, xs = np.nonzero(inside & (grey < 165))  # logo strokes
    dx, dy = xs - cx, -(ys - cy)  # y up
    # principal axis of the ink = the logo diagonal (mod pi)
    cov = np.cov(np.stack([dx, dy]))
    evals, evecs = np.linalg.eigh(cov)
    ax = evecs[:, np.argmax(evals)]
    proj = dx * ax[0] + dy * ax[1]
    heavy = proj > 0 if (proj > 0).sum() > (proj < 0).sum() else proj < 0  # "8.8" has more ink than "JD"
    angle = np.arctan2(dy[heavy].mean(), dx[heavy].mean())
    return (cx, cy), angle


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


@pytest.mark.parametrize("angle0", [0.0, 0.7, 2.3, -1.9, 3.0])
def test_clean_frame_geometry_matches_truth(tmp_path, angle0):
    cfg = preset("clean", seconds=0.2, fps=10, profile="constant", max_rev_per_s=1.0, angle0_rad=angle0, seed=3)
    truth = render_video(tmp_path / "g.mkv", cfg)
    rgb = render_frame(cfg, truth.t_s[1])
    (cx, cy), angle = _measure_screw(rgb)
    assert abs(cx - truth.inner_x[1]) < 0.3 and abs(cy - truth.inner_y[1]) < 0.3
    assert abs(np.degrees(_wrap(angle - truth.angle_rad[1]))) < 3.0
    # clean: no wobble, no parallax
    assert truth.outer_x[1] == truth.inner_x[1] and truth.outer_y[1] == truth.inner_y[1]


def test_wobble_moves_the_nut_where_truth_says(tmp_path):
    cfg = preset("clean", width=1280, height=720, seconds=0.5, fps=4, profile="constant",
                 max_rev_per_s=0.5, wobble_px=4.0, seed=2)
    truth = render_video(tmp_path / "w.mkv", cfg)
    assert np.hypot(np.diff(truth.outer_x[:2]), np.diff(truth.outer_y[:2]))[0] > 2.0  # the centre really moves
    for i in (0, 1):
        grey = cv2.cvtColor(render_frame(cfg, truth.t_s[i]), cv2.COLOR_RGB2GRAY)
        nut = (grey > 130).astype(np.uint8)  # nut + screw head, brighter than hub and wall
        contours, _ = cv2.findContours(nut, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        filled = np.zeros_like(nut)
        cv2.drawContours(filled, [max(contours, key=cv2.contourArea)], -1, 1, thickness=-1)
        m = cv2.moments(filled, binaryImage=True)
        assert abs(m["m10"] / m["m00"] - truth.outer_x[i]) < 0.3
        assert abs(m["m01"] / m["m00"] - truth.outer_y[i]) < 0.3


def test_camera_shake_moves_the_whole_image_where_truth_says(tmp_path):
    cfg = preset("clean", width=640, height=360, seconds=2.0, fps=10, profile="constant",
                 max_rev_per_s=0.5, wobble_px=0.0, shake_px=3.0, seed=4)
    truth = render_video(tmp_path / "s.mkv", cfg)
    still = cfg.model_copy(update=dict(shake_px=0.0))
    centre = np.array(scene_params(still).center_xy)
    shift = np.c_[truth.outer_x, truth.outer_y] - centre
    assert 1.5 < np.sqrt(np.mean(np.sum(shift**2, axis=1))) < 6.0  # about the RMS radius asked for
    assert np.ptp(shift[:, 0]) > 2.0 and np.ptp(shift[:, 1]) > 2.0  # both axes move
    win = cv2.createHanningWindow((640, 360), cv2.CV_32F)
    for i in (0, 7, 15):
        a = cv2.cvtColor(render_frame(cfg, truth.t_s[i]), cv2.COLOR_RGB2GRAY).astype(np.float32)
        b = cv2.cvtColor(render_frame(still, truth.t_s[i]), cv2.COLOR_RGB2GRAY).astype(np.float32)
        (dx, dy), _ = cv2.phaseCorrelate(b, a, win)  # the whole frame, background and all, moved
        assert abs(dx - shift[i, 0]) < 0.3 and abs(dy - shift[i, 1]) < 0.3, (dx, dy, shift[i])


def test_rolling_shutter_delays_lower_rows():
    # the screw at row y shows the angle at t + readout * y / height, not at t
    readout_s = 0.02
    cfg = preset("clean", profile="constant", max_rev_per_s=2.0, seconds=1.0, readout_s=readout_s, seed=5)
    (cx, cy), angle = _measure_screw(render_frame(cfg, 0.5))
    profile = make_profile("constant", 1.0, 2.0, angle0_rad=0.0)
    lag = profile.angle_rad(0.5 + readout_s * cy / cfg.height) - profile.angle_rad(0.5)
    assert np.degrees(lag) > 5.0
    from engine.synth.video import scene_params
    a0 = scene_params(cfg).profile.angle0_rad
    at_row = a0 + profile.angle_rad(0.5 + readout_s * cy / cfg.height)
    assert abs(np.degrees(_wrap(angle - at_row))) < 2.0


def test_center_is_seeded_off_frame_centre():
    cfg = preset("clean", **SMALL)
    centres = set()
    for seed in range(4):
        t = render_frame(cfg.model_copy(update={"seed": seed}), 0.0)
        grey = cv2.cvtColor(t, cv2.COLOR_RGB2GRAY)
        m = cv2.moments((grey > 175).astype(np.uint8), binaryImage=True)
        cx, cy = m["m10"] / m["m00"], m["m01"] / m["m00"]
        off = np.hypot(cx - 159.5, cy - 119.5) / 240
        assert 0.02 < off < 0.09
        centres.add((round(cx), round(cy)))
    assert len(centres) == 4


def test_long_exposure_smears_logos():
    base = dict(profile="constant", max_rev_per_s=13.5, seconds=1.0, angle0_rad=0.5, seed=1)
    sharp = cv2.cvtColor(render_frame(preset("clean", **base), 0.0), cv2.COLOR_RGB2GRAY)
    blurred = cv2.cvtColor(render_frame(preset("clean", exposure_s=0.006, **base), 0.0), cv2.COLOR_RGB2GRAY)
    face = _face_mask(sharp)
    m = cv2.moments(face, binaryImage=True)
    r_hex = np.sqrt(m["m00"] / 2.598)  # hexagon area = 3 sqrt(3) / 2 R^2
    yy, xx = np.mgrid[: sharp.shape[0], : sharp.shape[1]]
    # the logo annulus; the smeared hexagon corners darken the rim
    inside = np.hypot(xx - m["m10"] / m["m00"], yy - m["m01"] / m["m00"]) < 0.8 * r_hex
    n_sharp = np.count_nonzero(inside & (sharp < 165))
    n_blurred = np.count_nonzero(inside & (blurred < 165))
    # strokes along the motion stay dark (physically right), the rest smears out
    assert n_sharp > 100 and n_blurred < 0.5 * n_sharp
    assert blurred[inside].min() > sharp[inside].min() + 40


# --- CLI ------------------------------------------------------------------------

def _cli(*args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "service.cli", "synth", *args],
                          capture_output=True, text=True, env=env, cwd=REPO, timeout=120)


def test_cli_writes_video_and_truth(tmp_path):
    out = tmp_path / "cli.mp4"
    res = _cli(str(out), "--preset", "clean", "--profile", "steady", "--seconds", "0.4",
               "--width", "320", "--height", "240", "--seed", "2", "--max-rev-per-s", "5")
    assert res.returncode == 0, res.stderr
    assert out.exists() and Path(str(out) + ".truth.csv").exists()
    assert len(res.stdout.strip().splitlines()) == 1
    truth = read_truth(str(out) + ".truth.csv")
    assert len(truth.frame) == 12 and np.all(np.abs(truth.rev_per_s - 5.0) < 0.15)


@pytest.mark.parametrize("args", [["--fps", "-3"], ["--width", "321"], ["--max-rev-per-s", "40"]])
def test_cli_bad_argument_exits_2(tmp_path, args):
    res = _cli(str(tmp_path / "bad.mp4"), "--seconds", "0.2", *args)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad.mp4").exists()


def test_cli_unknown_extension_exits_2(tmp_path):
    res = _cli(str(tmp_path / "bad.gif"), "--seconds", "0.2")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1


def test_a_fan_guard_is_drawn_fixed_in_front_of_the_rotor():
    """The guard's radial wires hide the rotor: on a wire the pixel is the wire's grey whatever the blades
    do; between two wires the blades show, and turn."""
    from engine.synth.appearance import Appearance

    def frames(look):
        cfg = preset("phone", width=640, height=360, seconds=1.0, profile="steady", max_rev_per_s=2.0, seed=3,
                     scene="round_hub", appearance=look, wobble_px=0.0)
        return cfg, [cv2.cvtColor(render_frame(cfg, t), cv2.COLOR_RGB2GRAY).astype(float) for t in (0.0, 0.05, 0.1)]

    n_wires = 24
    cfg, guarded = frames(Appearance(n_blades=5, blade_lum=0.15, background_lum=0.6, guard_wires=n_wires,
                                     guard_lum=0.9, guard_wire_px=8.0))
    _, bare = frames(Appearance(n_blades=5, blade_lum=0.15, background_lum=0.6))
    cx, cy = scene_params(cfg).center_xy
    pitch = 2 * np.pi / n_wires
    r = 0.3 * cfg.height

    def at(img, a):
        return img[int(round(cy + r * np.sin(a))), int(round(cx + r * np.cos(a)))]

    for k in range(0, n_wires, 5):
        on, off = (k - 0.5) * pitch, k * pitch  # (the wires lie half a pitch off the +x axis, image y down)
        wire = [at(f, on) for f in guarded]
        assert max(wire) - min(wire) < 6 and np.mean(wire) > 170  # (grey 0.9, lit as the scene)
        # between the wires the guarded and the bare rotor are one picture
        assert max(abs(at(g, off) - at(b, off)) for g, b in zip(guarded, bare)) < 6
    # and the blades turn there (somewhere between the wires a pixel changes by a blade's contrast)
    changes = [max(at(f, k * pitch) for f in guarded) - min(at(f, k * pitch) for f in guarded) for k in range(n_wires)]
    assert max(changes) > 40
