import numpy as np
from scipy import signal

from engine.tacho.ias import (angle_from_speed, ias_differencing, ias_hilbert, lowpass, moving_average, resolve_angles,
                        revolution_mean)

SIXTY = np.pi / 3


def _track(n=300, fps=30.0):
    t = np.arange(n) / fps
    angle = 2 * np.pi * (2.0 * t + 0.4 * t**2)  # run-up 2 -> ~6 rev/s
    return t, angle


def test_resolve_angles_compensates_injected_180_and_60_errors():
    t, angle = _track()
    rng = np.random.default_rng(0)
    hex_theta = (angle + np.radians(rng.normal(0, 0.1, t.size))) % SIXTY
    raw = (angle + np.radians(rng.normal(0, 0.1, t.size))) % (2 * np.pi)
    bad180 = rng.choice(t.size, 25, replace=False)
    bad60 = rng.choice(np.setdiff1d(np.arange(t.size), bad180), 10, replace=False)
    raw[bad180] += np.pi
    raw[bad60] += SIXTY
    # the logo-marked vertex sits on the hexagon, so raw equals hex_theta mod 60
    raw = hex_theta + SIXTY * np.round((raw - hex_theta) / SIXTY)
    res = resolve_angles(t, hex_theta, raw, np.ones(t.size))
    err = np.degrees(res.angle_rad - angle)
    err -= 360 * np.round(np.median(err) / 360)
    assert np.abs(err).max() < 1.0
    assert all("flip180" in res.flags[k] for k in bad180)
    assert all("flip60" in res.flags[k] for k in bad60)


def test_resolve_angles_bridges_a_lost_logo_at_high_speed():
    t, angle = _track()
    angle = angle * 2  # up to ~12 rev/s
    hex_theta = angle % SIXTY
    raw = angle % (2 * np.pi)
    conf = np.ones(t.size)
    conf[200:] = 0.0  # logo smeared away at the fast end
    raw[200:] = np.random.default_rng(1).choice(6, 100) * SIXTY + hex_theta[200:]
    res = resolve_angles(t, hex_theta, raw, conf)
    err = np.degrees(res.angle_rad - angle)
    err -= 360 * np.round(np.median(err) / 360)
    assert np.abs(err).max() < 1e-6
    assert all("logo_lost" in res.flags[k] for k in range(200, 300))


def test_sixty_degrees_per_frame_is_not_frozen():
    t = np.arange(120) / 30.0
    angle = 2 * np.pi * 5.0 * t  # exactly 60 deg / frame: the hexagon looks frozen
    res = resolve_angles(t, angle % SIXTY, angle % (2 * np.pi), np.ones(t.size))
    v = ias_differencing(t, res.angle_rad)
    np.testing.assert_allclose(v, 5.0, atol=1e-9)


def test_differencing_uses_real_timestamps():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.02, 0.045, 200))
    angle = 2 * np.pi * 3.0 * t
    np.testing.assert_allclose(ias_differencing(t, angle), 3.0, atol=1e-9)


def test_hilbert_recovers_speed_from_an_analytic_wobble():
    fs = 30.0
    t = np.arange(600) / fs
    rev = 4.0 + 1.0 * np.sin(2 * np.pi * 0.1 * t)
    phase = 2 * np.pi * np.cumsum(rev) / fs
    x = 500 + 2.0 * np.cos(phase) + 0.3 * t
    y = 300 - 2.0 * np.sin(phase)
    res = ias_hilbert(t, x, y)
    k = slice(60, -60)
    f = lowpass(res.rev_per_s)
    assert res.valid[k].all()
    assert np.sqrt(np.mean((f[k] - rev[k]) ** 2)) < 0.02 * rev.max()
    # no wobble: invalid rather than wrong
    rng = np.random.default_rng(3)
    res0 = ias_hilbert(t, 500 + rng.normal(0, 0.1, t.size), 300 + rng.normal(0, 0.1, t.size))
    assert res0.valid.mean() < 0.1


