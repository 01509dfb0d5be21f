"""``ordertrack synth OUT.mp4``: render a synthetic fan video with known speed.

Writes ``OUT.mp4``, ``OUT.mp4.truth.csv`` and ``OUT.mp4.appearance.json`` (the
scene, the resolved look and the nut/head radii) and prints one summary line.
"""

from __future__ import annotations

import argparse
import sys
import time

_PRESETS = ("clean", "phone", "spot_faint", "blurred_runup", "vfr")
_PROFILES = ("runup", "steady", "rundown", "stopstart", "constant")
_SCENES = ("fan", "noise", "black", "static", "round_hub")

# CLI flag -> SynthConfig field (flags left unset keep the preset's value)
_FIELDS = (
    "profile", "seconds", "width", "height", "fps", "max_rev_per_s", "direction", "codec", "seed",
    "readout_s", "exposure_s", "wobble_px", "vfr_jitter", "drop_fraction", "logo_contrast",
    "noise_sigma", "quality", "scene",
)

# A flag given explicitly wins over the appearance's own value of the same factor.
_APPEARANCE_FIELD = {"exposure_s": "blur_deg", "noise_sigma": "noise_sigma", "quality": "crf",
                     "logo_contrast": "logo_contrast"}


def add_parser(sub) -> None:
    p = sub.add_parser("synth", help="render a synthetic test video and its truth CSV")
    p.add_argument("out", help="output video (.mp4, .mov, .mkv, .avi)")
    p.add_argument("--preset", choices=_PRESETS, default="phone")
    p.add_argument("--appearance", metavar="NAME",
                   help="look: random (drawn with --seed), ours, machined, edges_only, low_contrast_logo, "
                        "embossed, outlined, highlight_faint, strobe; default ours")
    p.add_argument("--scene", metavar="NAME",
                   help="what is filmed: fan (default), static, round_hub, noise, black")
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
    from engine.errors import InputError
    from engine.synth.appearance import APPEARANCE_PRESETS, appearance_config
    from engine.synth.video import preset, render_video
    from engine.synth.writer import codec_for_path

    codec_for_path(args.out)  # unknown extension: fail before any work
    if args.scene is not None and args.scene not in _SCENES:
        raise InputError(f"unknown scene {args.scene!r}; expected one of {', '.join(_SCENES)}")
    if args.appearance is not None and args.appearance != "random" and args.appearance not in APPEARANCE_PRESETS:
        raise InputError(f"unknown appearance {args.appearance!r}; expected random or one of {', '.join(APPEARANCE_PRESETS)}")
    if args.seed is not None and args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    overrides = {f: getattr(args, f) for f in _FIELDS if getattr(args, f, None) is not None}
    look = {}
    if args.appearance is not None:
        look = appearance_config(args.appearance, seed=args.seed or 0)
        ap = look["appearance"]
        if ap is not None:
            nulled = {_APPEARANCE_FIELD[f]: None for f in _APPEARANCE_FIELD if f in overrides}
            look["appearance"] = ap.model_copy(update=nulled) if nulled else ap
    config = preset(args.preset, **{**look, **overrides})
    t0 = time.perf_counter()
    truth = render_video(args.out, config)
    dt = time.perf_counter() - t0
    n = len(truth.frame)
    if config.scene in ("noise", "black"):
        motion = "no rotation"
    else:
        rev = abs(truth.rev_per_s)
        motion = f"{rev.min():.2f}-{rev.max():.2f} rev/s"
    look_name = args.appearance or "ours"
    if args.appearance == "random":
        look_name = f"random#{args.seed or 0}"
    sys.stdout.write(
        f"wrote {args.out} ({n} frames {config.width}x{config.height} {config.codec or codec_for_path(args.out)}, "
        f"{args.preset}/{config.profile}/{look_name}/{config.scene} "
        f"{motion}, {truth.t_s[-1]:.2f} s) and {args.out}.truth.csv "
        f"in {dt:.1f} s ({n / max(dt, 1e-9):.1f} frames/s)\n"
    )
    return 0
