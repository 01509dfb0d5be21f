"""Accuracy of the order-tracking engine against analytic truth (issue 4).

Signals at 51.2 kHz and 1 kHz: orders 1, 2.5, 7.3 (amplitudes 1, 0.5, 0.2)
locked to the shaft, a fixed 400 Hz line (amplitude 0.5) and white noise
(0.01 rms), under a linear and a quadratic run-up 10 -> 50 rev/s, a run-down
50 -> 10 and a fluctuating speed 30 +- 6 rev/s. Targets with flattop/rms:
every order peak within 0.5 x resolution of its true order, amplitude error
<= 0.5 %; the fixed line forms no order peak. Also printed: a plain FFT of
the same signals (orders smeared), the interpolation methods (amplitude error
and run time) beside the x15-upsample + linear reference, aliasing of a high
order / high-frequency line, the tacho path (jitter + a missed pulse), and
(issue 15) the phase: orders x = A cos(2 pi o theta + phi) with known phi, the
phase_deg of the spectrum and of the order tracks against phi (relative to
the speed source's angle zero; target <= 0.5 deg on clean synthetic orders), and the
Campbell (rpm-frequency) map's fixed line: a 46 Hz resonance driven by noise, its ridge's
position against 46 Hz (target <= 1 bin of the map), stated 2 Hz off and not stated.

    PYTHONPATH=. python bench/orders_accuracy.py [--duration 10]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.signal.windows import flattop

HERE = os.path.dirname(os.path.abspath(__file__))

from engine.orders.models import OrderParams  # noqa: E402
from engine.orders.analysis import order_spectrum, shaft_from_speed, shaft_from_tacho  # noqa: E402
from engine.synth.signals import DEFAULT_ORDERS, profile, render_tacho, synth_signal  # noqa: E402
from orders_speed import reference_order_spectrum  # noqa: E402

RMS = 1 / np.sqrt(2)
LINE_HZ, LINE_AMP = 400.0, 0.5


def true_shaft(prof):
    tk = np.linspace(0, prof.duration_s, 401)
    return shaft_from_speed(tk, prof.rev_per_s(tk))


def order_errors(orders, amp, resolution, truth=DEFAULT_ORDERS):
    """[(order found, position error in resolutions, amplitude error %)]."""
    o, a = np.asarray(orders), np.asarray(amp)
    out = []
    for ot, at in truth:
        sel = np.flatnonzero(np.abs(o - ot) <= 0.2)
        k = sel[np.argmax(a[sel])]
        out.append((o[k], (o[k] - ot) / resolution, 100 * (a[k] / (at * RMS) - 1)))
    return out


def away_max(orders, amp, resolution):
    o, a = np.asarray(orders), np.asarray(amp)
    away = np.all([np.abs(o - ot) > 6 * resolution for ot, _ in DEFAULT_ORDERS], axis=0) & (o > 0.2)
    return float(a[away].max())


def plain_fft(x, fs, prof):
    """Flattop rms spectrum in Hz: best peak in each order's swept band and at the line."""
    w = flattop(x.size, sym=False)
    spec = np.abs(np.fft.rfft(x * w)) * 2 / w.sum() * RMS
    f = np.fft.rfftfreq(x.size, 1 / fs)
    v = prof.rev_per_s(np.linspace(0, prof.duration_s, 1000))
    bands = [spec[(f >= o * v.min() - 1) & (f <= o * v.max() + 1)].max() / (a * RMS) for o, a in DEFAULT_ORDERS]
    line = spec[np.abs(f - LINE_HZ) < 2].max() / (LINE_AMP * RMS)
    return bands, line


PHASE_TARGET_DEG = 0.5


def _dphase(a, b):
    return (np.asarray(a, dtype=float) - np.asarray(b, dtype=float) + 180.0) % 360.0 - 180.0


def phased_signal(theta_rev, t_s, phases_deg, *, noise_rms=0.01, seed=0):
    """DEFAULT_ORDERS as cosines with the given phases (deg), the 400 Hz line and white noise."""
    rng = np.random.default_rng(seed)
    x = sum(a * np.cos(2 * np.pi * o * theta_rev + np.radians(ph)) for (o, a), ph in zip(DEFAULT_ORDERS, phases_deg))
    return x + LINE_AMP * np.sin(2 * np.pi * LINE_HZ * t_s) + noise_rms * rng.standard_normal(theta_rev.size)


