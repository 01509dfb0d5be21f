"""The automatic rotation centre, against rendered truth: also where the scene is not point-symmetric."""

import numpy as np
import pytest

from engine.synth.appearance import Appearance
from engine.synth.video import preset, read_truth, render_video
from engine.tacho import roi
from engine.tacho.roi import _least_asymmetric, auto_center, radial_asymmetry


def _std_map(h, w, cx, cy, n, r_hub=6.0, r_tip=40.0):
    """What the temporal std of a rotor that turns, then stops, looks like.

    Rings about the axis (the turning hub and blade tips) and the imprint of
    ``n`` blades where they came to rest, on a faint gradient.
    """
    y, x = np.mgrid[0:h, 0:w].astype(float)
    r = np.hypot(x - cx, y - cy)
    phi = np.arctan2(y - cy, x - cx)
    rings = 0.3 * (np.abs(r - r_hub) < 2.0) + 0.2 * (np.abs(r - r_tip) < 1.5) + 0.1 * (r < r_tip)
    imprint = 0.1 * ((np.cos(n * phi) > 0.3) & (r > r_hub) & (r < r_tip))
    return 0.01 + 0.0001 * x + rings + imprint


@pytest.mark.parametrize("n", [3, 5, 6])
def test_the_least_asymmetric_point_is_the_rotors_centre(n):
    h, w, cx, cy = 180, 320, 171.3, 84.6
    img = _std_map(h, w, cx, cy, n)
    gx, gy = cx - 9.0, cy + 7.0  # a guess as far off as the reflection's was on a stopping 3-blade fan
    x, y, asym = _least_asymmetric(img, gx, gy, 18.0, 45.0)
    assert np.hypot(x - cx, y - cy) < 0.5
    assert asym < 0.7 * radial_asymmetry(img, gx, gy, 45.0)


def test_a_three_blade_rotor_that_stops_is_centred_to_a_pixel(tmp_path, monkeypatch):
    # a stop inside the first seconds leaves the three blades in the std map the centre is found on
    look = Appearance(hub_lum=0.444, background_lum=0.617, blade_lum=0.503, n_blades=3, blade_texture=0.186,
                      blade_shade=-0.326, hub_mark_lum=0.222)
    cfg = preset("phone", width=640, height=360, fps=30.0, seconds=4.0, profile="stopstart", max_rev_per_s=14.0,
                 seed=4, quality=32, exposure_s=0.011, wobble_px=0.0, scene="round_hub", appearance=look)
    path = str(tmp_path / "stop.mp4")
    render_video(path, cfg)
    truth = read_truth(path + ".truth.csv")
    axis = np.mean(truth.inner_x), np.mean(truth.inner_y)
    cx, cy = auto_center(path)
    assert np.hypot(cx - axis[0], cy - axis[1]) < 1.0
    # from the Y plane (the polar method's): as close, and within a fraction of a pixel of the colour frames'
    lx, ly = auto_center(path, luma_plane=True)
    assert np.hypot(lx - axis[0], ly - axis[1]) < 1.0
    assert np.hypot(lx - cx, ly - cy) < 0.3
    # the case is a hard one: the 180-degree reflection alone (the circles' check off) is pixels away
    monkeypatch.setattr(roi, "ASYMMETRY_GAIN", 0.0)
    monkeypatch.setattr(roi, "REFINE_SLACK", np.inf)
    rx, ry = auto_center(path)
    assert np.hypot(rx - axis[0], ry - axis[1]) > 3.0


@pytest.mark.parametrize("name", ["gop.avi", "runup.mp4"])
def test_two_threads_find_the_centre_a_read_in_order_finds(tmp_path, monkeypatch, name):
    """From the Y plane with threads=2 the first seconds are decoded in two halves side by side, split at a
    key frame: the same sums, so the same centre to the bit (and the right one)."""
    from engine.tacho.video import keyframe_indices

    cfg = preset("phone", width=640, height=360, fps=30.0, seconds=4.0, profile="runup", max_rev_per_s=12.0,
                 seed=6, wobble_px=0.0, scene="round_hub", appearance=Appearance(n_blades=5))
    path = str(tmp_path / name)
    render_video(path, cfg)
    truth = read_truth(path + ".truth.csv")
    one = auto_center(path, luma_plane=True)
    split = []
    real = roi._luma_sums_split

    def spy(*args):
        got = real(*args)
        split.append(got is not None)
        return got

    monkeypatch.setattr(roi, "_luma_sums_split", spy)
    two = auto_center(path, luma_plane=True, threads=2)
    keys = keyframe_indices(path)
    n_use = 120
    # (mpeg4 in .avi has a key frame every 12 frames; the h264 run-up's encoder may put none in the window)
    assert split == [bool(np.any((keys >= n_use / 4) & (keys <= 3 * n_use / 4)))]
    assert name != "gop.avi" or split == [True]
    assert two == one
    assert np.hypot(two[0] - np.mean(truth.inner_x), two[1] - np.mean(truth.inner_y)) < 1.0


