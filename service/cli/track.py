"""``ordertrack track VIDEO``: IAS from a video, as the result JSON."""

from __future__ import annotations

import argparse
import os
import sys

from pydantic import ValidationError

from engine.errors import InputError
from engine.tacho.models import TrackParams

from .progress import ProgressBar


def _center(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--center wants X,Y in pixels, got {text!r}") from None
    return x, y


def params_from_args(args: argparse.Namespace) -> TrackParams:
    """The shared TrackParams model validates CLI flags exactly as the API does."""
    values = {
        "size": args.size, "stages": args.stages, "profile": args.profile, "seed": args.seed,
        "readout_s": args.readout_s, "lowpass_order": args.lowpass_order, "lowpass_cutoff": args.lowpass_cutoff,
        "threshold": args.threshold, "sensitivity": args.sensitivity,
    }
    if args.center is not None:
        values["center_x"], values["center_y"] = args.center
    values = {k: v for k, v in values.items() if v is not None}
    try:
        return TrackParams(**values)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"]) or "parameters"
        raise InputError(f"invalid {loc}: {err['msg']}") from None


def add_parser(sub) -> None:
    p = sub.add_parser("track", help="track a video and write its IAS as JSON")
    p.add_argument("video")
    p.add_argument("--center", type=_center, help="ROI centre X,Y in full-frame px (default: automatic)")
    p.add_argument("--size", type=int, help="ROI side in px (default: 191 px at 1080p, scaled)")
    p.add_argument("--stages", type=int, choices=(1, 2, 3), default=3)
    p.add_argument("--profile", choices=("fast", "paper"), default="fast")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes (default: cores)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--readout-s", type=float, default=0.0, help="rolling-shutter readout time of a frame, s")
    p.add_argument("--lowpass-order", type=int, default=None)
    p.add_argument("--lowpass-cutoff", type=float, default=None, help="fraction of fs/2")
    p.add_argument("--threshold", choices=("adaptive", "otsu", "sobel"), default=None)
    p.add_argument("--sensitivity", type=float, default=None)
    p.add_argument("--max-frames", type=int, default=None, help="track only the first N frames")
    p.add_argument("--out", help="result JSON (default: stdout)")
    p.add_argument("--plot", help="IAS plot PNG")
    p.add_argument("--overlay", help="templates drawn over the frames: .png contact sheet or .mp4")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from engine.tacho.pipeline import track_video

    params = params_from_args(args)
    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    if args.max_frames is not None and args.max_frames < 3:
        raise InputError("--max-frames must be at least 3")
    for opt, ext in (("out", (".json",)), ("plot", (".png",)), ("overlay", (".png", ".mp4"))):
        value = getattr(args, opt)
        if value is not None and not value.lower().endswith(ext):
            raise InputError(f"--{opt} must end with {' or '.join(ext)}: {value}")
    bar = ProgressBar(enabled=not args.quiet)
    try:
        result = track_video(args.video, params, workers=args.workers, progress=bar, max_frames=args.max_frames)
    finally:
        bar.close()
    text = result.model_dump_json()
    if args.out:
        tmp = args.out + ".tmp"
        with open(tmp, "w") as fh:
            fh.write(text)
        os.replace(tmp, args.out)
    else:
        sys.stdout.write(text + "\n")
    if args.plot:
        from engine.plots.tacho import plot_ias

        plot_ias(result, args.plot)
    if args.overlay:
        from engine.plots.tacho import write_overlay

        write_overlay(args.video, result, args.overlay)
    return 0
