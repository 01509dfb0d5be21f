"""``ordertrack synth OUT.mp4``: render a synthetic fan video with known speed.

Writes ``OUT.mp4``, ``OUT.mp4.truth.csv`` and ``OUT.mp4.appearance.json`` (the
scene, the resolved look and the nut/head radii) and prints one summary line.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time

from .common import examples
from .progress import ProgressBar

_PRESETS = ("clean", "phone", "spot_faint", "blurred_runup", "vfr")
_PROFILES = ("runup", "steady", "rundown", "stopstart", "constant")
_SCENES = ("fan", "noise", "black", "static", "round_hub")

# CLI flag -> SynthConfig field (flags left unset keep the preset's value)
_FIELDS = (
    "profile", "seconds", "width", "height", "fps", "max_rev_per_s", "direction", "codec", "seed",
    "readout_s", "exposure_s", "wobble_px", "vfr_jitter", "drop_fraction", "logo_contrast",
    "noise_sigma", "quality", "scene", "shake_px",
)

# A flag given explicitly wins over the appearance's own value of the same factor.
_APPEARANCE_FIELD = {"exposure_s": "blur_deg", "noise_sigma": "noise_sigma", "quality": "crf",
                     "logo_contrast": "logo_contrast"}


def _d(field: str, unit: str = "") -> str:
    """The help's default of a SynthConfig field: the config's own value, unless the preset sets one."""
    from engine.synth.video import SynthConfig

    value = SynthConfig.model_fields[field].default
    return f"(default: {value:g}{unit} unless --preset sets another)" if isinstance(value, float) else \
        f"(default: {value}{unit} unless --preset sets another)"


DESCRIPTION = """\
Render a synthetic phone video of a fan whose shaft turns at a known speed, to
try the tracker on (ordertrack track) or to test it. Writes OUT, OUT.truth.csv
(per frame: t_s, angle_rad, rev_per_s and the true centres) and
OUT.appearance.json (the scene and look), and prints one summary line.
Options left out keep the --preset's value."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "synth", help="render a synthetic test video and its truth CSV", description=DESCRIPTION,
        epilog=examples("ordertrack synth fan.mp4 --profile runup --seconds 10 --width 1280 --height 720",
                        "ordertrack synth faint.mp4 --preset spot_faint --seconds 3 --seed 4"),
    )
    p.add_argument("out", metavar="OUT", help="output video: .mp4, .mov, .mkv or .avi (its folder must exist)")
    p.add_argument("--preset", choices=_PRESETS, default="phone",
                   help="starting point: clean (no camera defects), phone (a typical phone video), spot_faint "
                        "(a highlight over faint logos), blurred_runup (fast run-up, long exposure), vfr "
                        "(variable frame rate, dropped frames)")
    p.add_argument("--appearance", metavar="NAME",
                   help="look: random (drawn with --seed), ours, machined, edges_only, low_contrast_logo, "
                        "embossed, outlined, highlight_faint, strobe (default: ours)")
    p.add_argument("--scene", metavar="NAME",
                   help="what is filmed: fan, static (the fan standing still), round_hub (no hexagon), "
                        "noise, black (default: fan)")
    p.add_argument("--profile", choices=_PROFILES,
                   help="speed over time: runup (0 to top speed), steady (top speed with small variations), "
                        "rundown, stopstart, constant " + _d("profile"))
    p.add_argument("--seconds", type=float, metavar="S", help="duration, seconds " + _d("seconds", " s"))
    p.add_argument("--width", type=int, metavar="PX", help="frame width, pixels, even " + _d("width", " px"))
    p.add_argument("--height", type=int, metavar="PX", help="frame height, pixels, even " + _d("height", " px"))
    p.add_argument("--fps", type=float, help="frame rate, frames per second " + _d("fps"))
    p.add_argument("--max-rev-per-s", type=float, metavar="V",
                   help="top speed, revolutions per second (60 rpm = 1 rev/s), at most 14 " + _d("max_rev_per_s"))
    p.add_argument("--direction", type=int, choices=(1, -1),
                   help="+1 counter-clockwise, -1 clockwise as seen in the video " + _d("direction"))
    p.add_argument("--codec", choices=("mpeg4", "h264", "hevc"), help="video codec (default: from the extension)")
    p.add_argument("--quality", type=int, metavar="Q",
                   help="crf (h264/hevc) or qscale (mpeg4), 1..51, lower is better (default: the codec's)")
    p.add_argument("--seed", type=int, metavar="N",
                   help="seed of the scene, noise and random look, >= 0 " + _d("seed"))
    p.add_argument("--readout-s", type=float, metavar="S",
                   help="rolling-shutter readout time of a frame, seconds (default: 0.6 / fps, 0 for clean)")
    p.add_argument("--exposure-s", type=float, metavar="S",
                   help="exposure time (motion blur), seconds " + _d("exposure_s", " s"))
    p.add_argument("--wobble-px", type=float, metavar="PX",
                   help="radius of the axis wobble, pixels (default: 2 px at 1080 px height, 0 for clean)")
    p.add_argument("--vfr-jitter", type=float, metavar="F",
                   help="timestamp jitter, fraction of a frame period, 0..0.45 " + _d("vfr_jitter"))
    p.add_argument("--drop-fraction", type=float, metavar="F",
                   help="fraction of frames dropped, 0..0.5 " + _d("drop_fraction"))
    p.add_argument("--logo-contrast", type=float, metavar="C",
                   help="strength of the 8.8 logo, 1 strong .. 0.2 faint " + _d("logo_contrast"))
    p.add_argument("--noise-sigma", type=float, metavar="L",
                   help="sensor noise, standard deviation in grey levels (0..255) " + _d("noise_sigma"))
    p.add_argument("--shake-px", type=float, metavar="PX",
                   help="hand-held camera shake: the whole image moves, RMS radius in pixels " + _d("shake_px"))
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


@contextlib.contextmanager
def frames_reported(bar):
    """Report every frame :func:`engine.synth.video.render_video` hands to the encoder to ``bar``.

    render_video takes no progress callback; it draws its frames from the
    module's ``iter_frames``, which is wrapped here for the duration.
    """
    from fractions import Fraction

    from engine.synth import video

    inner = video.iter_frames

    def counted(config, time_base=None):
        total = len(video.frame_times(config, Fraction(1, 90000) if time_base is None else time_base)[0])
        bar(0, total)
        for done, item in enumerate(inner(config, time_base), 1):
            yield item
            bar(done, total)

    video.iter_frames = counted
    try:
        yield
    finally:
        video.iter_frames = inner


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
    from .common import check_outputs

    check_outputs({"video": args.out})
    t0 = time.perf_counter()
    bar = ProgressBar("rendering", enabled=not args.quiet)
    try:
        with frames_reported(bar):
            truth = render_video(args.out, config)
    finally:
        bar.close()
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
