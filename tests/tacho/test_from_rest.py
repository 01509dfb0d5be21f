"""A machine filmed from rest: the rotor still for its first seconds, then run up (truth: the renderer's).

Two things lost such a run-up: the automatic centre looked at the first 4 s only, where nothing turns (no
centre: unusable), and "nothing turns" was judged on the median frame pair, which is still where the rotor
rests for more than half the clip (unusable too).
"""

import numpy as np
import pytest

from engine.errors import NoRotation
from engine.synth.video import preset, render_video, scene_params
from engine.tacho.models import TrackParams
from engine.tacho.pipeline import track_video
from engine.tacho.roi import auto_center

STILL_S = 6.0


@pytest.fixture(scope="module")
def from_rest(tmp_path_factory):
    cfg = preset("phone", width=640, height=360, seconds=STILL_S + 5.0, seed=4, profile="runup", max_rev_per_s=2.0,
                 profile_kw=dict(start_s=STILL_S, end_s=STILL_S + 3.0))
    path = str(tmp_path_factory.mktemp("rest") / "from_rest.mp4")
    render_video(path, cfg)
    return path, cfg


def test_the_centre_is_found_where_the_rotor_starts_turning(from_rest):
    path, cfg = from_rest
    true_x, true_y = scene_params(cfg).center_xy
    cx, cy = auto_center(path)
    assert np.hypot(cx - true_x, cy - true_y) < 3.0, (cx, cy, true_x, true_y)
    # the first seconds alone show nothing turning
    with pytest.raises(NoRotation):
        auto_center(path, search_s=4.0)


@pytest.mark.parametrize("method", ["hex", "polar"])
def test_a_run_up_from_rest_is_measured_and_tells_no_lies(from_rest, method):
    path, cfg = from_rest
    sp = scene_params(cfg)
    res = track_video(path, TrackParams(method=method, readout_s=sp.readout_s))
    t = np.asarray(res.ias.t_s)
    v = np.array([np.nan if x is None else x for x in res.ias.rev_per_s])
    valid = np.asarray(res.ias.valid)
    truth = sp.profile.rev_per_s(t)
    # (the median frame pair is at rest: more than half the pairs turn less than 0.3 deg)
    assert np.median(np.abs(np.diff(sp.profile.angle_rad(t)))) < np.radians(0.3)
    assert res.meta.method == method and res.meta.quality.verdict != "unusable", res.meta.quality.reasons
    assert valid[t > STILL_S + 3.0].mean() > 0.5  # at full speed, measured
    top = float(np.abs(truth).max())
    lies = valid & (np.abs(v - truth) > 0.02 * np.maximum(np.abs(truth), 0.05 * top))
    assert not lies.any(), t[lies]


@pytest.mark.parametrize("method", ["hex", "polar"])
def test_a_rotor_at_rest_with_something_passing_in_front_stays_unusable(tmp_path, method):
    """A bar swept across a rotor at rest for half the clip moves the picture in many frames: "nothing turns" is
    no longer the median pair (above), so this is what keeps it from passing for a speed. Seen: 8 % of the polar
    pairs read about 2 deg a frame while the bar crossed the rotor, none of them valid (they turn too little to
    be measured to 2 %, and the annulus' halves disagree)."""
    cfg = preset("phone", width=640, height=360, seconds=4.0, seed=4, scene="round_hub" if method == "polar" else "fan",
                 profile="constant", max_rev_per_s=0.001)
    w = cfg.width

    def sweep(i, i420):
        u = (i / cfg.fps - 1.0) / 2.0  # from 1 s to 3 s, left to right
        if 0.0 <= u <= 1.0:
            x = int(-0.2 * w + 1.4 * w * u)
            i420[:cfg.height, max(0, x):max(0, min(w, x + int(0.08 * w)))] = 40

    path = str(tmp_path / "passing.mp4")
    render_video(path, cfg, frame_hook=sweep)
    res = track_video(path, TrackParams(method=method, readout_s=scene_params(cfg).readout_s))
    assert res.meta.quality.verdict == "unusable" and not any(res.ias.valid), res.meta.quality.reasons



@pytest.fixture(scope="module")
def fan_from_rest(tmp_path_factory):
    """A 10-blade fan (no mark) still for 4.2 s at 60 fps, then run up to 1.8 rev/s clockwise in 1 s: its first
    block (240 frames) is all at rest. The look of ``bench/rotor_family.py --from-rest`` seed 3, at 360p."""
    from engine.synth.appearance import Appearance

    look = Appearance(n_blades=10, hub_lum=0.59, background_lum=0.60, blade_lum=0.36, blade_texture=0.28,
                      blade_shade=0.23)
    cfg = preset("phone", width=640, height=360, fps=60.0, seconds=8.5, profile="runup", max_rev_per_s=1.8,
                 direction=-1, seed=3, quality=21, exposure_s=0.008, scene="round_hub", appearance=look,
                 profile_kw=dict(start_s=4.2, end_s=5.2))
    path = str(tmp_path_factory.mktemp("fan_rest") / "fan_from_rest.mp4")
    render_video(path, cfg)
    return path, cfg


def test_the_annulus_is_chosen_where_the_rotor_turns_and_two_workers_agree(fan_from_rest, monkeypatch):
    """A block in which nothing turns tells nothing of where the rotor is: the annulus is chosen on the first
    block that turns, inside the blade tips (chosen on the still block it reached 167 px, past the tips at 151
    px, into the still wall: at 720p such a ring made half the rows turn 0 deg a frame, and no sample was
    confirmed). The parallel decode hands the blocks over at the probe's rows until then: the same track."""
    from engine.synth.scene import BLADE_TIP_FRAC_H
    from engine.tacho import _polar_parallel
    from engine.tacho.polar import track_polar

    path, cfg = fan_from_rest
    sp = scene_params(cfg)
    one = track_polar(path, readout_s=sp.readout_s, workers=1)
    assert one.radii_px[1] <= BLADE_TIP_FRAC_H * cfg.height, one.radii_px
    truth = sp.profile.rev_per_s(one.t_s)
    top = float(np.abs(truth).max())
    assert one.valid[one.t_s > 5.6].mean() > 0.5
    assert not (one.valid & (np.abs(one.rev_per_s - truth) > 0.02 * np.maximum(np.abs(truth), 0.05 * top))).any()
    calls = []
    real = _polar_parallel.track_segments
    monkeypatch.setattr(_polar_parallel, "track_segments", lambda *a, **k: calls.append(1) or real(*a, **k))
    two = track_polar(path, readout_s=sp.readout_s, workers=2)
    assert calls  # (the workers decoded it)
    assert two.radii_px == one.radii_px
    for name in ("frame", "t_s", "angle_rad", "rev_per_s", "valid"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name), err_msg=name)
