"""``ordertrack orders``: order spectrum of a vibration signal.

    ordertrack orders SIGNAL [--fs HZ] [--column N] [--quiet]
        (--speed RESULT.json [--time-offset-s S] | --rpm PROFILE.csv
         | --tacho-column N [--pulses-per-rev K] [--trigger V])
        [--ratio R] [--max-order O] [--resolution R]
        [--window flattop|hann|rect|NAME[:PARAM]] [--amplitude rms|peak|power]
        [--map] [--tracks O1,O2 [--tracks-csv TRACKS.csv]]
        [--out SPECTRUM.json] [--plot SPECTRUM.png]

Columns are 0-based. Without ``--out`` the result JSON goes to stdout.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from pydantic import ValidationError

from engine.errors import InputError

from .common import examples


DESCRIPTION = """\
Computed order tracking: resample a vibration signal at uniform shaft angle,
using a speed record, and return its order spectrum (amplitude against
multiples of the shaft speed). The speed comes from a video's tracking result
(--speed, from ordertrack track --out), an rpm profile (--rpm) or a tacho
column of the signal file (--tacho-column); exactly one is required.

The signal's time axis is sample index / --fs; a warning line says when it
spans a clearly different time than the speed record (a wrong --fs, or the
wrong pair of files), another when --max-order is above what --fs allows at the
top speed (it is lowered). Without --out the result JSON goes to stdout, with
it a one-line summary to stderr. Columns are 0-based.

