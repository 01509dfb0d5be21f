"""Order-tracking engine against analytic truth (issue 4)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.errors import InputError, MissingParameter
from engine.tacho.models import TrackResult
from engine.orders.models import OrderParams, OrderSpectrumResult
from engine.orders.analysis import (
    analyse_orders,
    order_spectrum,
    resample_to_angle,
    shaft_from_params,
    shaft_from_pulses,
    shaft_from_speed,
    shaft_from_tacho,
    shaft_from_track_result,
    tacho_pulse_times,
)
from engine.orders.io import read_rpm_profile, read_signal
from engine.synth.signals import DEFAULT_ORDERS, profile, render_tacho, synth_signal

RMS = 1 / np.sqrt(2)


def true_shaft(prof, n_knots: int = 201):
    tk = np.linspace(0, prof.duration_s, n_knots)
    return shaft_from_speed(tk, prof.rev_per_s(tk))


def peak_near(res: OrderSpectrumResult, order: float, half: float = 0.2):
    o = np.asarray(res.orders)
    a = np.asarray(res.amplitude)
    sel = np.flatnonzero(np.abs(o - order) <= half)
    k = sel[np.argmax(a[sel])]
    return o[k], a[k]


def away_from_orders(res: OrderSpectrumResult) -> np.ndarray:
    """Mask of orders outside the flattop main lobes (+-5 bins) of the true orders."""
    o = np.asarray(res.orders)
    return np.all([np.abs(o - oo) > 6 * res.resolution_orders for oo, _ in DEFAULT_ORDERS], axis=0)


def check_orders(res: OrderSpectrumResult, orders=DEFAULT_ORDERS, tol_rel: float = 0.005):
    for o_true, amp in orders:
        o, a = peak_near(res, o_true)
        assert abs(o - o_true) <= 0.5 * res.resolution_orders + 1e-9, (o_true, o)
        assert abs(a / (amp * RMS) - 1) <= tol_rel, (o_true, a / (amp * RMS) - 1)


@pytest.mark.parametrize("fs", [51200.0, 1000.0])
@pytest.mark.parametrize("kind", ["runup", "runup_quad", "rundown", "fluct"])
def test_orders_amplitude_and_position(kind, fs):
    prof = profile(kind, 4.0 if fs > 10000 else 8.0)
    _, x = synth_signal(prof, fs, fixed_hz=400.0, noise_rms=0.01, seed=3)
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10))
    check_orders(res)
    assert res.window == "flattop" and res.amplitude_kind == "rms"
    assert res.resolution_orders == pytest.approx(1 / res.meta["revolutions_per_segment"])
    assert res.meta["effective_resolution_orders"] == pytest.approx(res.meta["enbw_bins"] * res.resolution_orders)
    assert res.orders[-1] <= res.meta["max_order"] + 1e-9


def test_off_bin_resolution_and_clamp():
    prof = profile("runup", 4.0)
    _, x = synth_signal(prof, 51200.0, fixed_hz=None, seed=1)
    res = order_spectrum(x, 51200.0, true_shaft(prof), OrderParams(max_order=10, resolution=1 / 64))
    assert res.resolution_orders == pytest.approx(1 / 64)  # 2.5 and 7.3 fall between bins
    check_orders(res)
    res2 = order_spectrum(x, 51200.0, true_shaft(prof), OrderParams(max_order=10, resolution=1e-4))
    assert res2.meta["resolution_requested"] == 1e-4
    assert res2.resolution_orders == pytest.approx(1 / np.floor(res2.revolutions))


def test_fixed_line_smeared_in_orders_sharp_in_hz():
    fs, prof = 51200.0, profile("runup", 4.0)
    line_hz, line_amp = 400.0, 0.5
    t, x = synth_signal(prof, fs, fixed_hz=line_hz, fixed_amp=line_amp, seed=2)
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=20))
    o, a = np.asarray(res.orders), np.asarray(res.amplitude)
    away = away_from_orders(res)
    # the line sweeps orders 40 -> 8: no peak anywhere near its rms
    assert a[away].max() < 0.35 * line_amp * RMS
    # plain FFT of the same signal: the line is sharp, order 1 is smeared over 10..50 Hz
    from scipy.signal.windows import flattop

    w = flattop(x.size, sym=False)
    spec = np.abs(np.fft.rfft(x * w)) * 2 / w.sum() / np.sqrt(2)
    f = np.fft.rfftfreq(x.size, 1 / fs)
    assert spec[np.abs(f - line_hz) < 1].max() == pytest.approx(line_amp * RMS, rel=0.01)
    assert spec[(f > 9) & (f < 51)].max() < 0.4 * RMS  # true order 1: RMS


def test_no_aliasing_from_high_order_or_high_frequency():
    # max order 10 -> 26 samples/rev; order 45 at 10 rev/s and a 2 kHz line
    # would fold to order ~7 and everywhere without angle-domain anti-aliasing
    fs, prof = 51200.0, profile("runup", 4.0)
    _, x = synth_signal(prof, fs, fixed_hz=2000.0, fixed_amp=1.0, extra_orders=((45.0, 1.0),), seed=4)
    shaft = true_shaft(prof)
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10))
    check_orders(res)
    o, a = np.asarray(res.orders), np.asarray(res.amplitude)
    away = away_from_orders(res)
    assert a[away].max() < 1e-3
    # the naive resampler (interpolate straight at 26 samples/rev) does alias
    t = np.arange(x.size) / fs
    th = shaft.angle_rev(t)
    phi = np.arange(np.ceil(th[0] * 26), np.floor(th[-1] * 26)) / 26
    xa = np.interp(phi, th, x)
    seg = xa[: (xa.size // 26) * 26]
    spec = np.abs(np.fft.rfft(seg * np.hanning(seg.size))) * 2 / np.hanning(seg.size).sum()
    oo = np.fft.rfftfreq(seg.size, 1 / 26)
    assert spec[(oo > 6.5) & (oo < 7.0)].max() > 0.01


@pytest.mark.parametrize("method", ["cubic", "linear", "sinc"])
def test_interpolation_methods(method):
    fs, prof = 51200.0, profile("runup", 3.0)
    _, x = synth_signal(prof, fs, fixed_hz=None, seed=5)
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10, interpolation=method))
    # linear droops at the highest orders (the bench quantifies it)
    check_orders(res, tol_rel=0.005 if method != "linear" else 0.03)
    assert res.meta["interpolation"] == method


def test_angle_signal_matches_truth():
    fs, prof = 20000.0, profile("runup", 2.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    x = np.sin(2 * np.pi * 3.0 * prof.angle_rev(t))
    sig = resample_to_angle(x, fs, true_shaft(prof), max_order=10)
    assert sig.samples_per_rev == 26
    np.testing.assert_allclose(sig.x, np.sin(2 * np.pi * 3.0 * sig.angle_rev), atol=2e-3)
    np.testing.assert_allclose(prof.angle_rev(sig.t_s), sig.angle_rev, atol=1e-6)


def test_block_seams_are_invisible(monkeypatch):
    import engine.orders.resample as rs

    fs, prof = 20000.0, profile("const", 3.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    x = np.sin(2 * np.pi * 3.0 * prof.angle_rev(t))
    monkeypatch.setattr(rs, "BLOCK_MAX_SAMPLES", 7000)  # force ~9 sub-blocks
    sig = resample_to_angle(x, fs, true_shaft(prof), max_order=10)
    np.testing.assert_allclose(sig.x, np.sin(2 * np.pi * 3.0 * sig.angle_rev), atol=2e-4)
    assert np.all(np.diff(sig.t_s) > 0)


def test_wide_speed_range_rundown_to_near_stop():
    from engine.synth.signals import Profile

    fs = 8000.0
    prof = Profile("linear", 20.0, 40.0, 0.0)  # 40 -> 0 rev/s
    _, x = synth_signal(prof, fs, fixed_hz=None, seed=12)
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10, resolution=0.1))
    assert res.meta["resample"][0]["n_blocks"] >= 8
    # down to ~2 rev/s: the filters cost ~half a revolution at each end
    assert res.meta["rev_per_s_min"] < 3.0 and res.meta["trimmed"]
    check_orders(res)


def test_amplitude_kinds_and_windows():
    fs, prof = 8000.0, profile("const", 4.0)
    _, x = synth_signal(prof, fs, fixed_hz=None, noise_rms=0.0, seed=6)
    shaft = true_shaft(prof)
    base = OrderParams(max_order=10, resolution=0.1)
    rms = order_spectrum(x, fs, shaft, base)
    peak = order_spectrum(x, fs, shaft, base.model_copy(update={"amplitude": "peak"}))
    power = order_spectrum(x, fs, shaft, base.model_copy(update={"amplitude": "power"}))
    np.testing.assert_allclose(peak.amplitude, np.asarray(rms.amplitude) * np.sqrt(2), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(power.amplitude, np.asarray(rms.amplitude) ** 2, rtol=1e-9, atol=1e-12)
    assert peak_near(peak, 1.0)[1] == pytest.approx(1.0, rel=0.002)
    for w in ("hann", "rect"):
        r = order_spectrum(x, fs, shaft, base.model_copy(update={"window": w}))
        # 1, 2.5 and 7.3 are on-bin at resolution 0.1
        check_orders(r, tol_rel=0.003)
        assert r.window == w


def test_map_tracks_and_tsa():
    fs, prof = 8000.0, profile("runup", 6.0)
    _, x = synth_signal(prof, fs, fixed_hz=None, seed=7)
    res = order_spectrum(
        x, fs, true_shaft(prof), OrderParams(max_order=10, map=True, map_bins=10, track_orders=[1, 2.5], tsa=True)
    )
    m = res.map
    assert len(m.amplitude) == len(m.orders) and all(len(r) == len(m.rev_per_s) for r in m.amplitude)
    assert 10 < m.rev_per_s[0] < 15 and 45 < m.rev_per_s[-1] < 50 and len(m.rev_per_s) == 10
    tr = np.asarray(res.tracks.amplitude)
    np.testing.assert_allclose(tr[0], RMS, rtol=0.01)
    np.testing.assert_allclose(tr[1], 0.5 * RMS, rtol=0.01)
    assert res.tsa.samples_per_rev == res.samples_per_rev and len(res.tsa.x) == res.samples_per_rev
    # orders 2.5 and 7.3 are not synchronous with one revolution: they average out
    tsa = np.asarray(res.tsa.x)
    phase = np.arange(tsa.size) / tsa.size
    fit = np.linalg.lstsq(np.c_[np.sin(2 * np.pi * phase), np.cos(2 * np.pi * phase)], tsa, rcond=None)[0]
    assert np.hypot(*fit) == pytest.approx(1.0, rel=0.01)


def test_result_json_contract():
    fs, prof = 4000.0, profile("const", 3.0)
    _, x = synth_signal(prof, fs, fixed_hz=None, seed=8)
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10))
    d = res.model_dump(mode="json")
    assert list(d) == [
        "orders", "amplitude", "amplitude_kind", "window", "resolution_orders",
        "samples_per_rev", "revolutions", "speed_source", "meta",
        "phase_deg", "max_order_used", "warnings",  # issue 15: added after the issue-4 fields
        "units", "amplitude_scale", "db_ref", "amplitude_unit",  # issue 15: calibration and dB
    ]
    assert (d["units"], d["amplitude_scale"], d["db_ref"], d["amplitude_unit"]) == (
        None, "linear", None, "signal units rms")
    assert len(d["phase_deg"]) == len(d["amplitude"]) and d["warnings"] == []
    assert d["speed_source"] == "profile" and d["meta"]["trimmed"] is False
    again = OrderSpectrumResult.model_validate_json(res.model_dump_json())
    assert again.orders == res.orders


def test_params_accept_api_shapes():
    p = OrderParams.model_validate({"fs": 51200, "speed": {"job_id": "abc", "time_offset_s": 0.1}, "max_order": 12})
    assert p.speed.job_id == "abc"
    p = OrderParams.model_validate({"speed": {"t_s": [0, 1], "rev_per_s": [10, 20]}})
    assert type(p.speed).__name__ == "ProfileSpeed"
    p = OrderParams.model_validate({"speed": {"tacho_column": 1, "pulses_per_rev": 2}, "map": True})
    assert p.speed.pulses_per_rev == 2 and p.map
    with pytest.raises(ValueError):
        OrderParams.model_validate({"window": "kaiser"})


# --- speed sources ------------------------------------------------------------

def test_tacho_jitter_and_missed_pulse_recover_speed():
    fs, prof = 51200.0, profile("runup", 4.0)
    x, t_true = render_tacho(prof, fs, pulses_per_rev=2, jitter_s=5e-6, drop=(57,), seed=9)
    shaft = shaft_from_tacho(x, fs, pulses_per_rev=2)
    assert shaft.info["n_missed"] == 1 and shaft.info["n_extra"] == 0
    tg = np.linspace(shaft.t_start_s, shaft.t_end_s, 4000)
    err = shaft.rev_per_s(tg) / prof.rev_per_s(tg) - 1
    assert np.abs(err).max() < 0.002
    # and the order spectrum from the tacho is as good as from the truth
    _, sig = synth_signal(prof, fs, fixed_hz=None, seed=9)
    res = order_spectrum(sig, fs, shaft, OrderParams(max_order=10))
    check_orders(res)
    assert res.speed_source == "tacho" and res.meta["trimmed"]


def test_tacho_extra_pulse_merged_and_subsample_timing():
    fs, prof = 10000.0, profile("const", 3.0)
    x, t_true = render_tacho(prof, fs, extra=(1.489,), seed=0)
    tp = tacho_pulse_times(x, fs)
    assert tp.size == t_true.size + 1
    shaft = shaft_from_pulses(tp, 1)
    assert shaft.info["n_extra"] == 1
    keep = np.abs(tp - 1.489) > 1e-3
    np.testing.assert_allclose(tp[keep], t_true, atol=1e-7)  # linear ramps: exact crossings
    tg = np.linspace(shaft.t_start_s, shaft.t_end_s, 500)
    np.testing.assert_allclose(shaft.rev_per_s(tg), 30.0, rtol=1e-4)


def test_tacho_smoothing_reduces_jitter():
    fs, prof = 51200.0, profile("runup", 4.0)
    x, _ = render_tacho(prof, fs, pulses_per_rev=8, jitter_s=1e-5, seed=10)
    tg = np.linspace(0.2, 3.8, 3000)
    e0 = np.abs(shaft_from_tacho(x, fs, 8, smooth_pulses=0).rev_per_s(tg) / prof.rev_per_s(tg) - 1).max()
    e1 = np.abs(shaft_from_tacho(x, fs, 8, smooth_pulses=16).rev_per_s(tg) / prof.rev_per_s(tg) - 1).max()
    assert e1 < 0.5 * e0 and e1 < 0.002


def _track_result_json(t_s, rev_per_s, valid) -> str:
    n = len(t_s)
    res = TrackResult.model_validate({
        "meta": {"n_frames": n, "fps_nominal": 30.0, "width": 1920, "height": 1080,
                 "roi": {"center_x": 960, "center_y": 540, "size": 191}, "stages": 3,
                 "profile": "fast", "seed": 0, "elapsed_s": 1.0},
        "frames": [],
        "ias": {"t_s": list(map(float, t_s)),
                "rev_per_s": [None if v is None else float(v) for v in rev_per_s],
                "rpm": [None if v is None else 60.0 * float(v) for v in rev_per_s],
                "valid": list(map(bool, valid)),
                "methods": {"differencing": {"rev_per_s": list(rev_per_s)}, "hilbert": {"rev_per_s": list(rev_per_s)}}},
    })
    return res.model_dump_json()


def test_ias_result_source_offset_ratio_and_invalid_samples(tmp_path):
    fs = 8000.0
    prof = profile("runup_quad", 8.0)  # the accelerometer's shaft
    ratio, offset = 2.0, 0.75
    t_v = np.arange(0, 6.5, 1 / 30)  # video clock, 30 fps; t_acc = t_v + offset
    v_video = prof.rev_per_s(t_v + offset) / ratio  # video shaft turns at half speed
    speeds = [float(v) for v in v_video]
    valid = np.ones(t_v.size, bool)
    valid[[10, 11, 12, 80]] = False
    speeds[40] = None
    text = _track_result_json(t_v, speeds, valid)
    shaft = shaft_from_track_result(text, time_offset_s=offset, ratio=ratio)
    assert shaft.info["n_valid"] == t_v.size - 5
    assert shaft.t_start_s == pytest.approx(offset) and shaft.t_end_s == pytest.approx(t_v[-1] + offset)
    tg = np.linspace(shaft.t_start_s, shaft.t_end_s, 2000)
    np.testing.assert_allclose(shaft.rev_per_s(tg), prof.rev_per_s(tg), rtol=1e-3)
    _, x = synth_signal(prof, fs, fixed_hz=None, seed=11)
    # through the params route the CLI and the service use
    path = tmp_path / "track.json"
    path.write_text(text)
    params = OrderParams(speed={"path": str(path), "time_offset_s": offset}, ratio=ratio, max_order=10)
    res = order_spectrum(x, fs, shaft_from_params(params), params)
    check_orders(res)
    assert res.speed_source == "ias" and res.meta["trimmed"]
    a, b = res.meta["analysed_spans_s"][0]
    assert a >= offset and b <= t_v[-1] + offset  # trimmed to the overlap, no extrapolation


def test_ias_job_id_needs_the_caller_to_resolve_it():
    params = OrderParams(speed={"job_id": "j1", "time_offset_s": 0.5})
    with pytest.raises(InputError, match="resolved by the caller"):
        shaft_from_params(params)
    text = _track_result_json(np.arange(0, 3, 1 / 30), [20.0] * 90, [True] * 90)
    shaft = shaft_from_params(params, track_result=text)
    assert shaft.source == "ias" and shaft.t_start_s == pytest.approx(0.5)


def test_shaft_never_extrapolates():
    shaft = shaft_from_speed([0, 1, 2, 3], [10, 11, 12, 13])
    with pytest.raises(InputError, match="outside the speed span"):
        shaft.angle_rev([3.5])


def test_stopped_span_skipped_and_reported():
    fs = 4000.0
    # 30 rev/s, stop (0) from 3 to 4 s, 30 rev/s again (speed profile with a stop)
    tk = np.array([0, 2.9, 3.0, 4.0, 4.1, 7.0])
    vk = np.array([30, 30, 0, 0, 30, 30.0])
    shaft = shaft_from_speed(tk, vk, method="linear")
    t = np.arange(int(7 * fs)) / fs
    th = shaft.angle_rev(t)
    x = np.sin(2 * np.pi * th) + 0.5 * np.sin(2 * np.pi * 2.5 * th)
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, resolution=0.1))
    assert len(res.meta["analysed_spans_s"]) == 2 and res.meta["skipped_spans_s"]
    s0, s1 = res.meta["skipped_spans_s"][0]
    assert 2.9 < s0 < 3.1 and 3.9 < s1 < 4.1
    check_orders(res, orders=((1.0, 1.0), (2.5, 0.5)))


# --- bad input ----------------------------------------------------------------

def test_errors():
    prof = profile("const", 2.0)
    shaft = true_shaft(prof)
    x = np.random.default_rng(0).normal(size=4000)
    with pytest.raises(InputError, match="NaN"):
        order_spectrum(np.r_[x[:10], np.nan, x], 2000.0, shaft)
    with pytest.raises(InputError, match="too short"):
        order_spectrum(x[:20], 2000.0, shaft)
    with pytest.raises(InputError, match="does not overlap"):
        order_spectrum(x, 2000.0, shaft, t0_s=10.0)
    with pytest.raises(InputError, match="not strictly increasing"):
        shaft_from_speed([0, 1, 1, 2], [1, 2, 3, 4])
    with pytest.raises(InputError, match="never above|not positive"):
        order_spectrum(x, 2000.0, shaft_from_speed([0, 2], [-1.0, -1.0]))
    with pytest.raises(InputError, match="too low"):
        resample_to_angle(x, 2000.0, shaft, max_order=10, samples_per_rev=20)
    with pytest.raises(InputError, match="pulses"):
        shaft_from_tacho(np.zeros(100) + np.r_[np.zeros(50), np.ones(50)], 1000.0)


def test_file_readers(tmp_path):
    from scipy.io import wavfile

    data = np.c_[np.sin(np.arange(500) * 0.1), np.cos(np.arange(500) * 0.1)]
    (tmp_path / "a.csv").write_text("acc;tacho\n" + "\n".join(f"{a};{b}" for a, b in data))
    (tmp_path / "b.txt").write_text("\n".join(f"{a} \t{b}" for a, b in data))
    np.save(tmp_path / "c.npy", data)
    wavfile.write(tmp_path / "d.wav", 8000, (data * 16384).astype(np.int16))
    for name in ("a.csv", "b.txt", "c.npy"):
        arr, fs = read_signal(str(tmp_path / name), 1000.0)
        np.testing.assert_allclose(arr, data, atol=1e-12)
        assert fs == 1000.0
    arr, fs = read_signal(str(tmp_path / "d.wav"))
    assert fs == 8000.0 and arr.shape == (500, 2)
    np.testing.assert_allclose(arr, data / 2, atol=1e-4)
    with pytest.raises(MissingParameter, match="no sample rate"):
        read_signal(str(tmp_path / "a.csv"))
    (tmp_path / "rpm.csv").write_text("t,rpm\n0,600\n1,1200\n0.5,900\n")
    with pytest.raises(InputError, match="not strictly increasing"):
        read_rpm_profile(str(tmp_path / "rpm.csv"))
    (tmp_path / "bad.csv").write_text("1,2\n3,x\n")
    with pytest.raises(InputError, match="not a numeric table"):
        read_signal(str(tmp_path / "bad.csv"), 100.0)
