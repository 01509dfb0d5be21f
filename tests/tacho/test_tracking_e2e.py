"""End to end: rendered clips tracked by the product, checked against their truth."""

import json
import subprocess
import sys

import numpy as np

from engine.tacho.models import TrackParams, TrackResult
from engine.tacho.pipeline import track_video
from engine.tacho.roi import auto_center

from ..conftest import ROOT


def _ias_error_pct(result, truth):
    t = np.asarray(result.ias.t_s)
    v = np.array([np.nan if x is None else x for x in result.ias.rev_per_s])
    true_v = np.interp(t, truth.t_s, truth.rev_per_s)
    keep = (t > t[0] + 1.0) & (t < t[-1] - 1.0)
    err = v[keep] - true_v[keep]
    vmax = np.abs(truth.rev_per_s).max()
    return 100 * np.sqrt(np.nanmean(err**2)) / vmax, 100 * np.nanmax(np.abs(err)) / vmax, np.isfinite(err).mean()


def test_phone_runup_ias_matches_truth(phone_clip):
    path, cfg, truth = phone_clip
    res = track_video(path, TrackParams(readout_s=0.6 / cfg.fps), workers=1)
    rms, mx, valid = _ias_error_pct(res, truth)
    # valid means confirmed to 2 % (engine.tacho.quality): the first second of
    # a run-up from standstill is not, as the low-pass rounds it off
    assert valid > 0.8, valid
    assert rms < 0.3 and mx < 2.0, (rms, mx)
    # angles match the truth up to a constant, with no 60/180 degree flips left
    ta = np.array([f.t_angle_s for f in res.frames])
    inside = ta <= truth.t_s[-1]  # the truth CSV ends at the last frame's row 0
    ang = np.array([f.angle_rad for f in res.frames])[inside]
    true_a = np.interp(ta[inside], truth.t_s, truth.angle_rad)
    d = np.degrees(ang - true_a)
    d -= 360 * np.round(np.median(d) / 360)
    # a cold start needs a couple of frames to settle below a degree
    assert np.abs(d[3:] - np.median(d)).max() < 3.0 and np.abs(d[:3] - np.median(d)).max() < 10.0
    assert abs(np.median(d)) < 3.0  # the logo fixes the absolute zero too


def test_without_the_readout_time_half_the_frame_period_is_taken(phone_clip):
    # the clip's rolling shutter reads out in 0.6 frame periods; not told, the track takes 0.5: the very
    # times and speeds of a track told 0.5, less the samples the unknown rest could move by over 1 %
    path, cfg, truth = phone_clip
    told = track_video(path, TrackParams(readout_s=0.5 / cfg.fps), workers=1)
    unknown = track_video(path, TrackParams(), workers=1)
    assert told.meta.readout_s_assumed is None
    assert unknown.meta.readout_s == 0 and abs(unknown.meta.readout_s_assumed - 0.5 / cfg.fps) < 1e-6
    np.testing.assert_allclose(unknown.ias.t_s, told.ias.t_s, rtol=0, atol=1e-6)
    diff = lambda r: np.array(r.ias.methods.differencing.rev_per_s, dtype=float)  # noqa: E731
    np.testing.assert_allclose(diff(unknown), diff(told), rtol=1e-4, atol=1e-6)
    ok_u, ok_t = np.asarray(unknown.ias.valid), np.asarray(told.ias.valid)
    assert not (ok_u & ~ok_t).any() and 0 < ok_u.sum() < ok_t.sum()
    # each row's angle is timed at its readout: the head's rows about half a period's share late
    ta = np.array([f.t_angle_s for f in unknown.frames])
    t0 = np.array([f.t_s for f in unknown.frames])
    rows = np.array([f.inner.y if f.inner is not None else np.nan for f in unknown.frames])
    np.testing.assert_allclose((ta - t0)[np.isfinite(rows)], (0.5 / cfg.fps * rows / cfg.height)[np.isfinite(rows)],
                               atol=1e-6)
    # and no confirmed sample is more than 2 % off the rendered truth
    t = np.asarray(unknown.ias.t_s)
    v = np.array([np.nan if x is None else x for x in unknown.ias.rev_per_s])
    true_v = np.interp(t, truth.t_s, truth.rev_per_s)
    top = np.abs(truth.rev_per_s).max()
    assert not (ok_u & (np.abs(v - true_v) > 0.02 * np.maximum(np.abs(true_v), 0.05 * top))).any()


