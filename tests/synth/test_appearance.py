"""Appearance family and unusable scenes of the synthetic renderer: determinism, ranges, geometry, CLI."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from engine.errors import InputError
from engine.synth.appearance import (
    APPEARANCE_PRESETS, RANDOM_RANGES, Appearance, appearance_config, appearance_preset, radii_px,
    random_appearance, roi_side_px,
)
from engine.synth.scene import DEFAULT_LOOK
from engine.synth.video import (
    effective_exposure_s, effective_noise_sigma, iter_frames, preset, read_truth, render_frame, render_video,
    scene_params,
)

REPO = Path(__file__).resolve().parents[2]
SMALL = dict(width=320, height=240)


def _grey(rgb):
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float64)


def _ring(grey, cx, cy, r_px, n=720):
    """Luminance sampled (bilinear) along a circle, counter-clockwise from +x."""
    phi = 2 * np.pi * np.arange(n) / n
    mx = (cx + r_px * np.cos(phi)).astype(np.float32)[None, :]
    my = (cy - r_px * np.sin(phi)).astype(np.float32)[None, :]
    return cv2.remap(grey.astype(np.float32), mx, my, cv2.INTER_LINEAR)[0].astype(np.float64)


# --- the original look is untouched ------------------------------------------------

# sha256 of frames rendered before the appearance family existed (numpy 2.4.6, OpenCV 5.1.0, the
# code at 904e99b). One case has two: OpenCV's SIMD dispatch rounds one blur differently on a CPU
# without AVX-512 (the second digest: 904e99b itself rendered on an AMD EPYC, 2026-12-18)
_GOLDEN = [
    (dict(name="phone", width=320, height=240, seed=5), 0.37, 11,
     {"c2cc3769655a14c885aed6cda0e60a2ed99b045e57ab204f87332854a15803ff"}),
    (dict(name="spot_faint", width=1280, height=720, seed=7), 0.37, 11,
     {"5fdbc4a1545da2b3ffffca225863c217ba1bac0d3bf42d719f12b4d72d15d1b3",
      "477cdd9bfec5392bc0ca7f1a2a90e17b8f9bef819dc31502c58e77b27b3e8fb0"}),
    (dict(name="blurred_runup", width=960, height=540, seed=1, seconds=4.0), 1.9, 57,
     {"4eb7de0e09b0007c3fedbd98f713a69f8ce13d8441ad487d2d5c4dd9798c37e2"}),
]


@pytest.mark.skipif((np.__version__, cv2.__version__) != ("2.4.6", "5.1.0"),
                    reason="golden frames were recorded with numpy 2.4.6 / OpenCV 5.1.0")
@pytest.mark.parametrize("kw,t_s,index,digest", _GOLDEN, ids=["phone", "spot_faint", "blurred_runup"])
def test_no_appearance_renders_the_original_bytes(kw, t_s, index, digest):
    kw = dict(kw)
    cfg = preset(kw.pop("name"), **kw)
    assert hashlib.sha256(render_frame(cfg, t_s, frame_index=index).tobytes()).hexdigest() in digest


def test_ours_is_none():
    assert appearance_preset("ours") is None
    assert preset("phone", appearance="ours", **SMALL) == preset("phone", **SMALL)
    assert scene_params(preset("phone", **SMALL)).look is DEFAULT_LOOK


def test_roi_side_is_the_trackers():
    from engine.tacho.roi import default_size

    for h in (64, 240, 360, 480, 540, 720, 1080, 1440, 2160):
        assert roi_side_px(h) == default_size(h)


# --- seeded family ---------------------------------------------------------------------

def test_same_seed_same_appearance_and_pixels():
    assert random_appearance(17) == random_appearance(17)
    a = render_frame(preset("phone", appearance="random", seed=17, **SMALL), 0.4, 12)
    b = render_frame(preset("phone", appearance=random_appearance(17), seed=17, **SMALL), 0.4, 12)
    assert a.tobytes() == b.tobytes()
    c = render_frame(preset("phone", appearance="random", seed=18, **SMALL), 0.4, 12)
    assert random_appearance(18) != random_appearance(17)
    assert a.tobytes() != c.tobytes()


def _encoder_input_digest(cfg):
    h = hashlib.sha256()
    for _, pts, _, i420, _ in iter_frames(cfg):
        h.update(str(pts).encode())
        h.update(i420.tobytes())
    return h.hexdigest()


def test_same_seed_same_video_input_and_files(tmp_path):
    # The frames handed to the encoder are compared, not the .mp4: libx264 itself is
    # not always bit-reproducible run to run under memory churn (seen ~1 in 300-450
    # encodes of identical frames, with and without an appearance).
    cfg = preset("phone", appearance="random", seed=3, seconds=0.5, **SMALL)
    assert _encoder_input_digest(cfg) == _encoder_input_digest(preset("phone", appearance="random", seed=3,
                                                                      seconds=0.5, **SMALL))
    assert _encoder_input_digest(cfg) != _encoder_input_digest(cfg.model_copy(update={"appearance": random_appearance(4)}))
    render_video(tmp_path / "a.mp4", cfg)
    render_video(tmp_path / "b.mp4", cfg)
    for suffix in (".truth.csv", ".appearance.json"):
        assert (tmp_path / f"a.mp4{suffix}").read_bytes() == (tmp_path / f"b.mp4{suffix}").read_bytes()


def test_random_draws_stay_in_their_ranges():
    draws = [random_appearance(s) for s in range(200)]
    cols = {name: np.array([getattr(a, name) if getattr(a, name) is not None else np.nan for a in draws], float)
            for name in Appearance.model_fields if name not in ("logo_style", "background_tint", "blade_tint")}
    # the ranges the family promises
    assert np.all((cols["nut_radius_roi"] >= 0.2) & (cols["nut_radius_roi"] <= 0.4))
    assert np.all((cols["head_ratio"] >= 0.55) & (cols["head_ratio"] <= 0.75))
    assert np.all((cols["blur_deg"] >= 0) & (cols["blur_deg"] <= 40))
    assert np.all((cols["n_blades"] >= 3) & (cols["n_blades"] <= 12)) and set(cols["n_blades"]) == set(range(3, 13))
    assert np.all((cols["crf"] >= 18) & (cols["crf"] <= 32)) and cols["crf"].max() == 32
    assert cols["logo_contrast"].min() >= 0.1 and cols["logo_contrast"].min() < 0.13
    # every drawn factor within its table range (optional parts: when present)
    for name, (lo, hi) in RANDOM_RANGES.items():
        v = cols[name]
        if name in ("gap_lum", "groove_lum"):
            v = v / np.minimum(cols["nut_lum"], cols["head_lum"])  # drawn relative to the darker face
        if name in ("nut_lum", "washer_ratio", "highlight_strength", "chamfer_width", "chamfer_delta", "rim_width"):
            v = v[v > 0] if name != "washer_ratio" else v[np.isfinite(v)]
        if name == "chamfer_delta":
            v = np.abs(v)
            lo, hi = 0.0, hi
        assert np.all((v >= lo - 1e-12) & (v <= hi + 1e-12)), name
        # and the range is really used, not one corner of it
        if name not in ("nut_lum", "washer_ratio", "chamfer_delta"):
            assert np.ptp(v) > 0.5 * (hi - lo), name
    # optional parts and special relations occur, but not always
    for name in ("groove_radius", "washer_ratio"):
        assert 0.15 < np.isfinite(cols[name]).mean() < 0.85, name
    for name in ("chamfer_width", "rim_width", "highlight_strength"):
        assert 0.15 < (cols[name] > 0).mean() < 0.9, name
    equal = cols["nut_lum"] == cols["hub_lum"]
    slight = (cols["nut_lum"] - cols["hub_lum"] > 0.029) & (cols["nut_lum"] - cols["hub_lum"] < 0.101)
    assert 0.1 < equal.mean() < 0.3 and slight.mean() > 0.15
    assert np.all(cols["chamfer_width"][equal] > 0)  # a nut as bright as the hub keeps an edge
    assert (cols["nut_lum"] < cols["hub_lum"]).mean() > 0.1 and (cols["head_lum"] < cols["nut_lum"]).mean() > 0.1
    assert {a.logo_style for a in draws} == {"printed", "embossed", "outlined", "thin"}
    assert 0.5 < np.mean([a.maker_mark for a in draws]) < 0.95
    # independent: no strong correlation between factors that are drawn separately
    names = ["nut_radius_roi", "head_ratio", "blur_deg", "logo_contrast", "n_blades", "defocus_px", "noise_sigma",
             "head_lum", "hub_lum", "logo_height", "crf"]
    corr = np.corrcoef(np.stack([cols[n] for n in names]))
    assert np.abs(corr - np.eye(len(names))).max() < 0.25


def test_bad_appearance_input():
    with pytest.raises(InputError):
        appearance_preset("shiny")
    with pytest.raises(InputError):
        appearance_config("shiny")
    with pytest.raises(InputError):
        random_appearance(-1)
    with pytest.raises(InputError):
        preset("phone", appearance="shiny")
    with pytest.raises(InputError):  # the groove would leave the nut
        preset("phone", appearance=dict(head_ratio=0.75, groove_radius=1.3))
    with pytest.raises(InputError):
        preset("phone", scene="smoke")


@pytest.mark.parametrize("name", APPEARANCE_PRESETS)
def test_every_preset_renders(name):
    cfg = preset("phone", appearance=name, seconds=0.5, **SMALL)
    rgb = render_frame(cfg, 0.3, 9)
    assert rgb.shape == (240, 320, 3) and rgb.std() > 5


def test_strobe_runs_at_9_rev_per_s_and_smears_30_degrees():
    cfg = preset("phone", appearance="strobe", **SMALL)
    assert (cfg.profile, cfg.max_rev_per_s, cfg.fps) == ("constant", 9.0, 30.0)
    assert effective_exposure_s(cfg) * 9.0 * 360.0 == pytest.approx(30.0)
    assert 360 * 9 / 30 == 108  # deg per frame
    # the appearance's blur is capped at the frame period for slow fans
    slow = preset("phone", appearance=Appearance(blur_deg=40.0), max_rev_per_s=0.5, **SMALL)
    assert effective_exposure_s(slow) == pytest.approx(1 / 30)


def test_none_fields_defer_to_the_config():
    ap = random_appearance(5).model_copy(update=dict(noise_sigma=None, blur_deg=None))
    cfg = preset("phone", appearance=ap, noise_sigma=7.0, exposure_s=0.004, **SMALL)
    assert effective_noise_sigma(cfg) == 7.0 and effective_exposure_s(cfg) == 0.004
    own = preset("phone", appearance=random_appearance(5), **SMALL)
    assert effective_noise_sigma(own) == random_appearance(5).noise_sigma


# --- geometry and looks, measured on the pixels ---------------------------------------

_SHARP = dict(profile="constant", max_rev_per_s=1.0, seconds=1.0)


def test_machined_nut_is_only_slightly_brighter_than_the_hub():
    cfg = preset("clean", appearance="machined", width=1280, height=720, seed=4, **_SHARP)
    p = scene_params(cfg)
    grey = _grey(render_frame(cfg, 0.0))
    cx, cy = p.center_xy
    rad = radii_px(cfg.appearance, 720)
    r_o, r_i = rad["nut_radius_px"], rad["head_radius_px"]
    ap = cfg.appearance
    groove_px = ap.groove_radius * r_i
    hub = np.median(_ring(grey, cx, cy, 0.5 * (r_o + rad["hub_radius_px"])))
    band = np.median(_ring(grey, cx, cy, 0.5 * (groove_px + 0.866 * r_o)))  # between groove and nut flats
    groove = np.median(_ring(grey, cx, cy, 0.5 * (r_i * (1 + ap.gap_width) + groove_px)))
    head = np.median(_ring(grey, cx, cy, 0.2 * r_i))
    assert 0.03 * 255 < band - hub < 0.12 * 255  # the nut: a little brighter than the mid-grey hub
    assert 0.3 * 255 < hub < 0.55 * 255
    assert groove < hub - 0.2 * 255  # a dark groove around the head
    assert head > band + 0.25 * 255  # the head is the brightest part


def test_edges_only_nut_has_no_area_contrast():
    cfg = preset("clean", appearance="edges_only", width=1280, height=720, seed=4, **_SHARP)
    p = scene_params(cfg)
    grey = _grey(render_frame(cfg, 0.0))
    cx, cy = p.center_xy
    rad = radii_px(cfg.appearance, 720)
    hub = np.median(_ring(grey, cx, cy, 1.2 * rad["nut_radius_px"]))
    nut = np.median(_ring(grey, cx, cy, 0.7 * rad["nut_radius_px"]))
    edge = _ring(grey, cx, cy, 0.83 * rad["nut_radius_px"])  # crosses the chamfer band near the flats
    assert abs(nut - hub) < 2.0
    assert edge.max() > 1.25 * hub  # the lighter chamfer band (35 % brighter)


def _outline_radius(grey, thr):
    """Circumradius of the filled region above ``thr`` containing the frame's brightest blob (hexagon area)."""
    mask = (grey > thr).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(mask)
    cv2.drawContours(filled, [max(contours, key=cv2.contourArea)], -1, 1, thickness=-1)
    return np.sqrt(filled.sum() / 2.598076)  # area = 3 sqrt(3) / 2 R^2


