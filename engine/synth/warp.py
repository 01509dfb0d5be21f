"""Rotors warped from a picture: a second renderer, independent of :mod:`engine.synth.scene`.

The scene renderer draws its rotors (hex heads, blades, hubs) from signed
distances, sub-samples its motion blur and hands I420 frames to its own
writer. A tracker tuned on its videos can learn their look. This module makes
rotating footage another way, from any picture: a real photograph's disc (a
frame of a real clip), or a seeded procedural texture. It shares no code with the scene renderer.

* The disc of radius ``radius_px`` about ``center`` is unwrapped once into a
  polar texture (radius x angle, 1 px x 1/``n_angles`` turn, colour).
* Each frame row ``y`` is exposed at ``t_k + readout_s * y / height`` (the same
  convention as the scene renderer and the tracker: ``t_k`` is the frame's
  timestamp, the exposure centre of row 0). The row's rotor angle is
  the motion's angle then.
* Motion blur is exact for a rotation: the texture is box-filtered along the
  angle by the angle turned during the exposure (``|omega| * exposure_s``), by
  a periodic running integral.
* The rotor may be seen obliquely (``tilt_deg``: its disc an ellipse, its angles foreshortened).
* The picture outside the disc stays still. There are options for sensor noise, lighting flicker
  (a gain at ``flicker_hz`` on each row's exposure: with a rolling shutter, bands that roll
  through the frame, as mains lighting gives), a hand-held shake (a smooth random translation of the whole
  frame) and a scale to the output size.
* Frames are encoded as BGR and converted by the encoder's library: by PyAV
  (libx264, its default preset, B-frames allowed, optional timestamp jitter)
  or by OpenCV's own ``mp4v`` writer.

The angle convention is the tracker's: counter-clockwise as seen is positive.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import cv2
import numpy as np

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class Motion:
    """A rotor's angle over time, from a speed sampled on a fine grid.

    ``t_s`` (n,) ascending, s; ``rev_per_s`` (n,) signed (counter-clockwise
    positive). The angle is its running integral (trapezoids), 0 at ``t_s[0]``.
    """

    t_s: np.ndarray
    rev_per_s: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.t_s, np.float64)
        v = np.asarray(self.rev_per_s, np.float64)
        turns = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "rev_per_s", v)
        object.__setattr__(self, "_turns", turns)

    def speed(self, t_s) -> np.ndarray:
        """Speed at ``t_s``, rev/s (linear between grid samples)."""
        return np.interp(t_s, self.t_s, self.rev_per_s)

    def angle_rad(self, t_s) -> np.ndarray:
        """Angle at ``t_s``, rad: exact integral of the linearly interpolated speed."""
        t = np.asarray(t_s, np.float64)
        i = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, self.t_s.size - 2)
        dt = t - self.t_s[i]
        v0 = self.rev_per_s[i]
        slope = (self.rev_per_s[i + 1] - v0) / (self.t_s[i + 1] - self.t_s[i])
        return TWO_PI * (self._turns[i] + v0 * dt + 0.5 * slope * dt * dt)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


MOTIONS = ("constant", "ripple", "runup", "rundown", "stopstart")


def make_motion(kind: str, top_rev_per_s: float, seconds: float, direction: int = 1, seed: int = 0,
                step_s: float = 1e-3) -> Motion:
    """A seeded speed profile of ``kind`` (:data:`MOTIONS`), peak ``top_rev_per_s``, ``seconds`` long.

    ``constant``: the top speed with a 0.5 % drift; ``ripple``: the top speed with a
    3-8 % sinusoidal fluctuation at 0.5-2 Hz (an uneven load); ``runup``: from
    rest along a smoothstep to the top in 40-80 % of the time, then held; ``rundown``: the
    top down to 0-20 % of it along an exponential; ``stopstart``: down to rest and up again along
    smoothsteps of 20-30 % of the time each, with a rest of 15-25 % between.
    """
    rng = np.random.default_rng([seed, 9090])
    t = np.arange(0.0, seconds + 2 * step_s, step_s)
    u = t / seconds
    top = float(top_rev_per_s)
    if kind == "constant":
        v = top * (1.0 + 0.005 * (u - 0.5) * rng.choice([-1.0, 1.0]))
    elif kind == "ripple":
        a, f, ph = rng.uniform(0.03, 0.08), rng.uniform(0.5, 2.0), rng.uniform(0, TWO_PI)
        v = top * (1.0 - a + a * np.sin(TWO_PI * f * t + ph))
    elif kind == "runup":
        v = top * _smoothstep(u / rng.uniform(0.4, 0.8))
    elif kind == "rundown":
        floor, tau = rng.uniform(0.0, 0.2), rng.uniform(0.25, 0.6)
        v = top * (floor + (1.0 - floor) * np.exp(-u / tau))
    elif kind == "stopstart":
        # down along a smoothstep to rest, a rest, and up again: ramps of 20-30 % of the time each
        r1, r2 = rng.uniform(0.2, 0.3, 2)
        a = rng.uniform(0.35, 0.45)
        b = min(a + rng.uniform(0.15, 0.25), 1.0 - r2)
        down = _smoothstep((a - u) / r1)
        up = _smoothstep((u - b) / r2)
        v = top * np.where(u < b, down, up)
    else:
        raise ValueError(f"unknown motion {kind!r}; expected one of {', '.join(MOTIONS)}")
    return Motion(t, float(np.sign(direction) or 1.0) * v)


def unwrap_disc(image: np.ndarray, center: tuple[float, float], radius_px: float,
                n_angles: int = 4096) -> np.ndarray:
    """The disc of ``image`` about ``center`` (x, y px) as a polar texture, shape
    ``(ceil(radius_px) + 2, n_angles[, channels])``: row = radius (px), column = angle
    ``j / n_angles`` of a turn, counter-clockwise as seen from +x."""
    n_r = int(np.ceil(radius_px)) + 2
    r = np.arange(n_r, dtype=np.float64)[:, None]
    a = TWO_PI * np.arange(n_angles, dtype=np.float64)[None, :] / n_angles
    mx = (center[0] + r * np.cos(a)).astype(np.float32)
    my = (center[1] - r * np.sin(a)).astype(np.float32)
    return cv2.remap(image.astype(np.float32), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def noise_texture(radius_px: float, symmetry: int = 1, seed: int = 0, n_angles: int = 4096,
                  blades: bool = True, mark: bool = False) -> np.ndarray:
    """A seeded procedural polar texture (grey, 0-255 float32, shape as :func:`unwrap_disc`):
    smooth noise, with ``symmetry``-fold blades of random sweep and width where ``blades``, made
    exactly ``symmetry``-fold, plus, with ``mark``, one bright spot that breaks the symmetry."""
    rng = np.random.default_rng([seed, 7171])
    n_r = int(np.ceil(radius_px)) + 2
    coarse = rng.normal(size=(max(4, n_r // 12), 128)).astype(np.float32)
    # periodic in angle: wrap-pad, resize, cut
    pad = np.concatenate([coarse[:, -4:], coarse, coarse[:, :4]], axis=1)
    big = cv2.resize(pad, (n_angles * pad.shape[1] // 128, n_r), interpolation=cv2.INTER_CUBIC)
    off = n_angles * 4 // 128
    tex = big[:, off:off + n_angles]
    tex = 40.0 * tex / (np.std(tex) + 1e-9)
    n = max(1, int(symmetry))
    if n > 1:  # exactly n-fold: the mean of the n turned copies
        tex = np.mean([np.roll(tex, k * n_angles // n, axis=1) for k in range(n)], axis=0) * np.sqrt(n)
    r = np.arange(n_r, dtype=np.float64)[:, None] / max(radius_px, 1.0)
    a = TWO_PI * np.arange(n_angles)[None, :] / n_angles
    base = rng.uniform(70, 180)
    img = base + tex
    if blades:
        sweep = rng.uniform(-1.2, 1.2)  # rad of lean from hub to tip
        width = rng.uniform(0.25, 0.6)  # of the pitch
        contrast = rng.uniform(40, 90) * rng.choice([-1.0, 1.0])
        hub = rng.uniform(0.15, 0.35)
        phase = np.mod(n * (a - sweep * r) / TWO_PI, 1.0)
        edge = np.clip((width / 2 - np.abs(phase - 0.5)) * 40.0, 0.0, 1.0) * (r > hub)
        img = img + contrast * edge
    if mark:
        a0, r0 = rng.uniform(0, TWO_PI), rng.uniform(0.35, 0.8)
        x, y = r * np.cos(a), r * np.sin(a)
        d2 = (x - r0 * np.cos(a0)) ** 2 + (y - r0 * np.sin(a0)) ** 2
        img = img + 120.0 * np.exp(-d2 / (2 * 0.05**2))
    return np.clip(img, 0, 255).astype(np.float32)


class _AngularBlur:
    """A polar texture box-filtered along its angle axis (periodic) over any width in columns
    (fractional): differences of its running integral, computed once."""

    def __init__(self, tex: np.ndarray):
        self.tex = tex
        self.n = n = tex.shape[1]
        ext = np.concatenate([tex, tex, tex], axis=1).astype(np.float64)
        self.c = np.concatenate([np.zeros_like(ext[:, :1]), np.cumsum(ext, axis=1)], axis=1)

    def _integral(self, offset: float) -> np.ndarray:
        """The running integral at column ``j + 0.5 + offset`` (the column's centre moved by ``offset``),
        for every column ``j`` of the middle copy: linear within a column."""
        p = self.n + 0.5 + offset
        i = int(np.floor(p))
        f = p - i
        lo, hi = self.c[:, i:i + self.n], self.c[:, i + 1:i + 1 + self.n]
        return lo + (hi - lo) * f

    def __call__(self, width_bins: float) -> np.ndarray:
        if width_bins < 0.25:
            return self.tex
        w = min(float(width_bins), float(self.n))
        return ((self._integral(w / 2) - self._integral(-w / 2)) / w).astype(np.float32)


@dataclass(frozen=True)
class Camera:
    """How the frames are taken and written (see :func:`render_warped`)."""

    fps: float = 30.0
    seconds: float = 5.0
    readout_s: float = 0.0
    exposure_s: float = 0.004
    noise_sigma: float = 0.0  # 8-bit units
    flicker: float = 0.0  # relative amplitude of the light's modulation at flicker_hz
    flicker_hz: float = 100.0  # (twice the mains frequency)
    shake_px: float = 0.0  # rms of a smooth hand-held translation, source px
    scale: float = 1.0  # output size / source size
    codec: str = "h264"  # "h264" (PyAV libx264) or "mp4v" (OpenCV's writer)
    crf: int = 23
    bframes: bool = True
    jitter_s: float = 0.0  # uniform timestamp jitter, +- s (h264 only)
    tilt_deg: float = 0.0  # the rotor's plane tilted off the image plane (seen as an ellipse)
    tilt_axis_deg: float = 0.0  # about this axis (from the image's x axis)
    seed: int = 0


def render_warped(path: str, background: np.ndarray, texture: np.ndarray, center: tuple[float, float],
                  radius_px: float, motion: Motion, camera: Camera) -> dict:
    """Write a video of ``texture`` (a polar texture: :func:`unwrap_disc`, :func:`noise_texture`)
    turning by ``motion`` about ``center`` (source px) over ``background`` (the still picture,
    H x W[ x 3], 0-255), taken by ``camera``.

    Returns the truth: ``t_s`` (n_frames,) the frames' timestamps, s; ``center`` (the
    rotation centre in output px, before shake); ``size`` (width, height).
    """
    cam = camera
    rng = np.random.default_rng([cam.seed, 5151])
    bg = background.astype(np.float32)
    if bg.ndim == 2:
        bg = bg[:, :, None]
    tex = texture if texture.ndim == 3 else texture[:, :, None]
    if tex.shape[2] != bg.shape[2]:
        tex = np.repeat(tex[:, :, :1], bg.shape[2], axis=2) if tex.shape[2] == 1 else tex[:, :, :1]
    h, w = bg.shape[:2]
    n_ang = tex.shape[1]
    cx, cy = float(center[0]), float(center[1])
    # the disc's box, and each of its px's radius and angle (counter-clockwise positive, y down)
    x0, x1 = max(0, int(np.floor(cx - radius_px - 2))), min(w, int(np.ceil(cx + radius_px + 3)))
    y0, y1 = max(0, int(np.floor(cy - radius_px - 2))), min(h, int(np.ceil(cy + radius_px + 3)))
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    dx, dy = xx - cx, yy - cy
    if cam.tilt_deg:
        # seen obliquely (orthographic): the rotor's plane is foreshortened by cos(tilt) across the tilt
        # axis (at tilt_axis_deg from the image's x axis); back into the plane, px by px
        psi, k = np.radians(cam.tilt_axis_deg), 1.0 / np.cos(np.radians(cam.tilt_deg))
        along = dx * np.cos(psi) + dy * np.sin(psi)
        across = (-dx * np.sin(psi) + dy * np.cos(psi)) * k
        dx, dy = along * np.cos(psi) - across * np.sin(psi), along * np.sin(psi) + across * np.cos(psi)
    rad = np.hypot(dx, dy)
    phi = np.arctan2(-dy, dx)
    alpha = np.clip(radius_px - rad + 0.5, 0.0, 1.0).astype(np.float32)[:, :, None]
    map_r = rad.astype(np.float32)
    phi_bins = phi * n_ang / TWO_PI
    out_w, out_h = int(round(w * cam.scale / 2)) * 2, int(round(h * cam.scale / 2)) * 2
    n = int(round(cam.seconds * cam.fps))
    t_k = np.arange(n) / cam.fps
    if cam.jitter_s > 0:
        # (at most 0.4 of a period: the frames stay in order)
        t_k = t_k + rng.uniform(-1.0, 1.0, n) * min(cam.jitter_s, 0.4 / cam.fps)
        t_k[0] = 0.0
    # a smooth shake: low-passed white noise, scaled to its rms
    if cam.shake_px > 0:
        walk = rng.normal(size=(n + 20, 2))
        k = np.hanning(9)
        walk = np.stack([np.convolve(walk[:, i], k / k.sum(), mode="same") for i in range(2)], axis=1)[10:10 + n]
        shake = cam.shake_px * walk / (walk.std(axis=0) + 1e-12)
    else:
        shake = np.zeros((n, 2))
    flick_ph = rng.uniform(0, TWO_PI)
    blur = _AngularBlur(tex)
    writer = _Writer(path, out_w, out_h, cam)
    try:
        for k in range(n):
            row_t = t_k[k] + cam.readout_s * np.arange(y0, y1) / h
            theta = motion.angle_rad(row_t)  # per row of the box
            omega = TWO_PI * abs(float(motion.speed(t_k[k] + cam.readout_s * cy / h)))
            blurred = blur(omega * cam.exposure_s * n_ang / TWO_PI)
            map_a = np.mod(phi_bins - (theta * n_ang / TWO_PI)[:, None], n_ang).astype(np.float32)
            rotor = cv2.remap(blurred, map_a, map_r, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            if rotor.ndim == 2:
                rotor = rotor[:, :, None]
            frame = bg.copy()
            box = frame[y0:y1, x0:x1]
            frame[y0:y1, x0:x1] = box * (1.0 - alpha) + rotor * alpha
            if cam.shake_px > 0:
                m = np.float32([[1, 0, shake[k, 0]], [0, 1, shake[k, 1]]])
                frame = cv2.warpAffine(frame, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
                if frame.ndim == 2:
                    frame = frame[:, :, None]
            if cam.flicker > 0:
                # each row sees the light's mean over its own exposure (centred on its readout time):
                # the modulation times sinc(f * exposure), and bands where the rows are read at different times
                row_c = t_k[k] + cam.readout_s * np.arange(h) / h
                gain = 1.0 + cam.flicker * np.sinc(cam.flicker_hz * cam.exposure_s) * np.sin(
                    TWO_PI * cam.flicker_hz * row_c + flick_ph)
                frame = frame * gain.astype(np.float32)[:, None, None]
            if (out_w, out_h) != (w, h):
                frame = cv2.resize(frame, (out_w, out_h), interpolation=cv2.INTER_AREA if cam.scale < 1
                                   else cv2.INTER_LINEAR)
                if frame.ndim == 2:
                    frame = frame[:, :, None]
            if cam.noise_sigma > 0:
                frame = frame + rng.normal(0.0, cam.noise_sigma, frame.shape).astype(np.float32)
            img = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
            if img.shape[2] == 1:
                img = np.repeat(img, 3, axis=2)
            writer.write(img, float(t_k[k]))
    finally:
        writer.close()
    s = out_w / w
    return dict(t_s=t_k, center=((cx + 0.5) * s - 0.5, (cy + 0.5) * s - 0.5), size=(out_w, out_h))


class _Writer:
    """BGR frames to a file: PyAV's libx264 (the library converts to yuv420p; real timestamps) or
    OpenCV's ``mp4v`` writer (its own conversion; a constant rate)."""

    def __init__(self, path: str, width: int, height: int, cam: Camera):
        self.cv = None
        self.container = None
        if cam.codec == "mp4v":
            self.cv = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), cam.fps, (width, height))
            if not self.cv.isOpened():
                raise RuntimeError(f"OpenCV cannot write {path}")
            return
        if cam.codec != "h264":
            raise ValueError(f"unknown codec {cam.codec!r}; expected h264 or mp4v")
        import av

        self.tb = Fraction(1, 90000)
        self.container = av.open(path, mode="w")
        st = self.container.add_stream("libx264", rate=Fraction(cam.fps).limit_denominator(1001))
        st.width, st.height, st.pix_fmt = width, height, "yuv420p"
        st.time_base = self.tb
        st.codec_context.time_base = self.tb
        opts = {"crf": str(int(cam.crf))}
        if not cam.bframes:
            opts["x264-params"] = "bframes=0"
        st.options = opts
        self.stream = st

    def write(self, bgr: np.ndarray, t_s: float) -> None:
        if self.cv is not None:
            self.cv.write(bgr)
            return
        import av

        f = av.VideoFrame.from_ndarray(bgr, format="bgr24")
        f.pts = int(round(t_s / self.tb))
        f.time_base = self.tb
        for p in self.stream.encode(f):
            self.container.mux(p)

    def close(self) -> None:
        if self.cv is not None:
            self.cv.release()
            self.cv = None
        if self.container is not None:
            for p in self.stream.encode():
                self.container.mux(p)
            self.container.close()
            self.container = None