def phase_errors(res, phases_deg, shift_deg=lambda o: 0.0):
    """Phase error (deg) of each of DEFAULT_ORDERS at its bin; NaN where the phase was withheld."""
    o = np.asarray(res.orders)
    out = []
    for (ot, _), ph in zip(DEFAULT_ORDERS, phases_deg):
        v = res.phase_deg[int(np.argmin(np.abs(o - ot)))]
        out.append(np.nan if v is None else float(_dphase(v, ph + shift_deg(ot))))
    return out


def phase_section(duration_s: float) -> bool:
    print("\n5. phase vs truth: orders 1, 2.5, 7.3 as A cos(2 pi o theta + phi), phi drawn per run, + the 400 Hz"
          " line (flattop, max order 10): phase_deg of the spectrum with 0.01 noise, of the order tracks vs time"
          " (one 8-rev segment each) without noise and with it (noise-limited: not a target)")
    worst, ok = 0.0, True
    rng = np.random.default_rng(15)
    for fs in (51200.0, 1000.0):
        for kind in ("const", "runup", "runup_quad", "rundown", "fluct"):
            prof = profile(kind, duration_s)
            t = np.arange(int(round(prof.duration_s * fs))) / fs
            phases = rng.uniform(-180.0, 180.0, len(DEFAULT_ORDERS))
            params = OrderParams(max_order=10, track_orders=[1, 2.5])
            tr_errs = []
            for noise in (0.0, 0.01):
                x = phased_signal(prof.angle_rev(t), t, phases, noise_rms=noise, seed=5)
                res = order_spectrum(x, fs, true_shaft(prof), params)
                tr = np.asarray(res.tracks.vs_time.phase_deg, dtype=float)
                tr_errs.append(max(float(np.nanmax(np.abs(_dphase(tr[i], phases[i])))) for i in range(2)))
            errs = phase_errors(res, phases)  # the noisy one
            row_ok = all(np.isfinite(errs)) and max(map(abs, errs)) <= PHASE_TARGET_DEG
            row_ok &= tr_errs[0] <= PHASE_TARGET_DEG
            worst = max(worst, max(map(abs, errs)), tr_errs[0])
            ok &= row_ok
            print(f"   {fs:7.0f} {kind:11s} spectrum phase error deg " + " ".join(f"{e:+.3f}" for e in errs)
                  + f" | tracks vs time (1, 2.5; {tr.shape[1]} segments) max {tr_errs[0]:.3f} clean, "
                  f"{tr_errs[1]:.3f} with noise" + ("" if row_ok else "   <-- FAIL"))
    fs, prof = 51200.0, profile("runup", duration_s)
    tach, t_rise = render_tacho(prof, fs, pulses_per_rev=2, jitter_s=5e-6, drop=(57,), seed=4)
    t = np.arange(tach.size) / fs
    phases = rng.uniform(-180.0, 180.0, len(DEFAULT_ORDERS))
    x = phased_signal(prof.angle_rev(t), t, phases, seed=6)
    res = order_spectrum(x, fs, shaft_from_tacho(tach, fs, pulses_per_rev=2), OrderParams(max_order=10))
    theta0 = float(prof.angle_rev(t_rise[0]))  # the tacho's zero: its first pulse
    errs = phase_errors(res, phases, shift_deg=lambda o: 360.0 * o * theta0)
    row_ok = all(np.isfinite(errs)) and max(map(abs, errs)) <= PHASE_TARGET_DEG
    worst, ok = max(worst, max(map(abs, errs))), ok and row_ok
    print(f"   tacho (2/rev, 5 us jitter, a missed pulse; zero = first pulse) phase error deg "
          + " ".join(f"{e:+.3f}" for e in errs) + ("" if row_ok else "   <-- FAIL"))
    print(f"   phase error max {worst:.3f} deg (spectrum, clean tracks, tacho; target <= {PHASE_TARGET_DEG} deg): "
          + ("met" if ok else "NOT met"))
    return ok


RESONANCE_HZ, RESONANCE_Q = 46.0, 30.0


