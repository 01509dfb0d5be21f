"""Non-GA comparison baseline (engine.tacho.baseline) on small clean renders."""

import numpy as np
import pytest

from engine.synth import video as synth
from engine.tacho.baseline import correlate_shift, track_baseline, unwrap_predicted
from engine.errors import InputError
from engine.synth.scene import R_INNER_1080

# 640x480: at 320x240 the logos are ~3 px tall and the radial-mean profile
# cannot tell "8.8" from "JD" (180 deg confusions); see engine/tacho/baseline.py.
W, H = 640, 480


def _render(tmp_path, name, **kw):
    path = str(tmp_path / f"{name}.mp4")
    cfg = synth.preset("clean", **{"width": W, "height": H, "fps": 30.0, "seconds": 2.0, "seed": 3, **kw})
    return path, synth.render_video(path, cfg)


def _run(path, truth):
    r = R_INNER_1080 * H / 1080.0
    return track_baseline(path, truth.inner_x[0], truth.inner_y[0], 0.3 * r, 0.9 * r)


def test_shift_sign_and_subbin():
    n = 720
    phi = 2 * np.pi * np.arange(n) / n
    ref = np.exp(np.cos(phi - 1.0) * 3) + 0.5 * np.cos(3 * phi)
    ref -= ref.mean()
    d = 37.3  # bins counter-clockwise
    turned = np.exp(np.cos(phi - 1.0 - 2 * np.pi * d / n) * 3) + 0.5 * np.cos(3 * (phi - 2 * np.pi * d / n))
    turned -= turned.mean()
    s, peak = correlate_shift(turned, np.fft.rfft(ref), float(np.linalg.norm(ref)))
    assert s == pytest.approx(d, abs=0.05)
    assert 0.99 < peak <= 1.0 + 1e-9


def test_unwrap_follows_fast_rotation():
    t = np.arange(40) / 30.0
    true = 2 * np.pi * (4.5 * t + 2.0 * t**2)  # 162 deg/frame at the start, speeding up
    wrapped = (true + np.pi) % (2 * np.pi) - np.pi
    out = unwrap_predicted(t, wrapped)
    np.testing.assert_allclose(out - out[0], true - true[0], atol=1e-9)


def test_unwrap_survives_one_wrong_peak():
    t = np.arange(30) / 30.0
    true = 2 * np.pi * 5.0 * t  # 60 deg/frame
    meas = true.copy()
    meas[7] += np.pi  # one "8.8"/"JD" confusion
    wrapped = (meas + np.pi) % (2 * np.pi) - np.pi
    err = unwrap_predicted(t, wrapped) - true
    assert abs(abs(err[7]) - np.pi) < 1e-9
    np.testing.assert_allclose(np.delete(err, 7), 0.0, atol=1e-9)


@pytest.mark.parametrize("profile,speed,direction", [("steady", 4.0, 1), ("constant", 5.0, -1)])
def test_recovers_speed_on_clean_render(tmp_path, profile, speed, direction):
    path, truth = _render(tmp_path, profile, profile=profile, max_rev_per_s=speed, direction=direction)
    res = _run(path, truth)
    assert res.t_s.shape == res.angle_rad.shape == res.rev_per_s.shape == truth.t_s.shape
    assert res.angle_rad[0] == 0.0
    rel = truth.angle_rad - truth.angle_rad[0]
    assert np.abs(np.degrees(res.angle_rad - rel)).max() < 2.0
    mid = (res.t_s > 0.5) & (res.t_s < 1.5)
    true_speed = np.interp(res.t_s, truth.t_s, truth.rev_per_s)
    err = np.abs(res.rev_per_s[mid] - true_speed[mid]) / np.abs(truth.rev_per_s).max()
    assert err.max() < 0.03
    assert np.sign(np.median(res.rev_per_s)) == direction


def test_bad_input(tmp_path):
    path, truth = _render(tmp_path, "c", profile="constant", max_rev_per_s=1.0, seconds=0.2)
    with pytest.raises(InputError):
        track_baseline(path, truth.inner_x[0], truth.inner_y[0], 5.0, 2.0)
    with pytest.raises(InputError):
        track_baseline(path, -5.0, 10.0, 2.0, 5.0)
