"""Video speed source end to end: a rendered video's IAS drives the order spectrum.

The accelerometer is synthesised from the video's *true* shaft angle (orders
1, 2.5 and 7.3 locked to it); the order spectrum is computed from the speed
the tracker measured on the video. The peaks must land within one resolution
bin of the true orders.
"""

import numpy as np

from engine.tacho.models import TrackParams
from engine.orders.models import OrderParams
from engine.orders.analysis import order_spectrum
from engine.orders.speed import shaft_from_track_result
from engine.tacho.pipeline import track_video
from engine.synth.video import scene_params


def test_tracked_ias_recovers_the_orders(tmp_path):
    from engine.synth.video import preset, read_truth, render_video

    path = str(tmp_path / "steady.mp4")
    cfg = preset("phone", width=1280, height=720, seconds=6.0, profile="steady", max_rev_per_s=8.0, seed=21)
    render_video(path, cfg)
    truth = read_truth(path + ".truth.csv")
    res = track_video(path, TrackParams(readout_s=0.6 / cfg.fps), workers=1)
    prof = scene_params(cfg).profile  # the exact profile the video was rendered with
    # the renderer's truth CSV and the profile agree (independent check of the reconstruction)
    np.testing.assert_allclose(prof.angle_rad(truth.t_s), truth.angle_rad, atol=1e-6)
    fs = 5000.0
    t = np.arange(int(cfg.seconds * fs)) / fs
    theta = prof.angle_rad(t)
    amps = {1.0: 1.0, 2.5: 0.5, 7.3: 0.3}
    x = sum(a * np.sin(o * theta) for o, a in amps.items())
    x = x + 0.01 * np.random.default_rng(0).standard_normal(t.size)
    shaft = shaft_from_track_result(res)
    spec = order_spectrum(x, fs, shaft, OrderParams(max_order=10.0, resolution=0.1))
    orders = np.asarray(spec.orders)
    amp = np.asarray(spec.amplitude)
    for o, a in amps.items():
        near = np.abs(orders - o) <= 3 * spec.resolution_orders
        k = np.flatnonzero(near)[np.argmax(amp[near])]
        assert abs(orders[k] - o) <= spec.resolution_orders, (o, orders[k], spec.resolution_orders)
        assert amp[k] > 0.5 * a / np.sqrt(2)


def test_runup_from_near_standstill_is_analysed():
    """The filters' angle margin must not be converted with the near-zero start speed."""
    from engine.orders.speed import shaft_from_speed

    t_v = np.arange(0, 4.0, 1 / 30)
    rev = 8.0 * np.sin(0.5 * np.pi * t_v / 4.0) ** 2 + 1e-3  # 0 -> 8 rev/s
    shaft = shaft_from_speed(t_v, rev)
    fs = 5000.0
    t = np.arange(int(3.9 * fs)) / fs
    x = np.sin(2 * np.pi * shaft.angle_rev(t))
    spec = order_spectrum(x, fs, shaft, OrderParams(max_order=5.0, resolution=0.2))
    orders, amp = np.asarray(spec.orders), np.asarray(spec.amplitude)
    assert abs(orders[np.argmax(amp)] - 1.0) <= spec.resolution_orders
    assert spec.revolutions > 8