@pytest.mark.parametrize("nut_radius_roi,head_ratio", [(0.2, 0.55), (0.3, 0.75), (0.4, 0.65)])
def test_radii_in_the_sidecar_are_the_drawn_ones(nut_radius_roi, head_ratio):
    ap = Appearance(hub_lum=0.08, nut_lum=0.5, head_lum=0.92, gap_lum=0.5, gap_width=0.0, nut_corner_delta=0.0,
                    background_lum=0.05, blade_lum=0.05,
                    head_corner_delta=0.0, logo_contrast=0.0, nut_radius_roi=nut_radius_roi, head_ratio=head_ratio)
    cfg = preset("clean", appearance=ap, width=1280, height=720, seed=1, **_SHARP)
    grey = _grey(render_frame(cfg, 0.0))
    rad = radii_px(ap, 720)
    tint = 0.98 * 255  # metal tint luminance
    assert _outline_radius(grey, 0.71 * tint) == pytest.approx(rad["head_radius_px"], rel=0.02)
    assert _outline_radius(grey, 0.29 * tint) == pytest.approx(rad["nut_radius_px"], rel=0.02)


@pytest.mark.parametrize("style", ["printed", "embossed", "outlined", "thin"])
@pytest.mark.parametrize("angle0", [0.4, 2.6])
def test_logo_sits_where_the_truth_angle_points(style, angle0):
    # 8.8 alone (no maker mark): the ink's centroid direction is the truth angle
    ap = random_appearance(11).model_copy(update=dict(
        logo_style=style, logo_contrast=0.4, maker_mark=False, highlight_strength=0.0, blur_deg=0.0,
        defocus_px=0.0, noise_sigma=0.0, head_lum=0.7))
    kw = dict(width=1280, height=720, seed=2, angle0_rad=angle0, **_SHARP)
    with_logo = _grey(render_frame(preset("clean", appearance=ap, **kw), 0.0))
    bare = _grey(render_frame(preset("clean", appearance=ap.model_copy(update=dict(logo_contrast=0.0)), **kw), 0.0))
    ys, xs = np.nonzero(np.abs(with_logo - bare) > 3)  # noise-free: any change is ink
    assert len(xs) > 20
    cx, cy = scene_params(preset("clean", appearance=ap, **kw)).center_xy
    ang = np.arctan2(-(ys.mean() - cy), xs.mean() - cx)
    assert abs(np.degrees((ang - angle0 + np.pi) % (2 * np.pi) - np.pi)) < 3.0