def _accelerating_wobble(fs=30.0, seconds=8.0):
    t = np.arange(int(seconds * fs)) / fs
    rev = 0.8 + 0.9 * t  # 0.8 -> 8 rev/s: the turns per sample change all the time
    phase = angle_from_speed(t, rev)
    drift = 500 + 0.4 * t  # a slow shift of the centre (e.g. the camera creeping)
    return t, rev, phase, drift


def test_revolution_mean_cancels_the_wobble_while_the_speed_changes():
    t, rev, phase, drift = _accelerating_wobble()
    x = drift + 2.0 * np.cos(phase + 0.3)
    k = slice(60, -60)
    m = revolution_mean(x, phase)
    assert np.abs(m[k] - drift[k]).max() < 0.02
    # a running mean of a fixed number of samples leaks the wobble
    window = np.clip(np.round(30.0 / rev), 9, 51).astype(int) | 1
    assert np.abs(moving_average(x, window)[k] - drift[k]).max() > 5 * np.abs(m[k] - drift[k]).max()
    # direction does not matter: travelled angle counts
    np.testing.assert_allclose(revolution_mean(x, -phase), m)


def test_angle_from_speed_integrates_irregular_samples():
    t = np.cumsum(np.r_[0.0, np.random.default_rng(4).uniform(0.02, 0.05, 300)])
    np.testing.assert_allclose(angle_from_speed(t, 2.0 + 0 * t), 2 * np.pi * 2.0 * (t - t[0]), rtol=1e-12)


def test_hilbert_with_the_rotation_phase_holds_at_slow_changing_speed():
    # 0.5 - 1.5 rev/s at 30 fps: a running mean capped at 51 samples holds
    # less than two turns, and a changing fraction of one
    fs = 30.0
    t = np.arange(240) / fs
    rev = 1.0 + 0.5 * np.sin(2 * np.pi * 0.25 * t)
    phase = angle_from_speed(t, rev)
    rng = np.random.default_rng(5)
    x = 500 + 0.4 * t + 1.5 * np.cos(phase) + rng.normal(0, 0.05, t.size)
    y = 300 - 1.5 * np.sin(phase) + rng.normal(0, 0.05, t.size)
    window = np.clip(np.round(2 * fs / rev), 9, 51).astype(int) | 1
    k = slice(60, -60)
    err = {}
    for name, ph in (("time window", None), ("revolution", phase)):
        res = ias_hilbert(t, x, y, mean_window=window, phase_rad=ph)
        err[name] = np.sqrt(np.mean((lowpass(res.rev_per_s)[k] - rev[k]) ** 2)) / rev.max()
    assert err["revolution"] < 0.01
    assert err["revolution"] < 0.25 * err["time window"]


def test_lowpass_frequency_response():
    b = signal.firwin(51, 0.1)
    w, h = signal.freqz(b, worN=[0.0, 0.02 * np.pi, 0.3 * np.pi])
    g = np.abs(h) ** 2  # filtfilt squares the magnitude
    assert abs(g[0] - 1) < 1e-3 and abs(g[1] - 1) < 0.02 and g[2] < 1e-3
    n = np.arange(600)
    slow = np.sin(2 * np.pi * 0.01 * n)
    fast = np.sin(2 * np.pi * 0.2 * n)
    y = lowpass(slow + fast)
    assert np.abs(y[100:-100] - slow[100:-100]).max() < 0.02


def test_lowpassed_ias_handles_variable_frame_rate():
    from engine.tacho.ias import ias_lowpassed

    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.8, 1.2, 400) / 30.0)
    t = np.delete(t, rng.choice(400, 12, replace=False))  # dropped frames
    rev = 5.0 + 0.5 * np.sin(2 * np.pi * 0.2 * t)
    angle = 2 * np.pi * (5.0 * t - 0.5 / (2 * np.pi * 0.2) * np.cos(2 * np.pi * 0.2 * t))
    v = ias_lowpassed(t, angle)
    k = slice(40, -40)
    assert np.abs(v[k] - rev[k]).max() < 0.005 * rev.max()
