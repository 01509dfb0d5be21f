"""Phase, order tracks vs time and speed, any get_window window, top orders and the max_order clamp
(issue 15), against analytic truth.

Every signal is synthesised from a speed profile with a closed-form angle theta(t) (rev) as
x(t) = sum A_o cos(2 pi o theta(t) + phi_o): the order spectrum must read A_o (peak scaling) and
phase phi_o (cosine phase, degrees) at order o, relative to shaft angle 0 of the speed source.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from engine.errors import BadParameter
from engine.orders.analysis import order_spectrum, shaft_from_speed, shaft_from_tacho
from engine.orders.models import OrderParams, OrderSpectrumResult
from engine.orders.spectrum import (
    main_lobe_half_width_bins,
    order_peaks,
    parse_window,
    phase_deg,
    segment_power,
    window,
)
from engine.synth.signals import Profile, profile, render_tacho

#: order -> (peak amplitude, phase deg); phases near +-180 exercise the wrap
TRUTH = {1.0: (1.0, 37.0), 2.5: (0.5, -179.7), 4.0: (0.3, 179.6)}
PHASE_TOL_DEG = 0.5


def true_shaft(prof, n_knots: int = 201):
    tk = np.linspace(0, prof.duration_s, n_knots)
    return shaft_from_speed(tk, prof.rev_per_s(tk))


def synth(theta_rev: np.ndarray, truth=TRUTH, noise_rms: float = 0.0, seed: int = 0) -> np.ndarray:
    x = sum(a * np.cos(2 * np.pi * o * theta_rev + np.radians(ph)) for o, (a, ph) in truth.items())
    return x + noise_rms * np.random.default_rng(seed).standard_normal(theta_rev.size)


def dphase(a, b) -> np.ndarray:
    """a - b wrapped to [-180, 180), degrees."""
    return (np.asarray(a, dtype=float) - np.asarray(b, dtype=float) + 180.0) % 360.0 - 180.0


def at_order(res: OrderSpectrumResult, order: float) -> tuple[float, float | None]:
    k = int(np.argmin(np.abs(np.asarray(res.orders) - order)))
    assert abs(res.orders[k] - order) < 1e-9, "test orders must sit on a bin"
    return res.amplitude[k], res.phase_deg[k]


def check_truth(res: OrderSpectrumResult, truth=TRUTH, amp_tol: float = 0.003, shift_deg=lambda o: 0.0):
    for o, (a, ph) in truth.items():
        amp, phase = at_order(res, o)
        assert amp == pytest.approx(a, rel=amp_tol), (o, amp, a)
        assert phase is not None, o
        assert abs(dphase(phase, ph + shift_deg(o))) <= PHASE_TOL_DEG, (o, phase, ph + shift_deg(o))


# --- phase of the averaged spectrum ------------------------------------------------------------

@pytest.mark.parametrize("kind", ["const", "runup", "runup_quad", "rundown", "fluct"])
@pytest.mark.parametrize("fs", [8000.0, 1000.0])
def test_phase_and_amplitude_constant_and_varying_speed(kind, fs):
    prof = profile(kind, 6.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    x = synth(prof.angle_rev(t), noise_rms=0.01, seed=1)
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10, amplitude="peak"))
    assert len(res.phase_deg) == len(res.amplitude)
    check_truth(res)
    assert all(v is None or -180.0 < v <= 180.0 for v in res.phase_deg)
    assert "profile" in res.meta["phase_reference"]


def test_phase_is_per_amplitude_kind_the_same_and_rms_reads_a_over_sqrt2():
    prof = profile("runup", 4.0)
    fs = 4000.0
    t = np.arange(int(fs * prof.duration_s)) / fs
    x = synth(prof.angle_rev(t))
    shaft = true_shaft(prof)
    rms = order_spectrum(x, fs, shaft, OrderParams(max_order=10))
    check_truth(rms, truth={o: (a / np.sqrt(2), ph) for o, (a, ph) in TRUTH.items()})
    power = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="power"))
    assert power.phase_deg == rms.phase_deg


def test_phase_is_relative_to_the_tacho_zero():
    """Tacho pulses at theta = 0.25 + k rev: the first pulse is the zero, so every order's phase
    moves by 360 o theta_pulse0 from its phase at theta = 0."""
    fs, prof = 20000.0, profile("runup", 5.0)
    tach, t_rise = render_tacho(prof, fs, pulses_per_rev=1, seed=2)
    t = np.arange(tach.size) / fs
    x = synth(prof.angle_rev(t), noise_rms=0.01, seed=2)
    data = np.c_[x, tach]
    shaft = shaft_from_tacho(data[:, 1], fs, 1)
    theta0 = float(prof.angle_rev(t_rise[0]))  # the true angle at the first pulse
    assert theta0 == pytest.approx(0.25, abs=1e-3)
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="peak"))
    assert res.speed_source == "tacho" and "tacho pulse" in res.meta["phase_reference"]
    check_truth(res, shift_deg=lambda o: 360.0 * o * theta0)


def test_phase_survives_a_stop_between_two_runs():
    """Two runs (the shaft stops in between): their segments start at unrelated angles, and the
    coherent average over both must still give each order's phase."""
    fs = 4000.0
    tk = np.array([0.0, 3.0, 3.5, 4.5, 5.0, 8.0])
    shaft = shaft_from_speed(tk, [25.0, 25.0, 0.0, 0.0, 25.0, 25.0], method="linear")
    t = np.arange(int(fs * 8.0)) / fs
    x = synth(shaft.angle_rev(t), noise_rms=0.01, seed=3)
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="peak", resolution=0.1))
    assert len(res.meta["analysed_spans_s"]) == 2
    check_truth(res)