def test_family_really_varies():
    # luminance statistics of the ROI differ a lot between draws
    stats = []
    for seed in range(6):
        cfg = preset("phone", appearance="random", seed=seed, width=640, height=360, **_SHARP)
        p = scene_params(cfg)
        g = _grey(render_frame(cfg, 0.2))
        h = roi_side_px(360) // 2
        cx, cy = (int(round(v)) for v in p.center_xy)
        roi = g[cy - h:cy + h, cx - h:cx + h]
        stats.append((roi.mean(), roi.std()))
    stats = np.array(stats)
    assert np.ptp(stats[:, 0]) > 30 and np.ptp(stats[:, 1]) > 10


# --- scenes that must be unusable ------------------------------------------------------

def test_static_scene_stands_still(tmp_path):
    cfg = preset("phone", scene="static", seconds=0.5, seed=4, **SMALL)
    truth = render_video(tmp_path / "s.mp4", cfg)
    assert np.all(truth.rev_per_s == 0) and np.ptp(truth.angle_rad) == 0 and np.ptp(truth.outer_x) == 0
    assert truth.angle_rad[0] == scene_params(preset("phone", seed=4, **SMALL)).profile.angle0_rad
    quiet = dict(scene="static", autofocus=None, illumination=None, seed=4, seconds=2.0, **SMALL)
    still = preset("phone", noise_sigma=0.0, **quiet)
    a, b = render_frame(still, 0.1), render_frame(still, 1.7)
    assert a.tobytes() == b.tobytes()
    a, b = _grey(render_frame(preset("phone", **quiet), 0.1, 3)), _grey(render_frame(preset("phone", **quiet), 1.7, 51))
    d = a - b
    assert abs(d.mean()) < 0.3 and d.std() < 3.0 * np.sqrt(2) * 1.2  # noise only
    fan = _grey(render_frame(preset("phone", **{**quiet, "scene": "fan"}), 1.7, 51))
    assert np.abs(fan - a).max() > 100