def test_auto_roi_lands_on_the_screw(phone_clip):
    path, cfg, truth = phone_clip
    cx, cy = auto_center(path)
    assert np.hypot(cx - truth.outer_x.mean(), cy - truth.outer_y.mean()) < 3.0


def test_sixty_degrees_per_frame_from_the_first_frame(tmp_path):
    from engine.synth.video import preset, read_truth, render_video

    path = str(tmp_path / "sixty.mp4")
    render_video(path, preset("phone", width=1280, height=720, seconds=2.0, profile="constant", max_rev_per_s=5.0,
                              fps=30, seed=4))
    truth = read_truth(path + ".truth.csv")
    res = track_video(path, TrackParams(readout_s=0.02), workers=1)
    ang = np.array([f.angle_rad for f in res.frames])
    inc = np.degrees(np.diff(ang))
    np.testing.assert_allclose(inc, 60.0, atol=1.5)
    v = np.array(res.ias.methods.differencing.rev_per_s, dtype=float)
    assert np.abs(v[10:-10] - 5.0).max() < 0.05  # the ends carry the low-pass edge transient
    assert np.abs(truth.rev_per_s - 5.0).max() < 1e-9


def test_same_seed_same_result(phone_clip):
    path, cfg, _ = phone_clip
    a = track_video(path, TrackParams(seed=3), max_frames=15)
    b = track_video(path, TrackParams(seed=3), max_frames=15)
    assert [f.inner for f in a.frames] == [f.inner for f in b.frames]


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "service.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, **kw)


def test_cli_track_writes_result_plot_and_overlay(phone_clip, tmp_path):
    path, cfg, truth = phone_clip
    out, plot, overlay = tmp_path / "r.json", tmp_path / "ias.png", tmp_path / "ov.png"
    p = _cli("track", path, "--max-frames", "40", "--workers", "1", "--out", str(out), "--plot", str(plot),
             "--overlay", str(overlay), "--seed", "1")
    res = TrackResult.model_validate_json(out.read_text())
    # the first 40 frames of a run-up from standstill confirm little: the verdict sets the exit status
    # (3 for unusable, the result written all the same), never an error
    assert p.returncode == (3 if res.meta.quality.verdict == "unusable" else 0), p.stderr
    assert res.meta.n_frames == 40 and res.meta.seed == 1 and res.meta.profile == "fast"
    assert set(json.loads(out.read_text())) == {"meta", "frames", "ias"}
    assert plot.read_bytes()[:4] == b"\x89PNG" and overlay.read_bytes()[:4] == b"\x89PNG"
    assert "frames" in p.stderr  # progress bar


def test_cli_errors_exit_2_with_one_line(tmp_path, phone_clip):
    bad = tmp_path / "text.mp4"
    bad.write_text("not a video")
    cases = [
        ("track", str(bad)),
        ("track", str(tmp_path / "missing.mp4")),
        ("track", phone_clip[0], "--stages", "4"),
        ("track", phone_clip[0], "--center", "abc"),
        ("track", phone_clip[0], "--center", "5000,10"),
        ("track", phone_clip[0], "--size", "5"),
        ("track", phone_clip[0], "--out", str(tmp_path / "r.txt")),
    ]
    for args in cases:
        p = _cli(*args)
        assert p.returncode == 2, (args, p.stderr)
        lines = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("ordertrack: error:"), (args, p.stderr)