def test_phase_undefined_where_nothing_is_locked_to_the_shaft():
    """Noise bins and a fixed-frequency line sweeping through the orders get no phase (None, JSON
    null): nothing there is locked to the shaft."""
    fs, prof = 8000.0, profile("runup", 6.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    sweep = 0.8 * np.cos(2 * np.pi * 300.0 * t)  # a fixed line: orders 30 -> 6 in the 10 -> 50 rev/s run-up
    x = synth(prof.angle_rev(t), noise_rms=0.05, seed=4) + sweep
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10, amplitude="peak"))
    check_truth(res, amp_tol=0.01)
    o, ph = np.asarray(res.orders), res.phase_deg
    res_o = res.resolution_orders
    away = np.all([np.abs(o - oo) > 6 * res_o for oo in TRUTH], axis=0) & (o > 0)
    undefined = np.array([v is None for v in ph])
    assert undefined[away].mean() > 0.99, undefined[away].mean()
    swept = away & (o > 6.5)
    a = np.asarray(res.amplitude)
    assert a[swept].mean() > 10 * a[away & (o < 5.5)].mean()  # the line is there, in amplitude...
    assert undefined[swept].all()  # ... but not locked to the shaft
    # JSON: null, never NaN
    text = res.model_dump_json()
    assert "NaN" not in text and json.loads(text)["phase_deg"].count(None) == int(undefined.sum())


def test_phase_deg_wraps_to_half_open_interval():
    z = np.exp(1j * np.radians([0.0, 90.0, 180.0, -180.0, 270.0, -90.0]))
    got = phase_deg(z)
    np.testing.assert_allclose(got, [0.0, 90.0, 180.0, 180.0, -90.0, -90.0], atol=1e-9)
    assert phase_deg(-1 - 0j) == 180.0 and phase_deg(complex(-1, -0.0)) == 180.0


# --- windows -----------------------------------------------------------------------------------

