"""``ordertrack orders``: order spectrum of a vibration signal.

    ordertrack orders SIGNAL [--fs HZ] [--column N|NAME] [--time-column N|NAME] [--quiet]
        (--speed RESULT.json [--time-offset-s S] | --rpm PROFILE.csv[:COLUMN]
         | --tacho-column N|NAME [--pulses-per-rev K] [--missing-teeth M] [--trigger V]
         | --pulse-times FILE[:COLUMN] [--pulses-per-rev K] [--missing-teeth M])
        [--ratio R] [--max-order O] [--resolution R]
        [--window flattop|hann|rect|NAME[:PARAM]] [--amplitude rms|peak|power]
        [--sensitivity 100mV/g] [--detrend linear|constant] [--highpass-hz F]
        [--map] [--freq-map] [--fixed-hz F1,F2] [--db-ref REF] [--average rms|peak-hold]
        [--rpm-step RPM] [--time-step S] [--tracks O1,O2 [--tracks-csv TRACKS.csv]]
        [--waveform O1,O2 --waveform-csv WAVE.csv]
        [--out SPECTRUM.json] [--plot SPECTRUM.png] [--waterfall W.png] [--bode B.png] [--polar P.png]
        [--speed-csv SPEED.csv]

Columns are 0-based indices or names. Without ``--out`` the result JSON goes to stdout.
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
(--speed, from ordertrack track --out), an rpm profile (--rpm), a tacho
column of the signal file (--tacho-column) or tacho pulse times
(--pulse-times); exactly one is required.

SIGNAL: CSV/TSV/TXT (a header row names the columns; ; , tab or space
separated; decimal commas with ; or tab), WAV (one column per channel), NPY,
MATLAB .mat (variables by name; v7.3 needs h5py), HDF5 .h5 (datasets by path),
TDMS (group/channel; fs from wf_increment) or UFF/UNV type 58 (fs from the
abscissa); HDF5, TDMS and UFF need: pip install 'ordertrack[formats]'.
A column named t, time, time_s, t_s or Time [ms] (or --time-column) gives the
sample rate and the time of sample 0 and is never analysed.

The signal's time axis is its time column, else sample index / --fs; a warning line says when it
spans a clearly different time than the speed record (a wrong --fs, or the
wrong pair of files), another when --max-order is above what --fs allows at the
top speed (it is lowered). Without --out the result JSON goes to stdout, with
it a one-line summary to stderr. Columns are 0-based indices or names.

Phases (phase_deg in the result, the tracks and the tracks table) are cosine
phases in degrees relative to shaft angle 0 of the speed source: the rpm
profile's first time, the first tacho pulse, or the video's angle zero (the
angle its frames measured).

Before the analysis the signal can be calibrated (--sensitivity: volts to the
unit after the slash, the result's units), detrended and high-passed (zero
phase: the phases stay). Amplitudes are linear, or dB re --db-ref (in those
units). --freq-map adds the rpm-frequency (Campbell) map beside the order map;
--fixed-hz states fixed-frequency lines (a 46 Hz plate mode) whose ridges it
looks for (the result's freq_map.fixed_lines)."""


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "orders",
        help="order spectrum (computed order tracking) of a signal",
        description=DESCRIPTION,
        epilog=examples("ordertrack orders acc.csv --fs 2000 --speed result.json --max-order 10 --out spectrum.json",
                        "ordertrack orders run.wav --tacho-column 1 --pulses-per-rev 2 --map --plot spectrum.png",
                        "ordertrack orders acc.csv --fs 2000 --rpm rpm.csv --window kaiser:8.6 --tracks 1,4 "
                        "--tracks-csv tracks.csv --out spectrum.json",
                        "ordertrack orders rec.mat --column acc_x --tacho-column crank --pulses-per-rev 60 "
                        "--missing-teeth 2 --speed-csv speed.csv",
                        "ordertrack orders turbine.csv --column gearbox --pulse-times turbine.csv:tacho_times_s",
                        "ordertrack orders run.csv --tacho-column tacho --sensitivity 100mV/g --highpass-hz 2 --map "
                        "--fixed-hz 46 --db-ref 1e-6 --plot maps.png --waterfall waterfall.png --out spectrum.json",
                        "ordertrack orders run.csv --rpm rpm.csv --tracks 1,2 --average peak-hold --time-step 0.5 "
                        "--bode bode.png --polar polar.png --waveform 1,2 --waveform-csv waves.csv"),
    )
    p.add_argument("signal", metavar="SIGNAL",
                   help="CSV/TSV/TXT (one column per channel), WAV, NPY, .mat, HDF5, TDMS or UFF/UNV file")
    p.add_argument("--fs", type=float, metavar="HZ", help="sample rate of SIGNAL, Hz (required unless the file "
                   "carries one: WAV, TDMS, UFF, an fs variable, a time column; given, it must agree)")
    p.add_argument("--column", metavar="N|NAME[,...]",
                   help="column of SIGNAL to analyse: 0-based index or name (header, variable, dataset, "
                        "group/channel); several, comma-separated (1,2 or ax,ay): one spectrum each, in the "
                        "result's channels (default: the first that is neither time nor tacho)")
    p.add_argument("--time-column", metavar="N|NAME",
                   help="column of sample times, s: gives fs and the time of sample 0, never analysed "
                        "(default: one named t, time, time_s, t_s, Time [ms] ...)")
    src = p.add_argument_group("speed source (exactly one is required)").add_mutually_exclusive_group(required=True)
    src.add_argument("--speed", metavar="RESULT.json",
                     help="the result JSON of ordertrack track (its speed series); required: this or --rpm "
                          "or --tacho-column")
    src.add_argument("--rpm", metavar="PROFILE.csv[:COLUMN]",
                     help="speed profile: a time column (s) and a speed column, in rpm or rev/s by its name "
                          "(rpm, speed [rpm]; rev_per_s, rps, hz; no name: rpm); required: one speed source")
    src.add_argument("--tacho-column", metavar="N|NAME",
                     help="column of SIGNAL holding a tacho (pulse) signal, index or name; required: one speed "
                          "source")
    src.add_argument("--pulse-times", metavar="FILE[:COLUMN]",
                     help="tacho pulse (event) times in s, a list or a column of FILE (SIGNAL too), as "
                          "wind-turbine records store them; required: one speed source")
    g = p.add_argument_group("speed options")
    g.add_argument("--time-offset-s", type=float, default=0.0, metavar="S",
                   help="clock offset of --speed, --rpm and --pulse-times, seconds: t_signal = t_speed + offset")
    g.add_argument("--pulses-per-rev", type=int, default=1, metavar="K",
                   help="tacho pulses per revolution, missing teeth included (60 for a 60-2 wheel)")
    g.add_argument("--missing-teeth", type=int, default=0, metavar="M",
                   help="teeth missing at the wheel's reference mark (2 for 60-2): the gap is found in every "
                        "revolution and is angle 0 (default: 0)")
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
    g2 = p.add_argument_group("signal conditioning (in this order, before the analysis)")
    g2.add_argument("--sensitivity", metavar="VALUE UNIT/EU",
                    help="transducer sensitivity, e.g. 100mV/g or '10.2 mV/(m/s^2)': the signal (volts) is "
                         "divided by it; the result's units are the unit after the slash (default: none)")
    g2.add_argument("--detrend", choices=("none", "constant", "linear"), default="none",
                    help="remove the signal's mean (constant) or least-squares line (linear)")
    g2.add_argument("--highpass-hz", type=float, metavar="F",
                    help="zero-phase high-pass at F Hz: Butterworth order 4 forward and backward, -6 dB at F, "
                         "within 0.4%% above 2 F; phases unchanged (default: none)")
    g.add_argument("--map", action="store_true", help="also compute the rpm-order map")
    g.add_argument("--map-resolution", type=float, default=0.125, metavar="R", help="order resolution of the map")
    g.add_argument("--map-bins", type=int, default=40, metavar="N", help="speed bins of the map")
    g.add_argument("--tracks", "--track-orders", dest="track_orders", metavar="O1,O2,...",
                   help="orders to track: amplitude and phase against speed and against time, on the map's "
                        "segments (default: none)")
    g.add_argument("--freq-map", action="store_true",
                   help="also compute the rpm-frequency (Campbell) map, as MATLAB's rpmfreqmap")
    g.add_argument("--freq-resolution", dest="freq_resolution_hz", type=float, metavar="HZ",
                   help="frequency resolution of the rpm-frequency map, Hz (default: 16 / the longest analysed "
                        "span's duration)")
    g.add_argument("--freq-max", dest="freq_max_hz", type=float, metavar="HZ",
                   help="highest frequency of the rpm-frequency map, Hz (default: --max-order x the top speed)")
    g.add_argument("--fixed-hz", metavar="F1,F2,...",
                   help="fixed-frequency lines (resonances: a 46 Hz plate mode), Hz: their ridges are looked for "
                        "on the rpm-frequency map (within 3 bins or 5 %%), marked on both maps, listed in the "
                        "result's freq_map.fixed_lines; implies --freq-map (default: none)")
    g.add_argument("--db-ref", type=float, metavar="REF",
                   help="amplitudes in dB re REF, in the signal's units (after --sensitivity): 20 log10(a / REF), "
                        "e.g. 1e-6 for dB re 1 micro-g (default: linear)")
    g.add_argument("--average", choices=("rms", "peak-hold"), default="rms",
                   help="how segments combine within a speed bin (maps, tracks vs speed) or --time-step window: "
                        "mean power or the largest")
    g.add_argument("--rpm-step", dest="map_rpm_step", type=float, metavar="RPM",
                   help="speed bins of the maps and tracks RPM wide, on multiples of RPM (default: --map-bins equal bins)")
    g.add_argument("--time-step", dest="track_time_step_s", type=float, metavar="S",
                   help="tracks vs time: combine the segments of each S-second window (as --average says) "
                        "(default: one point per segment)")
    g.add_argument("--waveform", dest="waveform_orders", metavar="O1,O2,...",
                   help="orders to reconstruct as time-domain waveforms, as MATLAB's orderwaveform; needs "
                        "--waveform-csv (default: none)")
    g.add_argument("--waveform-bandwidth", type=float, default=0.5, metavar="ORDERS",
                   help="full width of the band kept around each --waveform order, orders")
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
    g.add_argument("--waveform-csv", metavar="WAVE.csv",
                   help="the --waveform orders against time as a table: t_s, order_<O> per order, one row per "
                        "signal sample where every order is defined (default: none)")
    g.add_argument("--waterfall", metavar="WATERFALL.png",
                   help="the rpm-order map (and rpm-frequency map) as a waterfall; implies --map (default: none)")
    g.add_argument("--bode", metavar="BODE.png",
                   help="Bode plot of the --tracks orders: amplitude and phase against rpm (default: none)")
    g.add_argument("--polar", metavar="POLAR.png",
                   help="polar (Nyquist) plot of the --tracks orders: amplitude at its phase (default: none)")
    g.add_argument("--speed-csv", metavar="SPEED.csv",
                   help="the derived speed against time as a table, as MATLAB's tachorpm: t_s, rev_per_s, rpm "
                        "(the analysed shaft's, after --ratio) (default: none)")
    g.add_argument("--angle-out", metavar="ANGLE.npy|csv",
                   help="the angle-domain signal, rows of (angle rev, t s, x); .npy, else CSV (default: none)")
    g.add_argument("--quiet", action="store_true", help="no progress bar (shown on a terminal only, after 2 s)")
    p.set_defaults(func=run)
    return p