def _sixfold(grey, cx, cy, r_px):
    ring = _ring(grey, cx, cy, r_px)
    spec = np.abs(np.fft.rfft(ring - ring.mean())) / len(ring)
    return spec[6] + spec[12]


def test_round_hub_has_no_hexagon(tmp_path):
    kw = dict(seconds=0.5, seed=6, profile="constant", max_rev_per_s=3.0, autofocus=None, **SMALL)
    truth = render_video(tmp_path / "r.mp4", preset("phone", scene="round_hub", **kw))
    fan_truth = render_video(tmp_path / "f.mp4", preset("phone", **kw))
    np.testing.assert_array_equal(truth.angle_rad, fan_truth.angle_rad)  # the true rotation
    np.testing.assert_allclose(truth.rev_per_s, 3.0)
    assert truth.scene == "round_hub" and truth.nut_radius_px is None and truth.info["cap_radius_px"] > 0
    assert scene_params(preset("phone", scene="round_hub", **kw)).look.round_hub
    for ap in (None, random_appearance(2).model_copy(update=dict(noise_sigma=None, blur_deg=0.0))):  # sharp, no noise
        cfg = preset("clean", scene="round_hub", appearance=ap, **{**kw, "width": 640, "height": 480})
        p = scene_params(cfg)
        r_o = radii_px(ap, 480)["nut_radius_px"]
        grey_r = _grey(render_frame(cfg, 0.2))
        grey_f = _grey(render_frame(cfg.model_copy(update={"scene": "fan"}), 0.2))
        round_6 = max(_sixfold(grey_r, *p.center_xy, f * r_o) for f in (0.5, 0.8, 0.95))
        fan_6 = max(_sixfold(grey_f, *p.center_xy, f * r_o) for f in (0.8, 0.95))
        assert round_6 < 0.3 and fan_6 > 2.0 and round_6 < 0.1 * fan_6, (round_6, fan_6)


