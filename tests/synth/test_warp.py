"""The second renderer (``engine.synth.warp``): its truth against direct computation."""

import cv2
import numpy as np

from engine.synth import warp


def test_the_motion_angle_is_the_integral_of_its_speed():
    m = warp.make_motion("ripple", 5.0, 3.0, direction=-1, seed=3)
    t = np.linspace(0.0, 3.0, 2001)
    fine = np.linspace(0.0, 3.0, 300001)
    v = m.speed(fine)
    turns = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(fine))])
    assert np.allclose(m.angle_rad(t), 2 * np.pi * np.interp(t, fine, turns), atol=1e-6)
    assert (m.speed(t) < 0).all()  # (clockwise as seen: negative)


def test_the_angular_blur_is_a_box_filter_along_the_angle():
    tex = warp.noise_texture(60, symmetry=1, seed=2, n_angles=512)
    blur = warp._AngularBlur(tex)
    direct = np.mean([np.roll(tex, s, axis=1) for s in range(-4, 5)], axis=0)
    assert np.abs(blur(9.0) - direct).max() < 1e-3
    half = 0.25 * np.roll(tex, 1, axis=1) + 0.5 * tex + 0.25 * np.roll(tex, -1, axis=1)
    assert np.abs(blur(2.0) - half).max() < 1e-3
    assert blur(0.1) is tex


def test_a_frame_shows_the_texture_turned_by_the_motion_angle(tmp_path):
    # no blur, no readout, no noise, a near-lossless encode: frame k's disc, unwrapped, is the texture
    # rolled by the motion's angle at the frame's timestamp (counter-clockwise positive)
    n_ang, radius, center = 1024, 80.0, (160.0, 120.0)
    tex = warp.noise_texture(radius, symmetry=1, seed=5, n_angles=n_ang)
    bg = np.full((240, 320), 100.0, np.float32)
    motion = warp.make_motion("constant", 2.0, 1.0, direction=1, seed=0)
    cam = warp.Camera(fps=10.0, seconds=1.0, exposure_s=0.0, crf=1, bframes=False)
    path = str(tmp_path / "w.mp4")
    truth = warp.render_warped(path, bg, tex, center, radius, motion, cam)
    cap = cv2.VideoCapture(path)
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32))
    assert len(frames) == 10
    rows = slice(30, 70)  # (radii 30-70 px: away from the centre and the disc's edge)
    for k in (3, 7):
        seen = warp.unwrap_disc(frames[k], center, radius, n_angles=n_ang)[rows]
        want_shift = motion.angle_rad(truth["t_s"][k]) * n_ang / (2 * np.pi)
        # the roll of the texture that best matches what is seen (circular cross-correlation)
        a = seen - seen.mean(axis=1, keepdims=True)
        b = tex[rows] - tex[rows].mean(axis=1, keepdims=True)
        xc = np.fft.irfft((np.fft.rfft(a, axis=1) * np.conj(np.fft.rfft(b, axis=1))).sum(axis=0), n_ang)
        shift = int(np.argmax(xc))
        d = (shift - want_shift + n_ang / 2) % n_ang - n_ang / 2
        assert abs(d) <= 1.0, (k, shift, want_shift)


def test_flicker_through_a_rolling_shutter_is_a_band_on_each_rows_exposure(tmp_path):
    # a grey scene under 30 % light modulation at 100 Hz, 20 ms readout, 2 ms exposure: each row is the
    # light's mean over its own exposure, 1 + 0.3 sinc(100 * 0.002) sin(2 pi 100 (t + 0.02 y / h) + phase);
    # fitted row by row, the frames' bands have that amplitude and roll by that phase a frame
    h, w = 240, 320
    bg = np.full((h, w), 120.0, np.float32)
    tex = np.full((40, 256), 120.0, np.float32)  # (a flat disc: nothing but the light changes)
    motion = warp.make_motion("constant", 1.0, 0.5, seed=0)
    f_hz, readout, exposure = 100.0, 0.02, 0.002
    cam = warp.Camera(fps=30.0, seconds=0.5, readout_s=readout, exposure_s=exposure, flicker=0.3, flicker_hz=f_hz,
                      crf=10, bframes=False)
    path = str(tmp_path / "f.mp4")
    truth = warp.render_warped(path, bg, tex, (160.0, 120.0), 40.0, motion, cam)
    cap = cv2.VideoCapture(path)
    y = np.arange(h)
    fits = []
    for t in truth["t_s"]:
        ok, img = cap.read()
        assert ok
        rel = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).mean(axis=1) / 120.0 - 1.0
        arg = 2 * np.pi * f_hz * (t + readout * y / h)
        a = np.stack([np.sin(arg), np.cos(arg), np.ones(h)], axis=1)  # (and the encoder's level, about 120)
        (s, c, o), *_ = np.linalg.lstsq(a, rel, rcond=None)
        fits.append((np.hypot(s, c), np.arctan2(c, s)))
        # (a sinusoid over the rows, nothing else: to the encoder's rounding, a level or two of 120)
        assert float(np.sqrt(np.mean((rel - a @ [s, c, o]) ** 2))) < 0.01
    amp = np.array([f[0] for f in fits])
    assert np.allclose(amp, 0.3 * np.sinc(f_hz * exposure), rtol=0.05)
    phase = np.unwrap([f[1] for f in fits])
    assert np.ptp(phase) < 0.05  # (the light's own phase: the same in every frame, the roll is the timestamps')