def _column(value: str | None) -> int | str | None:
    """A column flag's value: an int for digits (an index), else the name as given."""
    if value is None:
        return None
    v = value.strip()
    return int(v) if v.isdigit() else v


def _params(args):
    from engine.orders.models import IasSpeed, OrderParams, ProfileSpeed, PulseTimesSpeed, TachoSpeed

    if args.speed is not None:
        speed = IasSpeed(path=args.speed, time_offset_s=args.time_offset_s)
    elif args.rpm is not None:
        from engine.orders.io import read_speed_profile, split_file_column

        prof = read_speed_profile(*split_file_column(args.rpm))
        speed = ProfileSpeed(t_s=prof.t_s.tolist(), rev_per_s=prof.rev_per_s.tolist(),
                             time_offset_s=args.time_offset_s)
    elif args.pulse_times is not None:
        from engine.orders.io import read_pulse_times, split_file_column

        path, col = split_file_column(args.pulse_times)
        t, _ = read_pulse_times(path, _column(col))
        speed = PulseTimesSpeed(pulse_times_s=t.tolist(), pulses_per_rev=args.pulses_per_rev,
                                missing_teeth=args.missing_teeth, smooth_pulses=args.smooth_pulses,
                                time_offset_s=args.time_offset_s)
    else:
        speed = TachoSpeed(
            tacho_column=_column(args.tacho_column), pulses_per_rev=args.pulses_per_rev,
            missing_teeth=args.missing_teeth, trigger=args.trigger, hysteresis=args.hysteresis,
            smooth_pulses=args.smooth_pulses,
        )
    if args.missing_teeth and not isinstance(speed, (TachoSpeed, PulseTimesSpeed)):
        raise InputError("--missing-teeth: applies to a tacho (--tacho-column or --pulse-times)")
    track = _numbers(args.track_orders, "--tracks")
    if args.tracks_csv and not track:
        raise InputError("--tracks-csv: give the orders to track with --tracks O1,O2,...")
    for flag, value in (("--bode", args.bode), ("--polar", args.polar)):
        if value and not track:
            raise InputError(f"{flag}: give the orders to track with --tracks O1,O2,...")
    waveform = _numbers(args.waveform_orders, "--waveform")
    if bool(waveform) != bool(args.waveform_csv):
        raise InputError("--waveform-csv: give the orders with --waveform O1,O2,..." if args.waveform_csv else
                         "--waveform: give the table to write with --waveform-csv FILE")
    fixed = _numbers(args.fixed_hz, "--fixed-hz")
    # --column left out stays out of the model's fields_set: the job then picks the first signal column
    column = {}
    if args.column is not None:
        parts = [_column(v) for v in args.column.split(",")]
        if len(parts) > 1 and "" in parts:
            raise InputError(f"--column: an empty name in {args.column!r}")
        column = {"columns": parts} if len(parts) > 1 else {"column": parts[0]}
    return OrderParams(
        fs=args.fs, **column, time_column=_column(args.time_column), speed=speed, ratio=args.ratio,
        max_order=args.max_order, resolution=args.resolution, samples_per_rev=args.samples_per_rev,
        window=args.window, amplitude=args.amplitude, overlap=args.overlap, interpolation=args.interpolation,
        min_rev_per_s=args.min_rev_per_s, map=args.map or bool(args.waterfall), map_resolution=args.map_resolution,
        map_bins=args.map_bins, track_orders=track, tsa=args.tsa, average=args.average,
        map_rpm_step=args.map_rpm_step, track_time_step_s=args.track_time_step_s,
        freq_map=args.freq_map or bool(fixed), freq_resolution_hz=args.freq_resolution_hz,
        freq_max_hz=args.freq_max_hz, fixed_hz=fixed, db_ref=args.db_ref, sensitivity=args.sensitivity,
        detrend=args.detrend, highpass_hz=args.highpass_hz, waveform_orders=waveform,
        waveform_bandwidth=args.waveform_bandwidth,
    )