Phases (phase_deg in the result, the tracks and the tracks table) are cosine
phases in degrees relative to shaft angle 0 of the speed source: the rpm
profile's first time, the first tacho pulse, or the video's angle zero (the
angle its frames measured)."""


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "orders",
        help="order spectrum (computed order tracking) of a signal",
        description=DESCRIPTION,
        epilog=examples("ordertrack orders acc.csv --fs 2000 --speed result.json --max-order 10 --out spectrum.json",
                        "ordertrack orders run.wav --tacho-column 1 --pulses-per-rev 2 --map --plot spectrum.png",
                        "ordertrack orders acc.csv --fs 2000 --rpm rpm.csv --window kaiser:8.6 --tracks 1,4 "
                        "--tracks-csv tracks.csv --out spectrum.json"),
    )
    p.add_argument("signal", metavar="SIGNAL", help="WAV, CSV/TXT (one column per channel) or NPY file")
    p.add_argument("--fs", type=float, metavar="HZ", help="sample rate of SIGNAL, Hz (required unless WAV, "
                   "which carries its own; default: the WAV's)")
    p.add_argument("--column", type=int, default=0, metavar="N", help="0-based column of SIGNAL to analyse")
    src = p.add_argument_group("speed source (exactly one is required)").add_mutually_exclusive_group(required=True)
    src.add_argument("--speed", metavar="RESULT.json",
                     help="the result JSON of ordertrack track (its speed series); required: this or --rpm "
                          "or --tacho-column")
    src.add_argument("--rpm", metavar="PROFILE.csv",
                     help="speed profile: two columns, time in s and speed in rpm (an optional header line); "
                          "required: this or --speed or --tacho-column")
    src.add_argument("--tacho-column", type=int, metavar="N",
                     help="0-based column of SIGNAL holding a tacho (pulse) signal; required: this or --speed "
                          "or --rpm")
    g = p.add_argument_group("speed options")
    g.add_argument("--time-offset-s", type=float, default=0.0, metavar="S",
                   help="clock offset of --speed and --rpm, seconds: t_signal = t_speed + offset")
    g.add_argument("--pulses-per-rev", type=int, default=1, metavar="K", help="tacho pulses per revolution")
    g.add_argument("--trigger", type=float, metavar="V",
                   help="tacho trigger level, in the signal's units (default: mid-range)")
    g.add_argument("--hysteresis", type=float, metavar="V",
                   help="tacho hysteresis width, in the signal's units (default: 20%% of the range)")
    g.add_argument("--smooth-pulses", type=int, metavar="N",
                   help="tacho: a spline knot every N pulses, 0 = interpolate (default: max(4, K))")
    g.add_argument("--ratio", type=float, default=1.0, metavar="R",
                   help="speed of the analysed shaft / speed of the source's shaft (gear ratio)")
    g.add_argument("--min-rev-per-s", type=float, metavar="V",
                   help="skip spans at or below this speed, rev/s (default: 2%% of the peak)")
    g = p.add_argument_group("spectrum")
    g.add_argument("--max-order", type=float, default=20.0, metavar="O",
                   help="highest order, cycles per revolution (clamped to what --fs allows)")
    g.add_argument("--resolution", type=float, metavar="R",
                   help="order resolution, orders (default: 0.01, or what the length allows)")
    g.add_argument("--samples-per-rev", type=int, metavar="N",
                   help="angle-domain samples per revolution (default: 2.56 x --max-order)")
    g.add_argument("--window", default="flattop", metavar="NAME[:PARAM]",
                   help="segment window: flattop (accurate amplitudes), hann (finer peaks), rect, or any "
                        "scipy.signal.get_window name with its parameters after colons: kaiser:8.6 (beta), "
                        "chebwin:100 (side lobes, dB), tukey:0.25, blackmanharris (default: flattop)")
    g.add_argument("--amplitude", choices=("rms", "peak", "power"), default="rms",
                   help="amplitude scale, in the signal's units (power: units squared)")
    g.add_argument("--overlap", type=float, default=0.5, metavar="F", help="segment overlap, fraction 0..<1")
    g.add_argument("--interpolation", choices=("cubic", "linear", "sinc"), default="cubic",
                   help="resampling of the signal at the uniform angles")
    g.add_argument("--map", action="store_true", help="also compute the rpm-order map")
    g.add_argument("--map-resolution", type=float, default=0.125, metavar="R", help="order resolution of the map")
    g.add_argument("--map-bins", type=int, default=40, metavar="N", help="speed bins of the map")
    g.add_argument("--tracks", "--track-orders", dest="track_orders", metavar="O1,O2,...",
                   help="orders to track: amplitude and phase against speed and against time, on the map's "
                        "segments (default: none)")
    g.add_argument("--tsa", action="store_true", help="also return the time-synchronous average (one revolution)")
    g.add_argument("--max-analysis-mb", type=float, default=None, metavar="MIB",
                   help="memory the analysis may take, estimated from the parameters before it starts "
                        "(env ORDERTRACK_MAX_ANALYSIS_MB, default 1024)")
    g = p.add_argument_group("outputs (each folder is checked before the analysis starts)")
    g.add_argument("--out", metavar="SPECTRUM.json",
                   help="the result JSON; '-' = stdout (default: stdout)")
    g.add_argument("--plot", metavar="SPECTRUM.png", help="picture of the spectrum, and the map (default: none)")
    g.add_argument("--tracks-csv", metavar="TRACKS.csv",
                   help="the order tracks against time as a table: t_s, rpm, order_<O>_amplitude, "
                        "order_<O>_phase_deg per order, one row per segment; needs --tracks (default: none)")
    g.add_argument("--angle-out", metavar="ANGLE.npy|csv",
                   help="the angle-domain signal, rows of (angle rev, t s, x); .npy, else CSV (default: none)")
    g.add_argument("--quiet", action="store_true", help="no progress bar (shown on a terminal only, after 2 s)")
    p.set_defaults(func=run)
    return p


def _params(args, data_cols: int | None = None):
    from engine.orders.models import IasSpeed, OrderParams, ProfileSpeed, TachoSpeed

    if args.speed is not None:
        speed = IasSpeed(path=args.speed, time_offset_s=args.time_offset_s)
    elif args.rpm is not None:
        from engine.orders.io import read_rpm_profile

        t, v = read_rpm_profile(args.rpm)
        speed = ProfileSpeed(t_s=t.tolist(), rev_per_s=v.tolist(), time_offset_s=args.time_offset_s)
    else:
        speed = TachoSpeed(
            tacho_column=args.tacho_column, pulses_per_rev=args.pulses_per_rev, trigger=args.trigger,
            hysteresis=args.hysteresis, smooth_pulses=args.smooth_pulses,
        )
    track = None
    if args.track_orders:
        try:
            track = [float(v) for v in args.track_orders.split(",") if v.strip()]
        except ValueError:
            raise InputError(f"--tracks: not a comma-separated list of numbers: {args.track_orders!r}") from None
    if args.tracks_csv and not track:
        raise InputError("--tracks-csv: give the orders to track with --tracks O1,O2,...")
    return OrderParams(
        fs=args.fs, column=args.column, speed=speed, ratio=args.ratio, max_order=args.max_order,
        resolution=args.resolution, samples_per_rev=args.samples_per_rev, window=args.window,
        amplitude=args.amplitude, overlap=args.overlap, interpolation=args.interpolation,
        min_rev_per_s=args.min_rev_per_s, map=args.map, map_resolution=args.map_resolution,
        map_bins=args.map_bins, track_orders=track, tsa=args.tsa,
    )


def _validation_message(exc: ValidationError) -> str:
    e = exc.errors()[0]
    names = [str(p) for p in e.get("loc", ()) if isinstance(p, str)]
    flag = "--" + names[-1].replace("_", "-") if names else "parameters"
    return f"{flag}: {e.get('msg', 'invalid')}".replace("Value error, ", "")


#: spans of the signal and the speed record that differ by more than this fraction get a warning
SPAN_TOLERANCE = 0.05


def span_warning(meta: dict) -> str | None:
    """The warning line when the signal and the speed record span clearly different times, else None."""
    try:
        sig = [float(v) for v in meta["signal_span_s"]]
        spd = [float(v) for v in meta["speed_span_s"]]
    except (KeyError, TypeError, ValueError):
        return None
    if (meta.get("speed") or {}).get("source") == "tacho":
        return None  # the speed is measured in the signal itself
    d_sig, d_spd = sig[1] - sig[0], spd[1] - spd[0]
    if abs(d_sig - d_spd) <= SPAN_TOLERANCE * max(d_sig, d_spd, 1e-12):
        return None
    shared = max(0.0, min(sig[1], spd[1]) - max(sig[0], spd[0]))
    fs = meta.get("fs_hz")
    at = f" at {float(fs):g} Hz" if fs else ""
    return (f"ordertrack: warning: the signal spans {d_sig:.3g} s ({meta.get('n_samples', '?')} samples{at}) but the "
            f"speed record {d_spd:.3g} s ({spd[0]:.3g}..{spd[1]:.3g} s); only the {shared:.3g} s they share is "
            f"analysed (check --fs, --time-offset-s and that the files belong together)")


def max_analysis_bytes(flag: float | None) -> int:
    """The analysis memory budget: --max-analysis-mb, else ORDERTRACK_MAX_ANALYSIS_MB, else 1024 MiB."""
    raw = flag if flag is not None else os.environ.get("ORDERTRACK_MAX_ANALYSIS_MB") or 1024
    try:
        mb = float(raw)
    except ValueError:
        raise InputError(f"ORDERTRACK_MAX_ANALYSIS_MB={raw!r} is not a number") from None
    if not (mb > 0 and np.isfinite(mb)):
        raise InputError(f"--max-analysis-mb must be positive, got {raw}")
    return int(mb * 2**20)


def run(args) -> int:
    from ..jobs import orders
    from .common import check_outputs
    from .progress import ProgressBar

    try:
        params = _params(args)
    except ValidationError as exc:
        raise InputError(_validation_message(exc)) from None
    to_stdout = args.out in (None, "-")
    out = None if to_stdout else args.out
    check_outputs({"result": out, "plot": args.plot, "angle": args.angle_out, "tracks_csv": args.tracks_csv})
    outputs = orders.OrderOutputs(result=out, plot=args.plot, angle=args.angle_out, tracks_csv=args.tracks_csv)
    # a few coarse steps: worth a bar on a terminal when they take a while, never lines in a log
    bar = ProgressBar("orders", unit="steps", enabled=not args.quiet and sys.stderr.isatty(), delay_s=2.0)
    try:
        result = orders.run(args.signal, params, outputs, progress=bar,
                            signal_name=os.path.basename(args.signal),
                            max_analysis_bytes=max_analysis_bytes(args.max_analysis_mb)).result
        bar(orders.STEPS, orders.STEPS)
    finally:
        bar.close()
    warning = span_warning(result.meta)
    if warning:
        sys.stderr.write(warning + "\n")
    for w in result.warnings:  # the engine's (max_order clamped to what fs allows)
        sys.stderr.write(f"ordertrack: warning: {w} (check --max-order)\n")
    if to_stdout:
        sys.stdout.write(result.model_dump_json() + "\n")
    else:
        peaks = _top_orders(result)
        sys.stderr.write(
            f"orders: {result.revolutions:.1f} rev analysed, resolution {result.resolution_orders:.4g} orders, "
            f"top orders {peaks}; wrote "
            f"{', '.join(p for p in (out, args.plot, args.angle_out, args.tracks_csv) if p)}\n"
        )
    return 0


def _top_orders(result, n: int = 3) -> str:
    """The ``n`` largest order peaks: DC left out, a window's shoulder lobes beside a peak too
    (:func:`engine.orders.spectrum.order_peaks`, main lobe from the result's window)."""
    from engine.orders.spectrum import main_lobe_half_width_bins, order_peaks

    o = np.asarray(result.orders)
    a = np.asarray(result.amplitude)
    lobe = result.meta.get("main_lobe_half_width_bins") or main_lobe_half_width_bins(result.window)
    idx = order_peaks(o, a, n, lobe_half_width_bins=lobe)
    return ", ".join(f"{o[k]:.3g} ({a[k]:.3g} {result.amplitude_kind})" for k in idx) or "none"
