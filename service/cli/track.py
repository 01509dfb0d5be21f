"""``ordertrack track VIDEO``: IAS from a video; the result as JSON, CSV, plot and overlay."""

from __future__ import annotations

import argparse
import math
import os
import sys

from pydantic import ValidationError

from engine.errors import InputError
from engine.tacho.models import TrackParams

from ..jobs.track import CSV_METHODS, speed_csv  # noqa: F401 (speed_csv: also this module's name for it)
from .common import examples
from .progress import ProgressBar


def _rpm_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--rpm-range wants LO,HI in rpm, got {text!r}") from None
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"--rpm-range wants LO below HI, got {text!r}")
    return lo, hi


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
        "symmetry": args.symmetry,
    }
    if args.rpm_range is not None:
        values["rpm_min"], values["rpm_max"] = args.rpm_range
    if args.center is not None:
        values["center_x"], values["center_y"] = args.center
    values = {k: v for k, v in values.items() if v is not None}
    try:
        return TrackParams(**values)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"]) or "parameters"
        raise InputError(f"invalid {loc}: {err['msg']}") from None


def _default(name: str):
    return TrackParams.model_fields[name].default


DESCRIPTION = """\
Track the hexagonal screw head on a shaft in a video and compute the shaft's
instantaneous angular speed (IAS). Prints one summary line (frames, fps, the
speed range of the valid samples, the verdict, the files written); the speed
itself goes to the files you ask for: --out (the full result as JSON), --csv
(the speed as a table), --plot (a picture of it) and --overlay (what was
tracked, drawn over the frames). Every output folder is checked before the
tracking starts.

Exit status: 0 done (also for a degraded result, which gets a warning line on
stderr), 2 bad arguments or input, 3 unusable result (no valid speed; the
files are still written)."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "track", help="track a video and write its speed (JSON, CSV, plot)", description=DESCRIPTION,
        epilog=examples(
            "ordertrack track fan.mp4 --out result.json --csv speed.csv --plot ias.png --overlay overlay.png",
            "ordertrack track fan.mp4 --center 640,360 --readout-s 0.02 --out - > result.json",
        ),
    )
    p.add_argument("video", metavar="VIDEO", help="the video file (mp4, mov, mkv, avi ...)")
    g = p.add_argument_group("where the screw head is")
    g.add_argument("--center", type=_center, metavar="X,Y",
                   help="centre of the screw head, full-frame pixels from the top-left corner "
                        "(default: found automatically from the first seconds in which something turns)")
    g.add_argument("--size", type=int, metavar="PX",
                   help="side of the square region tracked around the centre, pixels, 48..1024 "
                        "(default: the paper's 191 px at 1080 px frame height, scaled to the video's height)")
    g = p.add_argument_group("tracking")
    g.add_argument("--method", choices=("hex", "polar", "auto"), default=_default("method"),
                   help="what is tracked: hex = the hexagonal screw head and its 8.8 logo (the paper's method); "
                        "polar = the rotation of an annulus around the axis (fan blades, a hub, a shaft mark: any "
                        "rotating part; an N-fold pattern is only known modulo 360/N deg per frame); auto = hex "
                        "where a hexagonal screw head is seen in the first seconds, else polar (polar too where the head's "
                        "track comes out unusable, or confirms under a quarter of its samples, and polar confirms more)")
    g.add_argument("--symmetry", type=int, metavar="N", default=None,
                   help="polar: the pattern repeats N times per turn (blades, spokes, teeth) (default: detected, up to 64)")
    g.add_argument("--rpm-range", type=_rpm_range, metavar="LO,HI", default=None,
                   help="polar: the speed lies in LO..HI rpm, which settles a blade alias; both >= 0: either "
                        "direction, negative: clockwise as seen (default: no hint)")
    g.add_argument("--stages", type=int, choices=(1, 2, 3), default=_default("stages"),
                   help="template stages fitted per frame: 1 outer hexagon only, 2 + inner hexagon, "
                        "3 + the 8.8 logo (needed for a full-turn angle)")
    g.add_argument("--profile", choices=("fast", "paper"), default=_default("profile"),
                   help="genetic-algorithm profile: fast (warm starts, prediction, sub-pixel refinement) or "
                        "paper (the paper's GA, cold every frame; several times slower)")
    g.add_argument("--seed", type=int, default=_default("seed"), metavar="N",
                   help="seed of every random step, 0..2^32-1 (the same seed gives the same result)")
    g.add_argument("--threshold", choices=("auto", "adaptive", "otsu", "sobel"), default=_default("threshold"),
                   help="search image of the hexagon stages: auto = chosen per video by a calibration pass, "
                        "adaptive = Bradley adaptive threshold, otsu = global Otsu threshold, sobel = edges")
    g.add_argument("--sensitivity", type=float, default=_default("sensitivity"), metavar="S",
                   help="sensitivity of the adaptive threshold, 0..1, unitless (higher: more pixels count as "
                        "foreground; MATLAB imbinarize's meaning)")
    g.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                   help="tracking processes (for --method polar, decoding threads); 1 and N give the same result "
                        f"(default: the number of cores, {os.cpu_count() or 1} here)")
    g.add_argument("--max-frames", type=int, default=None, metavar="N",
                   help="track only the first N frames, at least 3 (default: every frame)")
    g = p.add_argument_group("speed")
    g.add_argument("--readout-s", type=float, default=_default("readout_s"), metavar="S",
                   help="rolling-shutter readout time of one frame, seconds, 0..1 (a phone at 30 fps is typically "
                        "0.01-0.03 s; 0: unknown, half the frame period is taken and the samples its "
                        "uncertainty could move by more than 1 %% are invalid; a global shutter: 1e-6)")
    g.add_argument("--lowpass-order", type=int, default=_default("lowpass_order"), metavar="N",
                   help="order of the zero-phase FIR low-pass on the speed, taps - 1, 2..500")
    g.add_argument("--lowpass-cutoff", type=float, default=_default("lowpass_cutoff"), metavar="F",
                   help="cutoff of that low-pass as a fraction of half the frame rate (fs/2), 0..1 exclusive "
                        "(0.1 at 30 fps = 1.5 Hz)")
    g = p.add_argument_group("outputs (each folder is checked before the tracking starts)")
    g.add_argument("--out", metavar="RESULT.json",
                   help="the full result as JSON (meta, every frame's fit, the speed of every method); "
                        "'-' writes it to stdout and the summary line to stderr (default: not written)")
    g.add_argument("--csv", metavar="SPEED.csv",
                   help="the speed as a table: t_s, rev_per_s, rpm, valid and each method's rev_per_s and valid "
                        "(differencing, hilbert, correlation); empty cells where unknown (default: not written)")
    g.add_argument("--plot", metavar="IAS.png", help="picture of the speed over time (default: not drawn)")
    g.add_argument("--units", choices=("rpm", "rev/s"), default="rpm",
                   help="speed unit of --plot and --overlay")
    g.add_argument("--overlay", metavar="FILE.png|FILE.mp4",
                   help="the fitted templates drawn over the frames: a .png contact sheet of a few frames or an "
                        ".mp4 of every frame (default: not drawn)")
    g.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def summary_line(result, written: list[str]) -> str:
    """The one line ``track`` ends with: frames, fps, method, speed range of the valid samples, verdict, files."""
    m = result.meta
    rpm = [r for r, ok in zip(result.ias.rpm, result.ias.valid) if ok and r is not None]
    span = ""
    if len(result.frames) > 1:
        span = f", {result.frames[-1].t_s - result.frames[0].t_s:.1f} s"
    if not rpm:
        speed = "no valid speed"
    elif round(min(rpm)) == round(max(rpm)):
        speed = f"{min(rpm):.0f} rpm"
    else:
        speed = f"{min(rpm):.0f} to {max(rpm):.0f} rpm"  # ("-250--245" read badly for a clockwise fan)
    q = m.quality
    if q is not None:
        verdict = f"verdict {q.verdict} ({100 * q.valid_fraction:.0f} % of the samples valid)"
    else:
        verdict = f"{100 * len(rpm) / max(len(result.ias.valid), 1):.0f} % of the samples valid"
    files = ("wrote " + ", ".join(written)) if written else "no files written (give --out, --csv, --plot or --overlay)"
    # which method did it: auto's choice is otherwise only in the JSON (meta.method, meta.method_reason)
    by = f" by {m.method}" if getattr(m, "method", None) else ""
    return f"tracked {m.n_frames} frames at {m.fps_nominal:.3g} fps{span}{by}: {speed}, {verdict}; {files}"


def run(args: argparse.Namespace) -> int:
    from ..jobs import track
    from ..jobs.base import publish, write_text
    from .common import check_outputs

    params = params_from_args(args)
    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    if args.max_frames is not None and args.max_frames < 3:
        raise InputError("--max-frames must be at least 3")
    for opt, ext in (("out", (".json",)), ("csv", (".csv",)), ("plot", (".png",)), ("overlay", (".png", ".mp4"))):
        value = getattr(args, opt)
        if value is not None and value != "-" and not value.lower().endswith(ext):
            raise InputError(f"--{opt} must end with {' or '.join(ext)}: {value}")
    if args.csv == "-" or args.plot == "-" or args.overlay == "-":
        raise InputError("only --out can be '-' (stdout)")
    json_path = args.out if args.out not in (None, "-") else None
    check_outputs({"result": json_path, "csv": args.csv, "plot": args.plot, "overlay": args.overlay})
    bar = ProgressBar("tracking", enabled=not args.quiet)
    try:
        result = track.run(args.video, params, track.TrackOutputs(result=json_path), progress=bar,
                           workers=args.workers, max_frames=args.max_frames)
    finally:
        bar.close()
    written = [json_path] if json_path else []
    if args.csv:
        publish("csv", args.csv, lambda tmp: write_text(tmp, speed_csv(result)))
        written.append(args.csv)
    if args.plot:
        from engine.plots.tacho import plot_ias

        publish("plot", args.plot, lambda tmp: plot_ias(result, tmp, units=args.units))
        written.append(args.plot)
    if args.overlay:
        from engine.plots.tacho import write_overlay

        publish("overlay", args.overlay, lambda tmp: write_overlay(args.video, result, tmp, units=args.units))
        written.append(args.overlay)
    if args.out == "-":
        sys.stdout.write(result.model_dump_json() + "\n")
        sys.stdout.flush()
        sys.stderr.write(summary_line(result, ["the result JSON to stdout"] + written) + "\n")
    else:
        sys.stdout.write(summary_line(result, written) + "\n")
        sys.stdout.flush()
    return verdict_status(result)


#: exit status of a track whose verdict is unusable (the result is still written)
EXIT_UNUSABLE = 3


def verdict_status(result) -> int:
    """One stderr line for a degraded or unusable verdict; exit status 3 for unusable."""
    q = result.meta.quality
    amb = getattr(result.meta, "ambiguity", None)
    if amb:
        listed = amb.get("candidates_rpm", [])
        # (nearest standstill first; halves away from zero, as the reason and the web page round them; an int:
        # -0.1 rpm reads 0, not -0)
        cands = ", ".join(f"{int(math.copysign(math.floor(abs(c) + 0.5), c)):d}" for c in listed[:8])
        if len(listed) > 8:
            cands += f" or {len(listed) - 8} more (meta.ambiguity.candidates_rpm)"
        sys.stderr.write(f"ordertrack: warning: a {amb.get('symmetry')}-fold pattern: the speed is one of {cands} rpm "
                         f"(counter-clockwise positive); give --rpm-range LO,HI to settle it\n")
    if q is None or q.verdict == "good":
        return 0
    if amb and q.verdict == "degraded":
        return 0  # the line above says what is wrong and what settles it
    why = "; ".join(q.reasons) if q.reasons else "see meta.quality"
    if q.verdict == "degraded":
        sys.stderr.write(f"ordertrack: warning: degraded result, {100 * q.valid_fraction:.0f} % of the speed "
                         f"samples valid: {why}\n")
        return 0
    sys.stderr.write(f"ordertrack: unusable result, no valid speed: {why}\n")
    return EXIT_UNUSABLE
