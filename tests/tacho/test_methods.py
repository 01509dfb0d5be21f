"""The tracking methods through track_video: hex, polar and auto give one TrackResult shape."""

import os

import numpy as np
import pytest

from engine.synth.appearance import Appearance
from engine.synth.video import preset, render_video, scene_params
from engine.tacho.models import TrackParams
from engine.tacho.pipeline import track_video

from ..conftest import ROOT

FANREAL = os.path.join(os.path.dirname(ROOT), "shared", "real-videos", "fanreal.mp4")


def _arr(v):
    return np.array([np.nan if x is None else x for x in v], dtype=float)


def test_auto_picks_hex_on_a_screw_head_and_matches_it_exactly(phone_clip):
    path, cfg, _ = phone_clip
    hexed = track_video(path, TrackParams(method="hex", readout_s=0.02))
    auto = track_video(path, TrackParams(method="auto", readout_s=0.02))
    assert auto.meta.method == "hex" and "hexagonal screw head" in auto.meta.method_reason
    assert auto.ias == hexed.ias and auto.frames == hexed.frames


def test_auto_keeps_whichever_of_a_poorly_confirmed_hex_track_and_the_annulus_confirms_more(phone_clip, monkeypatch):
    """Where the hex track confirms fewer samples than AUTO_FALLBACK_VALID, auto measures the annulus too
    and returns the one with more valid samples. With the bar above 100 %, every hex track is compared."""
    import engine.tacho.pipeline as pipeline

    path, cfg, _ = phone_clip
    params = dict(readout_s=0.02)
    hexed = track_video(path, TrackParams(method="hex", **params))
    polar = track_video(path, TrackParams(method="polar", **params), workers=2)
    monkeypatch.setattr(pipeline, "AUTO_FALLBACK_VALID", 1.01)
    auto = track_video(path, TrackParams(method="auto", **params), workers=2)
    hv, pv = hexed.meta.quality.valid_fraction, polar.meta.quality.valid_fraction
    if pv > hv:
        assert auto.meta.method == "polar" and "confirmed in only" in auto.meta.method_reason
        assert auto.ias == polar.ias
    else:
        assert auto.meta.method == "hex" and auto.ias == hexed.ias
    assert auto.meta.quality.valid_fraction == max(hv, pv)


def test_auto_falls_back_to_polar_on_a_rotor_without_a_screw(tmp_path):
    path = str(tmp_path / "rotor.mp4")
    look = Appearance(n_blades=5, hub_mark_lum=0.9)
    cfg = preset("phone", width=1280, height=720, seconds=4.0, profile="runup", max_rev_per_s=3.0, seed=7,
                 scene="round_hub", appearance=look)
    render_video(path, cfg)
    res = track_video(path, TrackParams(method="auto"))
    assert res.meta.method == "polar" and res.meta.method_reason
    # no readout time given: the annulus' centre rows are timed half a frame period's share late
    assumed = res.meta.readout_s_assumed
    assert res.meta.readout_s == 0 and abs(assumed - 0.5 / cfg.fps) < 1e-6
    late = np.array([f.t_angle_s - f.t_s for f in res.frames])
    np.testing.assert_allclose(late, assumed * res.meta.roi.center_y / cfg.height, atol=1e-9)
    np.testing.assert_allclose(res.ias.t_s, [f.t_angle_s for f in res.frames], atol=1e-9)
    t = np.asarray(res.ias.t_s)
    v, ok = _arr(res.ias.rev_per_s), np.asarray(res.ias.valid)
    true_v = scene_params(cfg).profile.rev_per_s(t)
    top = np.abs(true_v).max()
    assert ok.any()
    assert not (ok & (np.abs(v - true_v) > 0.02 * np.maximum(np.abs(true_v), 0.05 * top))).any()


def test_auto_takes_the_annulus_where_a_hand_held_screw_head_track_is_unusable(tmp_path):
    """A hex screw filmed hand-held (2 px RMS of shake at 720p): the image's rotation about the axis does
    not confirm the head's track, so hex is unusable; auto then measures the annulus' rotation, which
    takes the shake out, and says why. Every sample it calls valid is within 2 % of the truth."""
    path = str(tmp_path / "shaken.mp4")
    cfg = preset("phone", width=1280, height=720, seconds=6.0, profile="runup", seed=2, shake_px=2.0)
    render_video(path, cfg)
    hexed = track_video(path, TrackParams(method="hex"), workers=2)
    assert hexed.meta.quality.verdict == "unusable"
    auto = track_video(path, TrackParams(method="auto"), workers=2)
    assert auto.meta.method == "polar" and "unusable" in auto.meta.method_reason, auto.meta.method_reason
    assert auto.meta.quality.verdict != "unusable" and auto.meta.quality.valid_fraction >= 0.3
    t = np.asarray(auto.ias.t_s)
    v, ok = _arr(auto.ias.rev_per_s), np.asarray(auto.ias.valid)
    true_v = scene_params(cfg).profile.rev_per_s(t)
    assert np.all(np.abs(v[ok] - true_v[ok]) <= 0.02 * np.abs(true_v[ok]))


@pytest.mark.skipif(not os.path.exists(FANREAL), reason="the shared real clips are not beside this checkout")
def test_real_fan_polar_states_the_alias_or_takes_the_hint():
    plain = track_video(FANREAL, TrackParams(method="polar"))
    assert plain.meta.ambiguity is not None and plain.meta.ambiguity["symmetry"] == 3
    assert min(abs(abs(c) - 249.0) for c in plain.meta.ambiguity["candidates_rpm"]) < 0.03 * 249
    assert not any(plain.ias.valid)
    hinted = track_video(FANREAL, TrackParams(method="polar", rpm_min=200, rpm_max=300))
    rpm = _arr(hinted.ias.rpm)[np.asarray(hinted.ias.valid)]
    assert rpm.size > 0.5 * len(hinted.ias.valid)
    assert abs(np.median(np.abs(rpm)) - 249.0) < 0.03 * 249