@pytest.mark.parametrize("name, canonical", [
    ("kaiser:8.6", "kaiser:8.6"), ("chebwin:100", "chebwin:100"), ("Kaiser: 14", "kaiser:14"),
    ("blackmanharris", "blackmanharris"), ("tukey:0.25", "tukey:0.25"), ("hann", "hann"),
])
def test_any_get_window_window_reads_the_amplitude(name, canonical):
    """On-bin orders read their amplitude and phase with any window (coherent gain correction)."""
    fs, prof = 8000.0, profile("const", 4.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    x = synth(prof.angle_rev(t))
    for kind, scale in (("peak", 1.0), ("rms", 1 / np.sqrt(2))):
        res = order_spectrum(x, fs, true_shaft(prof),
                             OrderParams(max_order=10, resolution=0.1, window=name, amplitude=kind))
        assert res.window == canonical
        check_truth(res, truth={o: (a * scale, ph) for o, (a, ph) in TRUTH.items()}, amp_tol=0.001)


def test_window_enbw_and_main_lobe_follow_the_window():
    from scipy.signal import get_window

    for name, spec in (("kaiser:8.6", ("kaiser", 8.6)), ("chebwin:100", ("chebwin", 100.0)), ("rect", "boxcar")):
        np.testing.assert_array_equal(window(name, 256), get_window(spec, 256, fftbins=True))
    assert main_lobe_half_width_bins("flattop") == pytest.approx(5.0, abs=0.05)
    assert main_lobe_half_width_bins("hann") == pytest.approx(2.0, abs=0.05)
    assert main_lobe_half_width_bins("rect") == pytest.approx(1.0, abs=0.05)
    # kaiser: first null at sqrt(1 + (beta / pi)^2) bins
    assert main_lobe_half_width_bins("kaiser:8.6") == pytest.approx(np.hypot(1, 8.6 / np.pi), abs=0.05)
    prof = profile("const", 3.0)
    t = np.arange(12000) / 4000.0
    res = order_spectrum(synth(prof.angle_rev(t)), 4000.0, true_shaft(prof),
                         OrderParams(max_order=10, window="kaiser:8.6"))
    w = window("kaiser:8.6", 1000)
    assert res.meta["enbw_bins"] == pytest.approx(w.size * np.sum(w**2) / np.sum(w) ** 2, rel=1e-3)


@pytest.mark.parametrize("bad, needle", [
    ("kaiser", "needs a parameter"), ("nope", "not a scipy.signal.get_window window"),
    ("kaiser:x", "must be numbers"), ("hann:1:2:3", "parameters"),
])
def test_bad_window_names_the_parameter(bad, needle):
    with pytest.raises(BadParameter) as exc:
        parse_window(bad)
    assert exc.value.param == "window" and needle in str(exc.value) and str(exc.value).startswith("window:")
    with pytest.raises(BadParameter):
        segment_power([(np.zeros(640), np.arange(640.0))], 64, 4, window_name=bad)
    with pytest.raises(ValidationError) as vexc:
        OrderParams(window=bad)
    assert vexc.value.errors()[0]["loc"] == ("window",) and needle in str(vexc.value)


# --- order tracks vs time and vs speed ---------------------------------------------------------

def test_tracks_vs_time_and_speed_amplitude_and_phase():
    """Order 1 grows linearly in time (1 -> 1.5), order 4 is constant: the time tracks follow
    A(t) at each segment's middle, the speed tracks A at that speed, and both give the phase."""
    fs, prof = 8000.0, profile("runup", 6.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    th = prof.angle_rev(t)
    a1 = lambda tt: 1.0 + 0.5 * tt / prof.duration_s  # noqa: E731
    ph1, a4, ph4 = -150.0, 0.3, 75.0
    x = a1(t) * np.cos(2 * np.pi * th + np.radians(ph1)) + a4 * np.cos(2 * np.pi * 4 * th + np.radians(ph4))
    # single 8-rev segments: noise of 0.01 rms would move order 4 by ~0.5 %
    x += 0.003 * np.random.default_rng(5).standard_normal(t.size)
    res = order_spectrum(x, fs, true_shaft(prof),
                         OrderParams(max_order=10, amplitude="peak", track_orders=[1, 4], map_bins=8))
    tr = res.tracks
    vt = tr.vs_time
    ts, v = np.asarray(vt.t_s), np.asarray(vt.rev_per_s)
    assert ts.size > 30 and np.all(np.diff(ts) > 0)
    np.testing.assert_allclose(v, prof.rev_per_s(ts), rtol=0.003)
    amp = np.asarray(vt.amplitude, dtype=float)
    ph = np.asarray(vt.phase_deg, dtype=float)
    np.testing.assert_allclose(amp[0], a1(ts), rtol=0.005)
    np.testing.assert_allclose(amp[1], a4, rtol=0.005)
    assert np.abs(dphase(ph[0], ph1)).max() <= PHASE_TOL_DEG
    assert np.abs(dphase(ph[1], ph4)).max() <= PHASE_TOL_DEG
    # versus speed: the map's bins; order 1's amplitude at the time that speed is reached
    vs = np.asarray(tr.rev_per_s)
    t_at = (vs - prof.v0) / (prof.v1 - prof.v0) * prof.duration_s
    np.testing.assert_allclose(np.asarray(tr.amplitude)[0], a1(t_at), rtol=0.01)
    phs = np.asarray(tr.phase_deg, dtype=float)
    assert phs.shape == (2, vs.size)
    assert np.abs(dphase(phs[0], ph1)).max() <= PHASE_TOL_DEG
    assert np.abs(dphase(phs[1], ph4)).max() <= PHASE_TOL_DEG
    again = OrderSpectrumResult.model_validate_json(res.model_dump_json())
    assert again.tracks.vs_time.phase_deg == vt.phase_deg


def test_track_phase_follows_a_drifting_phase_and_is_null_without_the_order():
    """Order 2's phase turns by 90 deg over the record: the time track follows it; order 3, absent,
    has no phase anywhere."""
    fs, prof = 8000.0, profile("fluct", 6.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    drift = lambda tt: 20.0 + 90.0 * tt / prof.duration_s  # noqa: E731
    x = np.cos(2 * np.pi * 2 * prof.angle_rev(t) + np.radians(drift(t)))
    x += 0.01 * np.random.default_rng(6).standard_normal(t.size)
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10, amplitude="peak", track_orders=[2, 3]))
    vt = res.tracks.vs_time
    ts = np.asarray(vt.t_s)
    ph = np.asarray(vt.phase_deg[0], dtype=float)
    # the segment (8 rev, ~0.27 s) averages the drift (15 deg/s) about its middle
    assert np.abs(dphase(ph, drift(ts))).max() <= 1.0
    assert all(p is None for p in vt.phase_deg[1])


# --- top orders, max_order clamp ---------------------------------------------------------------

def test_order_peaks_skip_dc_and_shoulder_lobes():
    """Flattop at resolution 0.125: its main lobe is +-5 bins = +-0.625 orders; a 0.2-order
    separation (the old rule) lists the shoulders of order 2 as orders of their own."""
    fs, prof = 4000.0, profile("runup", 4.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    truth = {2.0: (1.0, 0.0), 5.0: (0.5, 0.0), 8.0: (0.3, 0.0)}
    x = 3.0 + synth(prof.angle_rev(t), truth=truth, noise_rms=0.01, seed=7)  # DC larger than every order
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10, resolution=0.125))
    lobe = res.meta["main_lobe_half_width_bins"]
    assert lobe == pytest.approx(5.0, abs=0.05)
    idx = order_peaks(res.orders, res.amplitude, 3, lobe_half_width_bins=lobe)
    assert [res.orders[k] for k in idx] == [2.0, 5.0, 8.0]
    # the same spectrum, without the main-lobe rule: a shoulder of order 2 outranks order 5
    o, a = np.asarray(res.orders), np.asarray(res.amplitude)
    assert a[np.abs(o - 2.25) < 1e-9][0] > a[np.abs(o - 5.0) < 1e-9][0]