def test_noise_and_black_scenes(tmp_path):
    for scene in ("noise", "black"):
        truth = render_video(tmp_path / f"{scene}.mp4", preset("phone", scene=scene, seconds=0.5, **SMALL))
        assert len(truth.frame) == 15
        back = read_truth(str(tmp_path / f"{scene}.mp4.truth.csv"))
        for col in ("angle_rad", "rev_per_s", "outer_x", "inner_y"):
            assert np.all(np.isnan(getattr(back, col))), (scene, col)
        assert back.scene == scene and back.nut_radius_px is None and back.hub_radius_px is None
    f0 = _grey(render_frame(preset("phone", scene="noise", **SMALL), 0.0, 0))
    f1 = _grey(render_frame(preset("phone", scene="noise", **SMALL), 0.033, 1))
    assert 110 < f0.mean() < 145 and f0.std() > 50 and np.abs(f0 - f1).mean() > 40
    black = _grey(render_frame(preset("phone", scene="black", **SMALL), 0.0, 0))
    assert black.mean() < 15 and 1.5 < black.std() < 5


# --- sidecar and truth ----------------------------------------------------------------

def test_sidecar_carries_radii_and_old_files_still_read(tmp_path):
    ap = random_appearance(8)
    path = tmp_path / "v.mp4"
    truth = render_video(path, preset("phone", appearance=ap, seconds=0.3, width=640, height=360, seed=8))
    side = json.loads((tmp_path / "v.mp4.appearance.json").read_text())
    assert Appearance.model_validate(side["appearance"]) == ap
    assert side["roi_side_px"] == roi_side_px(360)
    assert side["nut_radius_px"] == pytest.approx(ap.nut_radius_roi * roi_side_px(360))
    assert side["head_radius_px"] == pytest.approx(ap.head_ratio * side["nut_radius_px"])
    assert side["quality"] == ap.crf and side["noise_sigma"] == ap.noise_sigma
    back = read_truth(str(path) + ".truth.csv")
    assert back.nut_radius_px == truth.nut_radius_px == side["nut_radius_px"]
    assert back.head_radius_px == side["head_radius_px"] and back.scene == "fan"
    # the original look: the default radii
    truth = render_video(tmp_path / "o.mp4", preset("phone", seconds=0.2, width=640, height=360))
    assert truth.info["appearance"] is None and truth.nut_radius_px == pytest.approx(78.0 / 3)
    # a file from before the sidecar existed
    os.remove(tmp_path / "v.mp4.appearance.json")
    old = read_truth(str(path) + ".truth.csv")
    assert old.nut_radius_px is None and old.info is None and len(old.frame) == len(back.frame)