def test_rotor_tilt_is_the_shape_whose_ellipses_the_std_map_is_constant_along():
    # a synthetic std map: a disc of radially varying std seen at 24 deg about an axis at 50 deg, over noise
    from engine.tacho.evidence import plane_to_image
    from engine.tacho.roi import rotor_tilt

    rng = np.random.default_rng(3)
    h, w, cx, cy = 160, 220, 105.3, 77.8
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    inv = np.linalg.inv(plane_to_image(24.0, 50.0))
    px = inv[0, 0] * (xx - cx) + inv[0, 1] * (yy - cy)
    py = inv[1, 0] * (xx - cx) + inv[1, 1] * (yy - cy)
    r = np.hypot(px, py)
    std = np.where(r < 60, 0.2 + 0.1 * np.cos(r / 6.0), 0.02) + rng.normal(0, 0.01, (h, w))
    tilt, axis = rotor_tilt(std, cx, cy, 70.0)
    assert abs(tilt - 24.0) <= 2.0 and abs(axis - 50.0) <= 4.0
    face_on = np.where(np.hypot(xx - cx, yy - cy) < 60, 0.2 + 0.1 * np.cos(np.hypot(xx - cx, yy - cy) / 6.0), 0.02)
    assert rotor_tilt(face_on + rng.normal(0, 0.01, (h, w)), cx, cy, 70.0) == (0.0, 0.0)


def _with_a_disc_in_front(path, cfg, center_xy, radius_px, grey):
    """Render ``cfg`` with a grey disc fixed in front of the rotor (a housing, a hand): its luma only."""
    from engine.synth.video import effective_quality, iter_frames
    from engine.synth.writer import VideoWriter, time_base_for

    y, x = np.mgrid[0:cfg.height, 0:cfg.width]
    inside = np.hypot(x - center_xy[0], y - center_xy[1]) <= radius_px
    tb = time_base_for(path, "h264", cfg.fps, False)
    with VideoWriter(path, "h264", cfg.width, cfg.height, cfg.fps, tb, quality=effective_quality(cfg, "h264")) as w:
        for _, pts, _, i420, _ in iter_frames(cfg, tb):
            i420[:cfg.height][inside] = grey
            w.write(i420, pts)


def test_a_rotor_partly_hidden_by_a_round_thing_is_centred_on_its_axis_not_on_the_thing(tmp_path, monkeypatch):
    """The std map's point reflection finds the centre of the most symmetric thing in it: where a disc fixed in
    front hides part of the rotor, the hole it leaves (its rim is the map's strongest edge). The map is round
    about the axis, hole or not, and the whole map is searched for that."""
    from engine.synth.video import scene_params

    cfg = preset("phone", width=640, height=360, fps=30.0, seconds=4.0, profile="constant", max_rev_per_s=1.4,
                 seed=11, wobble_px=0.0, scene="round_hub", appearance=Appearance(n_blades=8, blade_lum=0.7,
                                                                                   background_lum=0.45))
    axis = scene_params(cfg).center_xy
    path = str(tmp_path / "hidden.mp4")
    # a disc over a tenth of the blades' annulus, out towards their tips
    _with_a_disc_in_front(path, cfg, (axis[0] - 70.0, axis[1] + 50.0), 42.0, 90)
    cx, cy = auto_center(path, luma_plane=True)
    assert np.hypot(cx - axis[0], cy - axis[1]) < 1.5, (cx, cy, axis)
    # without the search, the hole's centre
    with monkeypatch.context() as m:
        m.setattr(roi, "_symmetric_elsewhere", lambda *a: None)
        hx, hy = auto_center(path, luma_plane=True)
    assert np.hypot(hx - axis[0], hy - axis[1]) > 20.0, (hx, hy, axis)
    # and a rounder point is taken only where the frames turn about it: offered one 60 px off the axis of the
    # rotor without the disc, the centre stays on the axis
    clean = str(tmp_path / "clean.mp4")
    render_video(clean, cfg)
    off = ((axis[0] + 60.0 + 0.5) * 0.25 - 0.5, (axis[1] + 0.5) * 0.25 - 0.5)  # (the std map's px)
    monkeypatch.setattr(roi, "_symmetric_elsewhere", lambda *a: off)
    sx, sy = auto_center(clean, luma_plane=True)
    assert np.hypot(sx - axis[0], sy - axis[1]) < 1.5, (sx, sy, axis)
    monkeypatch.setattr(roi, "TURN_GAIN", -1.0)
    wx, wy = auto_center(clean, luma_plane=True)
    assert np.hypot(wx - axis[0], wy - axis[1]) > 20.0, (wx, wy, axis)