def test_order_peaks_list_an_order_inside_dcs_main_lobe():
    """At a coarse resolution (1/3 order, flattop: DC's main lobe reaches 1.67 orders) order 1 lies
    inside DC's lobe; it is still the top order (a short record, as the README's 4 s walk-through
    gives). (With an offset as well, the two lobes add up to a maximum between them: at that
    resolution they cannot be told apart.)"""
    fs, prof = 4000.0, profile("const", 4.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    truth = {1.0: (1.0, 0.0), 6.0: (0.5, 0.0)}
    for offset in (0.0,):
        x = offset + synth(prof.angle_rev(t), truth=truth, noise_rms=0.001, seed=8)
        res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10, resolution=1 / 3))
        lobe = res.meta["main_lobe_half_width_bins"]
        assert lobe * res.resolution_orders > 1.0  # order 1 is inside DC's main lobe
        idx = order_peaks(res.orders, res.amplitude, 2, lobe_half_width_bins=lobe)
        assert [round(res.orders[k], 6) for k in idx] == [1.0, 6.0], (offset, [res.orders[k] for k in idx])


def test_max_order_clamped_with_warning():
    fs, prof = 1000.0, profile("const", 4.0)  # 30 rev/s: fs allows 0.8 * 500 / 30 = 13.3 orders
    t = np.arange(int(fs * prof.duration_s)) / fs
    x = synth(prof.angle_rev(t))
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=50))
    limit = 0.8 * 0.5 * fs / 30.0
    assert limit - 0.01 <= res.max_order_used <= limit
    assert res.orders[-1] <= res.max_order_used + 1e-9 and res.meta["max_order_clamped"]
    assert len(res.warnings) == 1 and "max_order 50" in res.warnings[0]
    assert f"max_order_used {res.max_order_used:g}" in res.warnings[0]
    ok = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10))
    assert ok.max_order_used == 10 and ok.warnings == [] and not ok.meta["max_order_clamped"]
    assert json.loads(res.model_dump_json())["warnings"] == res.warnings