def campbell_section(duration_s: float) -> bool:
    """The rpm-frequency map's fixed line: a plate mode at exactly 46 Hz (white noise through
    scipy's iirpeak, whose gain peaks at its w0), under the orders of the run-up, stated 2 Hz off
    (--fixed-hz 44) and not stated: its position against 46 Hz, in bins of the map."""
    from scipy import signal

    print(f"\n6. Campbell map: a {RESONANCE_HZ:g} Hz resonance (Q {RESONANCE_Q:g}, driven by white noise) under orders"
          " 1, 2.5, 7.3 of the linear run-up, 0.01 noise; fixed line stated at 44 Hz and unstated; position error"
          " in map bins (target <= 1 bin), over 5 noise seeds per row")
    ok, worst = True, 0.0
    for fs in (51200.0, 4000.0):
        prof = profile("runup", duration_s)
        t = np.arange(int(round(prof.duration_s * fs))) / fs
        b, a = signal.iirpeak(RESONANCE_HZ, RESONANCE_Q, fs)
        for window in ("flattop", "hann"):
            stated, unstated, df, extra = [], [], None, 0
            for seed in range(5):
                _, x = synth_signal(prof, fs, fixed_hz=None, noise_rms=0.01, seed=seed)
                x = x + signal.lfilter(b, a, np.random.default_rng(100 + seed).standard_normal(t.size))
                for fixed, out in (([44.0], stated), (None, unstated)):
                    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10, window=window,
                                                                              freq_map=True, fixed_hz=fixed))
                    fm = res.freq_map
                    df = fm.resolution_hz
                    near = [ln.freq_hz for ln in fm.fixed_lines if ln.freq_hz is not None
                            and abs(ln.freq_hz - RESONANCE_HZ) < 5 * df]
                    out.append((near[0] - RESONANCE_HZ) / df if near else np.nan)
                    extra += sum(1 for ln in fm.fixed_lines if ln.freq_hz is not None
                                 and abs(ln.freq_hz - RESONANCE_HZ) >= 5 * df)
            errs = np.abs(np.r_[stated, unstated])
            row_ok = bool(np.all(np.isfinite(errs)) and errs.max() <= 1.0)
            worst = max(worst, float(np.nanmax(errs)))
            ok &= row_ok
            print(f"   {fs:7.0f} {window:8s} bin {df:.3f} Hz | stated 44: " + " ".join(f"{e:+.2f}" for e in stated)
                  + " | unstated: " + " ".join(f"{e:+.2f}" for e in unstated)
                  + f" | other lines listed {extra}" + ("" if row_ok else "   <-- FAIL"))
    print(f"   fixed line position error max {worst:.2f} bins (target <= 1 bin): " + ("met" if ok else "NOT met"))
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args(argv)
    all_ok = True

    print("1. order spectrum vs truth (flattop, rms, max order 10; cubic interpolation)")
    print(f"{'fs Hz':>7s} {'profile':11s} {'res':>7s} {'seg rev':>7s} | "
          + " | ".join(f"order {o:g}: dpos/res  damp %" for o, _ in DEFAULT_ORDERS)
          + " | line max in orders % | plain FFT peak % (1/2.5/7.3; line)")
    for fs in (51200.0, 1000.0):
        for kind in ("runup", "runup_quad", "rundown", "fluct"):
            prof = profile(kind, args.duration)
            _, x = synth_signal(prof, fs, fixed_hz=LINE_HZ, fixed_amp=LINE_AMP, noise_rms=0.01, seed=1)
            res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10))
            errs = order_errors(res.orders, res.amplitude, res.resolution_orders)
            ok = all(abs(p) <= 0.5 + 1e-6 and abs(e) <= 0.5 for _, p, e in errs)
            line = away_max(res.orders, res.amplitude, res.resolution_orders) / (LINE_AMP * RMS)
            bands, fft_line = plain_fft(x, fs, prof)
            all_ok &= ok
            print(f"{fs:7.0f} {kind:11s} {res.resolution_orders:7.4f} {res.meta['revolutions_per_segment']:7d} | "
                  + " | ".join(f"{p:+17.2f}  {e:+6.3f}" for _, p, e in errs)
                  + f" | {100 * line:20.1f} | " + "/".join(f"{100 * b:.0f}" for b in bands)
                  + f"; {100 * fft_line:.0f}" + ("" if ok else "   <-- FAIL"))
    print("   (line max in orders: largest non-order amplitude relative to the 400 Hz line's rms --"
          " smeared, no peak; plain FFT: the orders' best peak in Hz relative to their rms -- smeared,"
          " while the fixed line keeps ~100 %)")

    print("\n2. interpolation methods (51.2 kHz linear run-up, max order 10; amplitude error %, time)")
    fs = 51200.0
    prof = profile("runup", args.duration)
    _, x = synth_signal(prof, fs, fixed_hz=LINE_HZ, fixed_amp=LINE_AMP, noise_rms=0.01, seed=2)
    shaft = true_shaft(prof)
    r_seg = None
    for method in ("cubic", "linear", "sinc"):
        t = time.perf_counter()
        res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, interpolation=method))
        dt = time.perf_counter() - t
        r_seg = res.meta["revolutions_per_segment"]
        errs = order_errors(res.orders, res.amplitude, res.resolution_orders)
        print(f"   {method:28s} " + "  ".join(f"{o:g}: {e:+7.3f}" for (o, _), (_, _, e) in zip(DEFAULT_ORDERS, errs))
              + f"   {dt * 1e3:8.1f} ms")
    t = time.perf_counter()
    o_ref, a_ref = reference_order_spectrum(x, fs, shaft, max_order=10, revs_per_segment=r_seg)
    dt = time.perf_counter() - t
    errs = order_errors(o_ref, a_ref, 1 / r_seg)
    print(f"   {'reference x15 + linear':28s} " + "  ".join(f"{o:g}: {e:+7.3f}" for (o, _), (_, _, e) in zip(DEFAULT_ORDERS, errs))
          + f"   {dt * 1e3:8.1f} ms")

    print("\n3. aliasing: + order 45 (amplitude 1) and a 2 kHz line (amplitude 1); 26 samples/rev (max order 10)")
    _, x = synth_signal(prof, fs, fixed_hz=2000.0, fixed_amp=1.0, extra_orders=((45.0, 1.0),), noise_rms=0.01, seed=3)
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10))
    o_ref, a_ref = reference_order_spectrum(x, fs, shaft, max_order=10, revs_per_segment=res.meta["revolutions_per_segment"])
    ours = away_max(res.orders, res.amplitude, res.resolution_orders)
    ref = away_max(o_ref, a_ref, res.resolution_orders)
    errs = order_errors(res.orders, res.amplitude, res.resolution_orders)
    ok = ours < 1e-3 and all(abs(e) <= 0.5 for _, _, e in errs)
    all_ok &= ok
    print(f"   largest spurious order peak (rms): engine {ours:.2e}, reference {ref:.2e}; engine order errors % "
          + " ".join(f"{e:+.3f}" for _, _, e in errs) + ("" if ok else "   <-- FAIL"))

    print("\n4. tacho: 2 pulses/rev rendered from the true angle, 5 us jitter, pulse 57 missed (51.2 kHz run-up)")
    tach, _ = render_tacho(prof, fs, pulses_per_rev=2, jitter_s=5e-6, drop=(57,), seed=4)
    _, x = synth_signal(prof, fs, fixed_hz=LINE_HZ, fixed_amp=LINE_AMP, noise_rms=0.01, seed=4)
    for sm in (None, 0):
        sh = shaft_from_tacho(tach, fs, pulses_per_rev=2, smooth_pulses=sm)
        tg = np.linspace(sh.t_start_s, sh.t_end_s, 20000)
        err = sh.rev_per_s(tg) / prof.rev_per_s(tg) - 1
        res = order_spectrum(x, fs, sh, OrderParams(max_order=10))
        errs = order_errors(res.orders, res.amplitude, res.resolution_orders)
        label = "default LSQ spline (knot/4 pulses)" if sm is None else "interpolating spline"
        ok = np.abs(err).max() < 0.002 if sm is None else True
        all_ok &= ok and all(abs(e) <= 0.5 for _, _, e in errs)
        print(f"   {label:36s} missed {sh.info['n_missed']} extra {sh.info['n_extra']}: speed error max {100 * np.abs(err).max():.3f} % "
              f"rms {100 * np.sqrt(np.mean(err**2)):.3f} %; order amplitude errors % "
              + " ".join(f"{e:+.3f}" for _, _, e in errs))

    all_ok &= phase_section(args.duration)
    all_ok &= campbell_section(args.duration)

    print(f"\nall targets {'met' if all_ok else 'NOT met'}")
    return 0 if all_ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