def _numbers(text: str | None, flag: str) -> list[float] | None:
    """A comma-separated list of numbers of ``flag`` (None when not given)."""
    if not text:
        return None
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{flag}: not a comma-separated list of numbers: {text!r}") from None
    if not all(np.isfinite(values)):
        raise InputError(f"{flag}: every value must be a finite number (not NaN or infinity): {text!r}")
    return values


def _validation_message(exc: ValidationError) -> str:
    e = exc.errors()[0]
    from .main import FLAGS

    names = [str(p) for p in e.get("loc", ()) if isinstance(p, str)]
    # the flag as this command spells it (--rpm-step for map_rpm_step), else the field's own name
    flag = FLAGS.get(names[-1], "--" + names[-1].replace("_", "-")).split()[0] if names else "parameters"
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
    speed = meta.get("speed") or {}
    if speed.get("source") == "tacho" and speed.get("input") != "pulse times":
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
    files = {"result": out, "plot": args.plot, "angle": args.angle_out, "tracks_csv": args.tracks_csv,
             "speed_csv": args.speed_csv, "waveform_csv": args.waveform_csv, "waterfall": args.waterfall,
             "bode": args.bode, "polar": args.polar}
    check_outputs(files)
    outputs = orders.OrderOutputs(**files)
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
    from .main import FLAGS

    for w in result.warnings:  # the engine's (max_order clamped, an option ignored, the rpm-frequency map's)
        param = w.split(":", 1)[0].split(" ", 1)[0]
        flag = "--max-order" if param == "max_order" else FLAGS.get(param, "").split(" ")[0]
        hint = f" (check {flag})" if flag else ""
        sys.stderr.write(f"ordertrack: warning: {w}{hint}\n")
    if to_stdout:
        sys.stdout.write(result.model_dump_json() + "\n")
    else:
        peaks = _top_orders(result)
        if result.channels:  # several columns: each one's top orders
            peaks = "; ".join(f"{key}: {_top_orders(result, spectrum=ch)}" for key, ch in result.channels.items())
        lines = ""
        if result.freq_map is not None and result.freq_map.fixed_lines:
            lines = ", fixed lines " + ", ".join(
                (f"{ln.freq_hz:.4g} Hz" if ln.freq_hz is not None else "none") +
                (f" (stated {ln.stated_hz:g})" if ln.stated_hz is not None else "")
                for ln in result.freq_map.fixed_lines)
        sys.stderr.write(
            f"orders: {result.revolutions:.1f} rev analysed, resolution {result.resolution_orders:.4g} orders, "
            f"top orders {peaks}{lines}; wrote "
            f"{', '.join(p for p in files.values() if p)}\n"
        )
    return 0


def _top_orders(result, n: int = 3, spectrum=None) -> str:
    """The ``n`` largest order peaks (of ``spectrum``, one of the result's ``channels``; default the
    result's own): DC left out, a window's shoulder lobes beside a peak too
    (:func:`engine.orders.spectrum.order_peaks`, main lobe from the result's window)."""
    from engine.orders.spectrum import main_lobe_half_width_bins, order_peaks

    from engine.orders.conditioning import from_db

    o = np.asarray(result.orders)
    a = np.asarray((spectrum or result).amplitude)
    # peaks are found on linear amplitudes (dB can be negative); shown as the result states them
    lin = from_db(a, result.db_ref, result.amplitude_kind) if result.amplitude_scale == "db" else a
    lobe = result.meta.get("main_lobe_half_width_bins") or main_lobe_half_width_bins(result.window)
    idx = order_peaks(o, lin, n, lobe_half_width_bins=lobe)
    return ", ".join(f"{o[k]:.3g} ({a[k]:.4g} {result.amplitude_unit})" for k in idx) or "none"