def test_profile_with_constant_speed_zero_angle():
    """The profile's zero is its first time sample (after time_offset_s), not the signal's start."""
    fs, prof = 4000.0, Profile("linear", 5.0, 20.0, 20.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    offset = 0.5  # the speed record starts 0.5 s into the signal
    tk = np.linspace(0.0, 4.0, 41)
    shaft = shaft_from_speed(tk, prof.rev_per_s(tk), time_offset_s=offset)
    theta = (t - offset) * 20.0  # rev, 0 at the profile's first sample
    x = synth(theta)
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="peak", resolution=0.1))
    check_truth(res)


# --- the video's angle zero ------------------------------------------------------------------------

def _track_result(t_s, angle_rad, rev_per_s, valid) -> dict:
    """A minimal tracking result: frames with their angle, the IAS series."""
    n = len(t_s)
    v = [float(x) for x in rev_per_s]
    return {
        "meta": {"n_frames": n, "fps_nominal": 30.0, "width": 640, "height": 480,
                 "roi": {"center_x": 320, "center_y": 240, "size": 200}, "stages": 3, "profile": "test",
                 "seed": 0, "elapsed_s": 0.0},
        "frames": [{"index": k, "t_s": float(t_s[k]), "t_angle_s": float(t_s[k]), "angle_rad": float(angle_rad[k])}
                   for k in range(n)],
        "ias": {"t_s": [float(x) for x in t_s], "rev_per_s": v, "rpm": [60 * x for x in v],
                "valid": [bool(x) for x in valid],
                "methods": {"differencing": {"rev_per_s": v}, "hilbert": {"rev_per_s": v}}},
    }


@pytest.mark.parametrize("direction", [1.0, -1.0])
def test_ias_phase_is_relative_to_the_video_angle_zero(direction):
    """The first 10 speed samples are invalid: the shaft angle must still start from the angle the
    frames measured (0 at the first frame), not from 0 at the first valid sample."""
    from engine.orders.speed import shaft_from_track_result

    fs = 4000.0
    t_v = np.arange(0, 6.0, 1 / 30)
    v0, acc = 6.0, 1.0  # rev/s, rev/s^2: the video's (unsigned) angle is v0 t + acc t^2 / 2 rev
    theta_video = v0 * t_v + 0.5 * acc * t_v**2
    valid = np.arange(t_v.size) >= 10
    tr = _track_result(t_v, direction * 2 * np.pi * theta_video, direction * (v0 + acc * t_v), valid)
    shaft = shaft_from_track_result(tr)
    assert shaft.info["angle_zero"].startswith("the video's angle zero")
    tt = np.linspace(shaft.t_start_s, shaft.t_end_s, 50)
    np.testing.assert_allclose(shaft.angle_rev(tt), v0 * tt + 0.5 * acc * tt**2, atol=1e-9)
    t = np.arange(int(fs * 6.0)) / fs
    x = synth(v0 * t + 0.5 * acc * t**2)
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="peak", resolution=0.1))
    assert "video" in res.meta["phase_reference"]
    check_truth(res)
