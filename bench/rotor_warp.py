"""Polar tracking on rotors NOT drawn by the project's scene renderer: pictures warped into rotation.

``python bench/rotor_warp.py [--draws 20] [--seed-base 1000] [--real DIR] [--no-readout] [--workers 1] [--flicker A]``

The rotor family (``bench/rotor_family.py``) comes from the scene renderer
the tracker was developed on. This one comes from :mod:`engine.synth.warp`, a
renderer that shares no code with it. It turns a disc cut from a picture, with exact motion blur and
rolling shutter, over the still picture, through other encoders. Each seeded draw picks:

* a texture. ``fan``: the real ceiling fan's frame, its 3 blades and hub
  (``fanreal.mp4`` in ``--real``, default ``../shared/real-videos``).
  ``stepper``: a disc of the real stepper-motor clip's frame, any texture, 1-fold.
  ``noise``: a seeded procedural texture, 1-9-fold blades, with or without a mark
  that breaks the symmetry. Without the real clips every draw is ``noise``, over a
  blurred-noise background;
* a motion (constant, ripple, run-up, run-down, stop-start), below or above the
  blade-pass aliasing limit, either direction;
* a camera: 30 or 60 fps, readout 0-30 ms, exposure 0.5-10 ms, sensor noise,
  100 Hz flicker, a little shake, a scale, in half the draws a tilt of 5-30 deg off
  square, libx264 (crf 18-32, B-frames, timestamp jitter) or OpenCV's mp4v.

``--flicker A``: every draw under mains lighting modulated by ``A`` (0.3: 30 %) at 100 Hz, with
a readout of 10-30 ms and an exposure of 0.5-4 ms (drawn apart from the rest, so the draw is otherwise
the same): the bands a rolling shutter rolls through the frames.

The scores are rotor_family's (:func:`rotor_family.score`): verdict, valid
fraction, IAS RMS, **lies** (valid samples more than 2 % off), and for an
ambiguous result whether the true speed is listed. The goal is zero lies.

Tune on seeds 0-99, report on seeds 1000+.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time

import cv2
import numpy as np

from engine.synth import warp
from engine.tacho.models import TrackParams
from engine.tacho.pipeline import track_video
from rotor_family import outcome, score, summary

REAL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "real-videos")
SECONDS = 5.0
# (source, its frame, the disc: centre x, y and radius, px, and the rotor's symmetry)
FAN = ("fanreal.mp4", 0, (658.5, 404.5, 258.0), 3)
STEPPER = ("ps70_stepper_rotate.mp4", 30, (540.0, 820.0, 300.0), 1)


def _frame(path: str, index: int) -> np.ndarray | None:
    cap = cv2.VideoCapture(path)
    cap.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, img = cap.read()
    cap.release()
    return img if ok else None


def _noise_background(rng, h: int = 720, w: int = 1280) -> np.ndarray:
    g = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), float(rng.uniform(2, 8)))
    g = g / (g.std() + 1e-9) * float(rng.uniform(10, 40)) + float(rng.uniform(60, 190))
    ramp = np.linspace(-1, 1, w, dtype=np.float32)[None, :] * float(rng.uniform(-30, 30))
    return np.clip(g + ramp, 0, 255)


def draw(seed: int, real_dir: str | None):
    """The seeded draw: (background, texture, centre, radius, symmetry, kind), motion and camera."""
    rng = np.random.default_rng([seed, 3131])
    kinds = ["noise", "noise", "fan", "stepper"] if real_dir else ["noise"]
    kind = str(rng.choice(kinds))
    mark = False
    if kind in ("fan", "stepper"):
        name, index, (cx, cy, radius), n = FAN if kind == "fan" else STEPPER
        bg = _frame(os.path.join(real_dir, name), index).astype(np.float32)
        # (a little off the source's centre for the stepper: another disc each draw)
        if kind == "stepper":
            cx, cy = cx + rng.uniform(-80, 80), cy + rng.uniform(-150, 150)
            radius = float(rng.uniform(180, 320))
        tex = warp.unwrap_disc(bg, (cx, cy), radius)
    else:
        n = int(rng.integers(1, 10))
        mark = bool(rng.random() < 0.4)
        radius = float(rng.uniform(120, 330))
        bg = _noise_background(rng)
        cx, cy = 640 + rng.uniform(-200, 200), 360 + rng.uniform(-20, 20)
        radius = min(radius, cy - 5, 715 - cy)
        tex = warp.noise_texture(radius, symmetry=n, seed=seed, blades=n > 1 or rng.random() < 0.5, mark=mark)
    fps = float(rng.choice([30.0, 30.0, 60.0]))
    # (the blade-pass limit of the blades: a mark breaks the symmetry only where it is seen)
    limit = fps / (2.0 * n)
    top = float(np.clip(limit * rng.uniform(0.3, 0.9) if rng.random() < 0.5 else limit * rng.uniform(1.2, 4.0),
                        0.5, 14.0))
    motion_kind = warp.MOTIONS[seed % len(warp.MOTIONS)]
    motion = warp.make_motion(motion_kind, top, SECONDS, direction=int(rng.choice([1, -1])), seed=seed)
    h = bg.shape[0]
    codec = str(rng.choice(["h264", "h264", "mp4v"]))
    cam = warp.Camera(
        fps=fps, seconds=SECONDS, readout_s=float(rng.uniform(0.0, min(0.03, 0.9 / fps))),
        exposure_s=float(rng.uniform(0.0005, min(0.010, 0.9 / fps))), noise_sigma=float(rng.uniform(0, 4)),
        flicker=float(rng.choice([0.0, rng.uniform(0.0, 0.04)])), shake_px=float(rng.choice([0.0, 0.0, rng.uniform(0, 1.0)])),
        scale=float(rng.choice([1.0, 1.0, 1080.0 / h if h < 1080 else 0.5])), codec=codec,
        crf=int(rng.integers(18, 33)), bframes=bool(rng.random() < 0.5),
        jitter_s=float(rng.choice([0.0, 0.002])) if codec == "h264" else 0.0,
        # (half the draws square on, half 5-30 deg off, as a phone is held)
        tilt_deg=float(rng.uniform(5.0, 30.0)) if rng.random() < 0.5 else 0.0, tilt_axis_deg=float(rng.uniform(0, 180)),
        seed=seed)
    return dict(bg=bg, tex=tex, center=(cx, cy), radius=radius, symmetry=n, kind=kind, mark=mark,
                motion=motion, motion_kind=motion_kind, camera=cam, top=top, above=top > limit)


def banded(seed: int, cam: warp.Camera, amplitude: float) -> warp.Camera:
    """``cam`` under 100 Hz flicker of ``amplitude``, with a readout and an exposure that show its bands."""
    rng = np.random.default_rng([seed, 77])
    return dataclasses.replace(cam, flicker=float(amplitude), flicker_hz=100.0,
                               readout_s=float(rng.uniform(0.01, min(0.03, 0.9 / cam.fps))),
                               exposure_s=float(rng.uniform(0.0005, 0.004)))


def run_draw(seed: int, out_dir: str, real_dir: str | None, readout: bool = True, workers: int = 1,
             flicker: float | None = None) -> dict:
    d = draw(seed, real_dir)
    if flicker is not None:
        d["camera"] = banded(seed, d["camera"], flicker)
    path = os.path.join(out_dir, f"warp{seed}.mp4")
    warp.render_warped(path, d["bg"], d["tex"], d["center"], d["radius"], d["motion"], d["camera"])
    cam = d["camera"]
    res = track_video(path, TrackParams(readout_s=cam.readout_s if readout else 0.0, method="polar"),
                      workers=workers)
    os.remove(path)
    scored = score(res, d["motion"].speed)
    return dict(seed=seed, kind=d["kind"], symmetry=d["symmetry"], mark=d["mark"], profile=d["motion_kind"],
                bands=len((res.meta.polar or {}).get("lighting_bands") or []),
                tilt=cam.tilt_deg, tilt_found=float((res.meta.polar or {}).get("tilt_deg") or 0.0),
                fps=cam.fps, codec=cam.codec, readout_ms=1e3 * cam.readout_s, above=d["above"], **scored)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--seed-base", type=int, default=1000, help="first seed (tune on 0-99, report on 1000+)")
    ap.add_argument("--real", default=REAL, help="the real clips' folder (fanreal.mp4, ps70_stepper_rotate.mp4)")
    ap.add_argument("--no-readout", action="store_true", help="track without the readout time (the user does not know it)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--flicker", type=float, default=None,
                    help="every draw under 100 Hz flicker of this amplitude, readout 10-30 ms, exposure 0.5-4 ms")
    args = ap.parse_args(argv)
    real = args.real if all(os.path.exists(os.path.join(args.real, s[0])) for s in (FAN, STEPPER)) else None
    if real is None:
        print(f"(no real clips in {args.real}: every draw is a procedural texture)")
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seed_base, args.seed_base + args.draws):
            r = run_draw(seed, tmp, real, readout=not args.no_readout, workers=args.workers, flicker=args.flicker)
            rows.append(r)
            print(f"seed {r['seed']:5d} {r['kind']:7s} {r['symmetry']}-fold{'+mark' if r['mark'] else '     '} "
                  f"tilt {r['tilt']:4.1f} (found {r['tilt_found']:4.1f}) "
                  f"{r['profile']:9s} {r['fps']:.0f} fps {r['codec']:4s} ro {r['readout_ms']:4.1f} ms "
                  + (f"bands {r['bands']} " if args.flicker is not None else "") + outcome(r),
                  flush=True)
    print(f"\nwarped rotors={len(rows)} seeds {args.seed_base}..{args.seed_base + args.draws - 1}"
          f"{' no readout' if args.no_readout else ''}{f' flicker {args.flicker:g}' if args.flicker is not None else ''}")
    summary(rows)
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
