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
        "threshold": args.threshold, "sensitivity": args.sensitivity, "method": args.method,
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
    p.add_argument("--method", choices=("hex",), default="hex",
                   help="hex: the hexagonal screw head and its logo (the paper's method; the only one for now)")
    p.add_argument("--threshold", choices=("auto", "adaptive", "otsu", "sobel"), default=None,
                   help="search image of the hexagon stages (default auto: chosen per video by a calibration pass)")
    p.add_argument("--sensitivity", type=float, default=None)
    p.add_argument("--max-frames", type=int, default=None, help="track only the first N frames")
    p.add_argument("--out", help="result JSON (default: stdout)")
    p.add_argument("--plot", help="IAS plot PNG")
    p.add_argument("--overlay", help="templates drawn over the frames: .png contact sheet or .mp4")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..jobs import track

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
    outputs = track.TrackOutputs(result=args.out, plot=args.plot, overlay=args.overlay)
    try:
        result = track.run(args.video, params, outputs, progress=bar, workers=args.workers,
                           max_frames=args.max_frames)
    finally:
        bar.close()
    if not args.out:
        sys.stdout.write(result.model_dump_json() + "\n")
    return verdict_status(result)


#: exit status of a track whose verdict is unusable (the result is still written)
EXIT_UNUSABLE = 3


def verdict_status(result) -> int:
    """One stderr line for a degraded or unusable verdict; exit status 3 for unusable."""
    q = result.meta.quality
    if q is None or q.verdict == "good":
        return 0
    why = "; ".join(q.reasons) if q.reasons else "see meta.quality"
    if q.verdict == "degraded":
        sys.stderr.write(f"ordertrack: warning: degraded result, {100 * q.valid_fraction:.0f} % of the speed "
                         f"samples valid: {why}\n")
        return 0
    sys.stderr.write(f"ordertrack: unusable result, no valid speed: {why}\n")
    return EXIT_UNUSABLE
