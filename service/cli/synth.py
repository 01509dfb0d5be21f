"""``ordertrack synth OUT.mp4``: render a synthetic fan video with known speed.

Writes ``OUT.mp4`` and ``OUT.mp4.truth.csv`` and prints one summary line.
"""

from __future__ import annotations

import argparse
import sys
import time

_PRESETS = ("clean", "phone", "spot_faint", "blurred_runup", "vfr")
_PROFILES = ("runup", "steady", "rundown", "stopstart", "constant")

# CLI flag -> SynthConfig field (flags left unset keep the preset's value)
_FIELDS = (
    "profile", "seconds", "width", "height", "fps", "max_rev_per_s", "direction", "codec", "seed",
    "readout_s", "exposure_s", "wobble_px", "vfr_jitter", "drop_fraction", "logo_contrast",
    "noise_sigma", "quality",
)


def add_parser(sub) -> None:
    p = sub.add_parser("synth", help="render a synthetic test video and its truth CSV")
    p.add_argument("out", help="output video (.mp4, .mov, .mkv, .avi)")
    p.add_argument("--preset", choices=_PRESETS, default="phone")
    p.add_argument("--profile", choices=_PROFILES)
    p.add_argument("--seconds", type=float)
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--fps", type=float)
    p.add_argument("--max-rev-per-s", type=float, help="top speed, rev/s")
    p.add_argument("--direction", type=int, choices=(1, -1), help="+1 counter-clockwise, -1 clockwise")
    p.add_argument("--codec", choices=("mpeg4", "h264", "hevc"), help="default from the extension")
    p.add_argument("--quality", type=int, help="crf (h264/hevc) or qscale (mpeg4)")
    p.add_argument("--seed", type=int)
    p.add_argument("--readout-s", type=float, help="rolling-shutter readout of a frame, s")
    p.add_argument("--exposure-s", type=float, help="exposure time (motion blur), s")
    p.add_argument("--wobble-px", type=float, help="axis wobble radius, px")
    p.add_argument("--vfr-jitter", type=float, help="timestamp jitter, fraction of a frame period")
    p.add_argument("--drop-fraction", type=float, help="fraction of dropped frames")
    p.add_argument("--logo-contrast", type=float, help="logo strength, 1 strong .. 0.2 faint")
    p.add_argument("--noise-sigma", type=float, help="sensor noise, grey levels")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from engine.synth.video import preset, render_video
    from engine.synth.writer import codec_for_path

    codec_for_path(args.out)  # unknown extension: fail before any work
    overrides = {f: getattr(args, f) for f in _FIELDS if getattr(args, f, None) is not None}
    config = preset(args.preset, **overrides)
    t0 = time.perf_counter()
    truth = render_video(args.out, config)
    dt = time.perf_counter() - t0
    n = len(truth.frame)
    rev = abs(truth.rev_per_s)
    sys.stdout.write(
        f"wrote {args.out} ({n} frames {config.width}x{config.height} {config.codec or codec_for_path(args.out)}, "
        f"{args.preset}/{config.profile} "
        f"{rev.min():.2f}-{rev.max():.2f} rev/s, {truth.t_s[-1]:.2f} s) and {args.out}.truth.csv "
        f"in {dt:.1f} s ({n / max(dt, 1e-9):.1f} frames/s)\n"
    )
    return 0

