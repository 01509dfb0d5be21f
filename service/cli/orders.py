"""``ordertrack orders``: order spectrum of a vibration signal.

    ordertrack orders SIGNAL [--fs HZ] [--column N]
        (--speed RESULT.json [--time-offset-s S] | --rpm PROFILE.csv
         | --tacho-column N [--pulses-per-rev K] [--trigger V])
        [--ratio R] [--max-order O] [--resolution R]
        [--window flattop|hann|rect] [--amplitude rms|peak|power]
        [--map] [--out SPECTRUM.json] [--plot SPECTRUM.png]

Columns are 0-based. Without ``--out`` the result JSON goes to stdout.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from pydantic import ValidationError

from engine.errors import InputError


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "orders",
        help="order spectrum (computed order tracking) of a signal",
        description="Resample a signal at uniform shaft angle and return its order spectrum.",
    )
    p.add_argument("signal", metavar="SIGNAL", help="WAV, CSV/TXT or NPY file")
    p.add_argument("--fs", type=float, help="sample rate, Hz (required unless WAV)")
    p.add_argument("--column", type=int, default=0, help="0-based signal column (default 0)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--speed", metavar="RESULT.json", help="video tracking result (ias series)")
    src.add_argument("--rpm", metavar="PROFILE.csv", help="speed profile: time s, speed rpm (optional header)")
    src.add_argument("--tacho-column", type=int, metavar="N", help="0-based column of a tacho signal in SIGNAL")
    p.add_argument("--time-offset-s", type=float, default=0.0, help="t_signal = t_speed + offset (--speed, --rpm)")
    p.add_argument("--pulses-per-rev", type=int, default=1, help="tacho pulses per revolution (default 1)")
    p.add_argument("--trigger", type=float, help="tacho trigger level (default mid-range)")
    p.add_argument("--hysteresis", type=float, help="tacho hysteresis width (default 20%% of the range)")
    p.add_argument("--smooth-pulses", type=int, help="tacho: spline knot every N pulses (default max(4, K); 0: interpolate)")
    p.add_argument("--ratio", type=float, default=1.0, help="speed-source shaft to analysed shaft ratio")
    p.add_argument("--max-order", type=float, default=20.0, help="highest order (default 20)")
    p.add_argument("--resolution", type=float, help="order resolution (default 0.01 or what the length allows)")
    p.add_argument("--samples-per-rev", type=int, help="angle-domain samples per revolution (default 2.56 x max order)")
    p.add_argument("--window", choices=("flattop", "hann", "rect"), default="flattop")
    p.add_argument("--amplitude", choices=("rms", "peak", "power"), default="rms")
    p.add_argument("--overlap", type=float, default=0.5, help="segment overlap fraction (default 0.5)")
    p.add_argument("--interpolation", choices=("cubic", "linear", "sinc"), default="cubic")
    p.add_argument("--min-rev-per-s", type=float, help="skip spans at or below this speed (default 2%% of peak)")
    p.add_argument("--map", action="store_true", help="also compute the rpm-order map")
    p.add_argument("--map-resolution", type=float, default=0.125, help="order resolution of the map (default 0.125)")
    p.add_argument("--map-bins", type=int, default=40, help="speed bins of the map (default 40)")
    p.add_argument("--track-orders", metavar="O1,O2,...", help="orders to track versus speed")
    p.add_argument("--tsa", action="store_true", help="also return the time-synchronous average")
    p.add_argument("--out", metavar="SPECTRUM.json", help="write the result here (default stdout)")
    p.add_argument("--plot", metavar="SPECTRUM.png", help="plot the spectrum (and map)")
    p.add_argument("--angle-out", metavar="ANGLE.npy|csv", help="write the angle-domain signal (angle rev, t s, x)")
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
            raise InputError(f"--track-orders: not a comma-separated list of numbers: {args.track_orders!r}") from None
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


def run(args) -> int:
    from ..jobs import orders

    try:
        params = _params(args)
    except ValidationError as exc:
        raise InputError(_validation_message(exc)) from None
    outputs = orders.OrderOutputs(result=args.out, plot=args.plot, angle=args.angle_out)
    result = orders.run(args.signal, params, outputs, signal_name=os.path.basename(args.signal)).result
    if not args.out:
        sys.stdout.write(result.model_dump_json() + "\n")
    else:
        peaks = _top_orders(result)
        sys.stderr.write(
            f"orders: {result.revolutions:.1f} rev analysed, resolution {result.resolution_orders:.4g} orders, "
            f"top orders {peaks}\n"
        )
    return 0


def _top_orders(result, n: int = 3) -> str:
    o = np.asarray(result.orders)
    a = np.asarray(result.amplitude)
    keep = o >= 0.5
    o, a = o[keep], a[keep]
    idx = []
    for k in np.argsort(a)[::-1]:
        if all(abs(o[k] - o[j]) > 0.2 for j in idx):
            idx.append(k)
        if len(idx) == n:
            break
    return ", ".join(f"{o[k]:.3g} ({a[k]:.3g} {result.amplitude_kind})" for k in idx)