# --- CLI --------------------------------------------------------------------------------

def _cli(*args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "service.cli", "synth", *args],
                          capture_output=True, text=True, env=env, cwd=REPO, timeout=120)


def test_cli_random_appearance_and_flag_override(tmp_path):
    out = tmp_path / "r.mp4"
    res = _cli(str(out), "--appearance", "random", "--seed", "7", "--seconds", "0.3", "--width", "320",
               "--height", "240", "--noise-sigma", "0")
    assert res.returncode == 0, res.stderr
    assert len(res.stdout.strip().splitlines()) == 1
    side = json.loads(Path(str(out) + ".appearance.json").read_text())
    expect = random_appearance(7).model_copy(update=dict(noise_sigma=None))  # the flag wins
    assert Appearance.model_validate(side["appearance"]) == expect and side["noise_sigma"] == 0.0
    assert side["config"]["seed"] == 7


def test_cli_preset_look_and_scene(tmp_path):
    out = tmp_path / "s.mp4"
    res = _cli(str(out), "--appearance", "machined", "--scene", "static", "--seconds", "0.3",
               "--width", "320", "--height", "240")
    assert res.returncode == 0, res.stderr
    truth = read_truth(str(out) + ".truth.csv")
    assert truth.scene == "static" and np.all(truth.rev_per_s == 0)
    assert Appearance.model_validate(truth.info["appearance"]) == appearance_preset("machined")


@pytest.mark.parametrize("args", [["--appearance", "shiny"], ["--scene", "smoke"], ["--appearance", "random", "--seed", "-2"]])
def test_cli_bad_look_exits_2(tmp_path, args):
    res = _cli(str(tmp_path / "bad.mp4"), "--seconds", "0.2", *args)
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad.mp4").exists()
