"""Throughput of the order-tracking engine (issue 4).

A 60 s, 51.2 kHz run-up (10 -> 50 rev/s) with orders 1, 2.5, 7.3, a fixed
line and noise; times the order spectrum and the spectrum + rpm-order map,
and, in the same run, a straightforward reference implementation in the
manner of MATLAB's ``orderspectrum`` (upsample x15, linear interpolation at
uniform angle, no angle-domain anti-aliasing), and prints samples/s and the
ratio.

    PYTHONPATH=. python bench/orders_speed.py [--repeat 3] [--duration 60]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy import signal


from engine.orders.models import OrderParams  # noqa: E402
from engine.orders.analysis import order_spectrum, shaft_from_speed  # noqa: E402
from engine.orders.resample import default_samples_per_rev  # noqa: E402
from engine.orders.spectrum import averaged_order_spectrum, segment_power  # noqa: E402
from engine.synth.signals import profile, synth_signal  # noqa: E402


def reference_order_spectrum(
    x: np.ndarray,
    fs_hz: float,
    shaft,
    *,
    max_order: float,
    revs_per_segment: int,
    window: str = "flattop",
    up: int = 15,
    overlap: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Reference COT: band-limited x``up`` upsampling of the whole signal
    (polyphase, ``resample_poly``), the angle at every upsampled instant,
    linear interpolation at uniform angle (2.56 x max_order samples/rev), then
    the same averaged spectrum. No angle-domain anti-aliasing filter.

    Returns orders and rms amplitude (orders <= max_order).
    """
    spr = default_samples_per_rev(max_order)
    t0, t1 = max(0.0, shaft.t_start_s), min((x.size - 1) / fs_hz, shaft.t_end_s)
    xu = signal.resample_poly(x, up, 1)
    tu = np.arange(xu.size) / (fs_hz * up)
    keep = (tu >= t0) & (tu <= t1)
    tu, xu = tu[keep], xu[keep]
    th = shaft.angle_rev(tu)
    phi = np.arange(np.ceil(th[0] * spr), np.floor(th[-1] * spr)) / spr
    xa = np.interp(phi, th, xu)
    t_a = np.interp(phi, th, tu)
    n_bins = int(np.floor(max_order * revs_per_segment + 1e-9)) + 1
    segs = segment_power([(xa, t_a)], spr, revs_per_segment, overlap=overlap, window_name=window, max_bins=n_bins)
    return averaged_order_spectrum(segs, "rms")


def _best(fn, repeat: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--max-order", type=float, default=20.0)
    args = ap.parse_args(argv)

    fs = 51200.0
    prof = profile("runup", args.duration)
    t_gen = time.perf_counter()
    _, x = synth_signal(prof, fs, fixed_hz=400.0, seed=0)
    tk = np.linspace(0, prof.duration_s, 601)
    shaft = shaft_from_speed(tk, prof.rev_per_s(tk))
    n = x.size
    print(f"signal: {args.duration:g} s at {fs:g} Hz = {n / 1e6:.2f} M samples, run-up 10 -> 50 rev/s "
          f"(generated in {time.perf_counter() - t_gen:.1f} s)")
    print(f"max order {args.max_order:g}, flattop/rms, best of {args.repeat}")

    params = OrderParams(max_order=args.max_order)
    t_spec, res = _best(lambda: order_spectrum(x, fs, shaft, params), args.repeat)
    t_map, res_map = _best(
        lambda: order_spectrum(x, fs, shaft, params.model_copy(update={"map": True})), args.repeat
    )
    r_seg = res.meta["revolutions_per_segment"]
    t_ref, (o_ref, a_ref) = _best(
        lambda: reference_order_spectrum(x, fs, shaft, max_order=res.meta["max_order"], revs_per_segment=r_seg),
        max(1, min(args.repeat, 2)),
    )

    def amp_at(orders, amp, o):
        sel = np.abs(np.asarray(orders) - o) < 0.1
        return float(np.max(np.asarray(amp)[sel]))

    print(f"{'method':34s} {'time s':>8s} {'M samples/s':>12s} {'x ref':>7s}   amplitude error % (orders 1 / 2.5 / 7.3)")
    rows = [
        ("engine: spectrum", t_spec, res.orders, res.amplitude),
        ("engine: spectrum + rpm-order map", t_map, res_map.orders, res_map.amplitude),
        ("reference: x15 upsample + linear", t_ref, o_ref, a_ref),
    ]
    for name, t, o, a in rows:
        errs = [100 * (amp_at(o, a, oo) / (A / np.sqrt(2)) - 1) for oo, A in ((1.0, 1.0), (2.5, 0.5), (7.3, 0.2))]
        print(f"{name:34s} {t:8.3f} {n / t / 1e6:12.1f} {t_ref / t:7.1f}   " + " / ".join(f"{e:+.3f}" for e in errs))
    ok = n / t_spec >= 10e6
    print(f"target >= 10 M samples/s for the spectrum: {'met' if ok else 'NOT met'} ({n / t_spec / 1e6:.1f} M samples/s); "
          f"map: {res_map.map and len(res_map.map.rev_per_s)} speed bins x {res_map.map and len(res_map.map.orders)} orders")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
