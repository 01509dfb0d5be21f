"""The rpm-frequency (Campbell) map and its fixed lines, dB, calibration, detrend / high-pass,
rms and peak-hold averaging over speed and time windows, and order waveforms (issue 15), against
analytic truth.

The signals are closed-form: orders ``A cos(2 pi o theta(t) + phi)`` of a speed profile with a
known angle, a resonance at exactly 46 Hz (white noise through scipy's ``iirpeak``, whose gain
peaks at its w0), fixed sinusoids of known amplitude, trends and drifts of known shape.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError
from scipy import signal

from engine.errors import BadParameter
from engine.orders.analysis import analyse_orders, order_spectrum, shaft_from_speed
from engine.orders.conditioning import highpass_zero_phase, parse_sensitivity, to_db
from engine.orders.models import OrderParams, OrderSpectrumResult
from engine.orders.waveform import order_waveform, waveform_filter
from engine.synth.signals import Profile, profile

from .test_phase_tracks import TRUTH, check_truth, dphase, synth, true_shaft

RESONANCE_HZ = 46.0


def runup_with_resonance(fs=4000.0, duration_s=8.0, seed=0, line=None):
    """Orders 1, 2.5, 4 (TRUTH) of the 10 -> 50 rev/s run-up, a 46 Hz resonance (Q 30) excited by
    unit white noise, 0.01 white noise; ``line``: (Hz, amplitude) of a fixed sinusoid."""
    prof = profile("runup", duration_s)
    t = np.arange(int(fs * duration_s)) / fs
    rng = np.random.default_rng(seed)
    b, a = signal.iirpeak(RESONANCE_HZ, 30.0, fs)
    x = synth(prof.angle_rev(t)) + signal.lfilter(b, a, rng.standard_normal(t.size))
    x += 0.01 * rng.standard_normal(t.size)
    if line:
        x += line[1] * np.cos(2 * np.pi * line[0] * t)
    return t, x, prof


# --- the rpm-frequency map ----------------------------------------------------------------------

@pytest.mark.parametrize("window", ["flattop", "hann"])
def test_campbell_map_finds_the_resonance_stated_and_unstated(window):
    """Stated 2 Hz off (a bump test's estimate), the ridge is found within 1 bin of 46 Hz; left
    unstated, the only line found is the same ridge. The orders (lines through the origin) are
    not fixed lines."""
    t, x, prof = runup_with_resonance(seed=1)
    shaft = true_shaft(prof)
    res = order_spectrum(x, 4000.0, shaft, OrderParams(max_order=10, fixed_hz=[44.0], window=window))
    fm = res.freq_map
    assert res.map is None and fm is not None  # fixed_hz implies the frequency map, not the order map
    df = fm.resolution_hz
    # the default resolution is 16 / the analysed span (the 8 s record less the resampler's ends, 1
    # % at most): about 2 Hz; a segment of n samples at 4 kHz has its bins fs / n apart, and the
    # map's frequencies are that far apart
    assert 16 / 8.0 <= df <= 16 / 8.0 * 1.02
    assert res.meta["freq_map"]["segment_samples"] * df == pytest.approx(4000.0, rel=1e-12)
    np.testing.assert_allclose(np.diff(fm.freq_hz), df, rtol=1e-6)
    stated = fm.fixed_lines[0]
    assert stated.stated_hz == 44.0
    assert abs(stated.freq_hz - RESONANCE_HZ) <= df, (stated.freq_hz, df)
    assert stated.prominence_db >= 10 and len(stated.amplitude) == len(fm.rev_per_s)
    assert [ln.stated_hz for ln in fm.fixed_lines[1:]] == [None] * (len(fm.fixed_lines) - 1)
    assert not fm.fixed_lines[1:], [(ln.freq_hz, ln.prominence_db) for ln in fm.fixed_lines[1:]]

    auto = order_spectrum(x, 4000.0, shaft, OrderParams(max_order=10, freq_map=True, window=window)).freq_map
    assert len(auto.fixed_lines) == 1 and auto.fixed_lines[0].stated_hz is None
    assert abs(auto.fixed_lines[0].freq_hz - RESONANCE_HZ) <= df
    # the shape: rows frequencies, columns speeds; speeds span the run-up; frequencies up to
    # max_order x the top speed
    assert len(fm.amplitude) == len(fm.freq_hz) and all(len(r) == len(fm.rev_per_s) for r in fm.amplitude)
    assert 10 < fm.rev_per_s[0] < 14 and 46 < fm.rev_per_s[-1] < 50
    assert fm.freq_hz[-1] == pytest.approx(10 * res.meta["rev_per_s_max"], abs=df)
    # order 4 at each speed: the map's largest bin above 120 Hz (the resonance and orders 1, 2.5
    # stay below it) follows 4 x speed (a segment sweeps 4 x 2.5 rev/s: within half of that)
    a = np.asarray(fm.amplitude)
    f = np.asarray(fm.freq_hz)
    checked = 0
    for j, v in enumerate(fm.rev_per_s):
        if v > 20:  # 3.25 v clears order 2.5's and the resonance's main lobes
            band = (f > 3.25 * v) & (f < 5 * v)
            assert abs(f[band][np.argmax(a[band, j])] - 4 * v) <= 6.0, (v, f[band][np.argmax(a[band, j])])
            checked += 1
    assert checked > 15


def test_campbell_map_reads_a_fixed_sinusoid_and_reports_a_stated_line_that_is_not_there():
    """Beside the TRUTH orders, a fixed 150 Hz sinusoid of amplitude 0.7 (off-bin) reads 0.7 / sqrt(2) rms at its ridge in
    every speed bin (flattop: scalloping < 0.1 %); a line stated at 300 Hz, where there is none,
    is listed as not found."""
    fs, prof = 4000.0, profile("runup", 8.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    x = synth(prof.angle_rev(t), noise_rms=0.01, seed=2) + 0.7 * np.cos(2 * np.pi * 150.0 * t + 1.0)
    res = order_spectrum(x, fs, true_shaft(prof), OrderParams(max_order=10, fixed_hz=[150.0, 300.0],
                                                              freq_max_hz=400.0))
    fm = res.freq_map
    assert fm.freq_hz[-1] <= 400.0 < fm.freq_hz[-1] + fm.resolution_hz
    line, none = fm.fixed_lines[:2]
    assert abs(line.freq_hz - 150.0) <= 0.25 * fm.resolution_hz
    k = int(np.argmin(np.abs(np.asarray(fm.freq_hz) - 150.0)))
    amp = np.asarray(fm.amplitude)[k]
    # order 4 crosses 150 Hz at 37.5 rev/s: leave those speed bins out
    away = np.abs(np.asarray(fm.rev_per_s) * 4 - 150.0) > 15
    np.testing.assert_allclose(amp[away], 0.7 / np.sqrt(2), rtol=0.003)
    np.testing.assert_allclose(np.asarray(line.amplitude)[away], 0.7 / np.sqrt(2), rtol=0.003)
    assert none.stated_hz == 300.0 and none.freq_hz is None and none.amplitude == []
    assert len(fm.fixed_lines) == 2  # nothing else is fixed: the orders are not
    again = OrderSpectrumResult.model_validate_json(res.model_dump_json())
    assert again.freq_map.fixed_lines == fm.fixed_lines


@pytest.mark.parametrize("v1, order, window", [(33.0, 3.0, "hann"), (33.0, 3.0, "flattop"), (33.0, 2.2, "hann"),
                                               (33.0, 2.4, "hann"), (31.5, 3.0, "hann"), (31.5, 2.4, "hann")])
def test_an_order_over_a_narrow_speed_range_is_no_fixed_line(v1, order, window):
    """30 -> v1 rev/s over 20 s: one clean order moves by 5 to 10 % of its frequency, a few main
    lobes, so its main lobe and spill fill every speed bin around its middle frequency and the
    quartile makes a ridge there (it was listed as a line of 25 to 55 dB). Its peak in each speed
    bin is at order x speed, not at one frequency: no line is listed unasked, one stated at the
    order's middle frequency is not found (a warning says it moves with the speed); a fixed
    231.7 Hz sinusoid added to the same record is found within a quarter bin, and is the only line."""
    fs, dur = 2000.0, 20.0
    prof = Profile("linear", dur, 30.0, v1)
    t = np.arange(int(fs * dur)) / fs
    x = np.cos(2 * np.pi * order * prof.angle_rev(t)) + 0.01 * np.random.default_rng(0).standard_normal(t.size)
    shaft = true_shaft(prof)
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, freq_map=True, window=window))
    assert res.freq_map.fixed_lines == [], [(ln.freq_hz, ln.prominence_db) for ln in res.freq_map.fixed_lines]
    mid_hz = order * 0.5 * (30.0 + v1)
    stated = order_spectrum(x, fs, shaft, OrderParams(max_order=10, fixed_hz=[mid_hz], window=window))
    ln = stated.freq_map.fixed_lines[0]
    assert ln.stated_hz == mid_hz and ln.freq_hz is None and ln.amplitude == []
    assert any("moves with the speed" in w for w in stated.warnings), stated.warnings
    line = x + 0.2 * np.cos(2 * np.pi * 231.7 * t + 0.3)
    fm = order_spectrum(line, fs, shaft, OrderParams(max_order=10, freq_map=True, window=window)).freq_map
    assert len(fm.fixed_lines) == 1 and abs(fm.fixed_lines[0].freq_hz - 231.7) <= 0.25 * fm.resolution_hz


def test_campbell_map_warns_when_the_speed_hardly_varies():
    """At a constant speed an order is a fixed line too: the map says it cannot tell them apart."""
    fs, prof = 4000.0, profile("const", 4.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    res = order_spectrum(synth(prof.angle_rev(t)), fs, true_shaft(prof), OrderParams(max_order=10, fixed_hz=[30.0]))
    assert any(w.startswith("freq_map: the speed varies too little") for w in res.warnings), res.warnings


def test_freq_resolution_longer_than_the_record_names_the_parameter():
    fs, prof = 4000.0, profile("runup", 2.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    with pytest.raises(BadParameter) as exc:
        order_spectrum(synth(prof.angle_rev(t)), fs, true_shaft(prof),
                       OrderParams(max_order=10, freq_map=True, freq_resolution_hz=0.1))
    assert exc.value.param == "freq_resolution_hz" and str(exc.value).startswith("freq_resolution_hz:")


# --- dB -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["rms", "peak", "power"])
def test_db_with_a_stated_reference_is_20_log10_of_the_linear_amplitude(kind):
    t, x, prof = runup_with_resonance(seed=3)
    shaft = true_shaft(prof)
    common = dict(max_order=10, amplitude=kind, map=True, freq_map=True, track_orders=[1, 4], map_bins=8)
    lin = order_spectrum(x, 4000.0, shaft, OrderParams(**common))
    db = order_spectrum(x, 4000.0, shaft, OrderParams(**common, db_ref=1e-3))
    assert (db.amplitude_scale, db.db_ref, lin.amplitude_scale, lin.db_ref) == ("db", 1e-3, "linear", None)
    to = (lambda a: 10 * np.log10(np.asarray(a) / 1e-6)) if kind == "power" else \
        (lambda a: 20 * np.log10(np.asarray(a) / 1e-3))
    np.testing.assert_allclose(db.amplitude, to(lin.amplitude), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(db.map.amplitude, to(lin.map.amplitude), atol=1e-9)
    np.testing.assert_allclose(db.freq_map.amplitude, to(lin.freq_map.amplitude), atol=1e-9)
    np.testing.assert_allclose(db.tracks.amplitude, to(lin.tracks.amplitude), atol=1e-9)
    np.testing.assert_allclose(db.tracks.vs_time.amplitude, to(lin.tracks.vs_time.amplitude), atol=1e-9)
    assert db.phase_deg == lin.phase_deg and db.tracks.phase_deg == lin.tracks.phase_deg
    # order 1 (peak 1): rms 0.7071 is 56.99 dB re 1e-3, whichever amplitude kind (power: re (1e-3)^2)
    k = int(np.argmin(np.abs(np.asarray(db.orders) - 1.0)))
    want = 20 * np.log10((1.0 if kind == "peak" else 1 / np.sqrt(2)) / 1e-3)
    assert db.amplitude[k] == pytest.approx(want, abs=0.03)
    unit = {"rms": "dB re 0.001 signal units rms", "peak": "dB re 0.001 signal units peak",
            "power": "dB re (0.001 signal units)^2 (power)"}[kind]
    assert db.amplitude_unit == unit
    assert to_db([0.0], 1e-3, kind)[0] == pytest.approx(-300.0)  # JSON has no -inf


@pytest.mark.parametrize("field, value", [("db_ref", float("inf")), ("fixed_hz", [46.0, float("inf")]),
                                          ("freq_max_hz", float("inf")), ("fs", float("nan")),
                                          ("highpass_hz", float("inf")), ("map_rpm_step", float("nan"))])
def test_infinite_or_nan_parameters_are_refused_by_the_model(field, value):
    """db_ref inf made every amplitude -300 dB and the JSON say db_ref null beside amplitude_scale
    db; a fixed line at inf Hz was accepted with a warning."""
    with pytest.raises(ValidationError) as exc:
        OrderParams(**{field: value})
    e = exc.value.errors()[0]
    assert e["loc"][0] == field and e["type"] == "finite_number", e
    from engine.orders.models import ProfileSpeed, TachoSpeed

    with pytest.raises(ValidationError):
        ProfileSpeed(t_s=[0, 1], rev_per_s=[5, 5], time_offset_s=float("inf"))
    with pytest.raises(ValidationError):
        TachoSpeed(tacho_column=1, trigger=float("nan"))


# --- calibration, detrend, high-pass ---------------------------------------------------------------

@pytest.mark.parametrize("text, v_per_unit, units, canonical", [
    ("100mV/g", 0.1, "g", "100 mV/g"), ("10.2 mV/(m/s^2)", 0.0102, "m/s^2", "10.2 mV/(m/s^2)"),
    ("1V/g", 1.0, "g", "1 V/g"), ("50 uV/Pa", 50e-6, "Pa", "50 uV/Pa"), ("2.5e2 µV/mm/s", 250e-6, "mm/s",
                                                                          "250 µV/(mm/s)"),
    # the value exactly as given (was rounded to 6 digits: 10.2346), not only its first digits
    ("10.23456789 mV/g", 10.23456789e-3, "g", "10.23456789 mV/g"), ("1e-05 V/g", 1e-5, "g", "1e-05 V/g"),
    # parentheses around the whole unit go, those of its parts stay (were stripped to "m)/(s")
    ("1 mV/(m)/(s)", 1e-3, "(m)/(s)", "1 mV/((m)/(s))"), ("1 mV/((m/s^2))", 1e-3, "m/s^2", "1 mV/(m/s^2)"),
    ("3 mV/(m/s)^2", 3e-3, "(m/s)^2", "3 mV/((m/s)^2)"),
])
def test_sensitivity_is_parsed_with_its_unit(text, v_per_unit, units, canonical):
    s = parse_sensitivity(text)
    assert s.volts_per_unit == pytest.approx(v_per_unit, rel=1e-12) and s.units == units and s.text == canonical
    assert OrderParams(sensitivity=text).sensitivity == canonical
    again = parse_sensitivity(canonical)  # what the job stores and reads back means the same, to the bit
    assert (again.volts_per_unit, again.units, again.text) == (s.volts_per_unit, s.units, s.text)


@pytest.mark.parametrize("bad, needle", [("100", "expected VALUE UNIT/ENG_UNIT"), ("100mA/g", "'mA' is not V"),
                                         ("0 mV/g", "must be positive"), ("mV/g", "expected VALUE"),
                                         # case-sensitive: MV is megavolts (was read as mV, a factor 1e9)
                                         ("100MV/g", "'MV' is not V, mV, uV or µV (units are case-sensitive"),
                                         ("1 UV/g", "'UV' is not V"), ("1 mv/g", "did you mean mV?"),
                                         ("1 mV/(m/s", "parentheses of the engineering unit '(m/s' do not match"),
                                         ("1 mV/m)/(s", "do not match")])
def test_bad_sensitivity_names_the_parameter(bad, needle):
    with pytest.raises(BadParameter) as exc:
        parse_sensitivity(bad)
    assert exc.value.param == "sensitivity" and needle in str(exc.value)
    with pytest.raises(ValidationError) as vexc:
        OrderParams(sensitivity=bad)
    assert vexc.value.errors()[0]["loc"] == ("sensitivity",) and needle in str(vexc.value)


def test_sensitivity_turns_volts_into_engineering_units():
    """An accelerometer of 100 mV/g records the TRUTH orders (in g) as 0.1 x that many volts:
    calibrated, the spectrum reads the g amplitudes and says so."""
    fs, prof = 4000.0, profile("runup", 4.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    g = synth(prof.angle_rev(t), noise_rms=0.001, seed=4)
    volts = 0.1 * g
    res = order_spectrum(volts, fs, true_shaft(prof), OrderParams(max_order=10, amplitude="peak",
                                                                  sensitivity="100mV/g", db_ref=1e-6))
    assert res.units == "g" and res.amplitude_unit == "dB re 1e-06 g peak"
    assert res.meta["conditioning"]["volts_per_unit"] == pytest.approx(0.1)
    lin = order_spectrum(volts, fs, true_shaft(prof), OrderParams(max_order=10, amplitude="peak",
                                                                  sensitivity="100 mV/g"))
    check_truth(lin)
    assert lin.amplitude_unit == "g peak"
    k = int(np.argmin(np.abs(np.asarray(res.orders) - 2.5)))
    assert res.amplitude[k] == pytest.approx(20 * np.log10(0.5 / 1e-6), abs=0.03)  # 0.5 g peak


def test_highpass_gain_is_the_forward_backward_butterworth_and_has_no_phase():
    fs, fc = 2000.0, 20.0
    t = np.arange(int(fs * 20)) / fs
    for f in (40.0, 60.0, 200.0):
        x = np.cos(2 * np.pi * f * t + 0.7)
        y = highpass_zero_phase(x, fs, fc)
        mid = slice(t.size // 4, 3 * t.size // 4)
        z = 2 * np.mean(y[mid] * np.exp(-1j * (2 * np.pi * f * t[mid] + 0.7)))
        assert abs(z) == pytest.approx(1 / (1 + (fc / f) ** 8), rel=2e-4), f
        assert abs(np.angle(z)) < 1e-3, f
    with pytest.raises(BadParameter) as exc:
        highpass_zero_phase(np.zeros(100), fs, 1500.0)
    assert exc.value.param == "highpass_hz"


def test_detrend_and_highpass_remove_a_drift_and_keep_amplitude_and_phase():
    """A 5 V offset, a ramp of 2 V/s and a 0.5 Hz drift of 3 V under the TRUTH orders (10 -> 50
    rev/s: order 1 starts at 10 Hz). Detrended and high-passed at 3 Hz (within 0.4 % from 6 Hz)
    the orders read their amplitude and phase; a causal filter would turn order 1 by tens of
    degrees at 10 Hz."""
    fs, prof = 4000.0, profile("runup", 6.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    clean = synth(prof.angle_rev(t), noise_rms=0.005, seed=5)
    x = clean + 5.0 + 2.0 * t + 3.0 * np.sin(2 * np.pi * 0.5 * t)
    shaft = true_shaft(prof)
    params = OrderParams(max_order=10, amplitude="peak", detrend="linear", highpass_hz=3.0)
    res = order_spectrum(x, fs, shaft, params)
    check_truth(res, amp_tol=0.005)
    assert res.meta["conditioning"]["detrend"] == "linear" and res.meta["conditioning"]["highpass_hz"] == 3.0
    raw = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="peak"))
    o = np.asarray(raw.orders)
    low = (o > 0) & (o < 0.5)
    assert np.max(np.asarray(raw.amplitude)[low]) > 50 * np.max(np.asarray(res.amplitude)[low])
    # the causal filter of the same design: order 1's phase is off by far more than the 0.5 deg tolerance
    sos = signal.butter(4, 3.0, btype="highpass", fs=fs, output="sos")
    causal = order_spectrum(signal.sosfilt(sos, signal.detrend(x)), fs, shaft, OrderParams(max_order=10,
                                                                                           amplitude="peak"))
    k = int(np.argmin(np.abs(o - 1.0)))
    assert abs(dphase(causal.phase_deg[k], TRUTH[1.0][1])) > 5.0
    assert abs(dphase(res.phase_deg[k], TRUTH[1.0][1])) <= 0.5


# --- averaging: rms and peak hold, rpm and time windows -------------------------------------------

def _modulated(duration_s=8.0, fs=4000.0, kind="const"):
    """Order 2 of amplitude a(t) = 1 + 0.5 sin(2 pi t / 4 s) (peak), phase 30 deg."""
    prof = profile(kind, duration_s)
    t = np.arange(int(fs * duration_s)) / fs
    a = lambda tt: 1.0 + 0.5 * np.sin(2 * np.pi * tt / 4.0)  # noqa: E731
    x = a(t) * np.cos(2 * np.pi * 2 * prof.angle_rev(t) + np.radians(30.0))
    return x + 0.002 * np.random.default_rng(6).standard_normal(t.size), fs, prof, a


def test_peak_hold_and_rms_over_one_rpm_window():
    """One speed bin (a 6000 rpm window at 30 rev/s): rms averaging gives sqrt(mean a^2) over
    the two modulation periods, peak hold the largest segment, a's peak 1.5 (an 8-rev segment,
    0.27 s, smooths the sine's crest by < 1 %)."""
    x, fs, prof, a = _modulated()
    shaft = true_shaft(prof)
    common = dict(max_order=10, amplitude="peak", map=True, track_orders=[2], map_rpm_step=6000.0)
    rms = order_spectrum(x, fs, shaft, OrderParams(**common))
    peak = order_spectrum(x, fs, shaft, OrderParams(**common, average="peak-hold"))
    assert len(rms.tracks.rev_per_s) == 1 == len(peak.map.rev_per_s)
    ts = np.asarray(rms.tracks.vs_time.t_s)
    tt = np.linspace(ts[0], ts[-1], 20001)
    assert rms.tracks.amplitude[0][0] == pytest.approx(np.sqrt(np.mean(a(tt) ** 2)), rel=0.005)
    assert peak.tracks.amplitude[0][0] == pytest.approx(1.5, rel=0.01)
    assert peak.tracks.amplitude[0][0] <= 1.5 * 1.001
    k = int(np.argmin(np.abs(np.asarray(peak.map.orders) - 2.0)))
    assert peak.map.amplitude[k][0] == pytest.approx(peak.tracks.amplitude[0][0], rel=1e-12)
    for r in (rms, peak):
        assert abs(dphase(r.tracks.phase_deg[0][0], 30.0)) <= 0.5
    assert peak.meta["average"] == "peak-hold" and rms.meta["map_rpm_step"] == 6000.0


def test_tracks_vs_time_in_time_windows():
    """1 s windows: each rms point is sqrt(mean a^2) over its segments' middles, each peak-hold
    point the largest a among them (to the segment's smoothing), and the phase stays 30 deg."""
    x, fs, prof, a = _modulated()
    shaft = true_shaft(prof)
    every = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="peak", track_orders=[2]))
    ts_seg = np.asarray(every.tracks.vs_time.t_s)
    for average in ("rms", "peak-hold"):
        res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="peak", track_orders=[2],
                                                       track_time_step_s=1.0, average=average))
        vt = res.tracks.vs_time
        assert len(vt.t_s) == int(np.floor((ts_seg[-1] - ts_seg[0]) / 1.0)) + 1
        w = np.floor((ts_seg - ts_seg[0]) / 1.0 + 1e-9).astype(int)
        for j, t_mid in enumerate(vt.t_s):
            members = ts_seg[w == j]
            assert t_mid == pytest.approx(members.mean(), abs=1e-9)
            want = np.sqrt(np.mean(a(members) ** 2)) if average == "rms" else np.max(a(members))
            assert vt.amplitude[0][j] == pytest.approx(want, rel=0.01), (average, j)
            assert abs(dphase(vt.phase_deg[0][j], 30.0)) <= 0.5


def test_rpm_step_bins_lie_on_multiples_of_the_step():
    """300 rpm = 5 rev/s bins over the 10 -> 50 rev/s run-up: each column of both maps is the mean
    speed of the segments that share one floor(v / 5) (bins on multiples of the step, not counted
    from the lowest speed). The segments' speeds come from the run-up's closed-form angle: the
    order map's are 8 revolutions (map_resolution 0.125) every 4 (overlap 0.5) from the run's
    first angle, each at 8 rev / its duration; the rpm-frequency map's are segment_samples long
    every half of that from the run's first sample, each at its revolutions / its duration."""
    fs, prof = 4000.0, profile("runup", 6.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    an = analyse_orders(synth(prof.angle_rev(t)), fs, true_shaft(prof),
                        OrderParams(max_order=10, map=True, freq_map=True, map_rpm_step=300.0))
    res, (run,) = an.result, an.angle_signals
    a, b, T = prof.v0, prof.v1, prof.duration_s
    t_of = lambda th: (np.sqrt(a * a + 2 * (b - a) / T * th) - a) / ((b - a) / T)  # noqa: E731

    spr = res.samples_per_rev
    starts = run.angle_rev[0] + 4.0 * np.arange(1 + (run.x.size - 8 * spr) // (4 * spr))
    v_order = 8.0 / (t_of(starts + 8.0) - t_of(starts))
    n_fft = res.meta["freq_map"]["segment_samples"]
    i0 = int(np.ceil(run.t_s[0] * fs - 1e-9))
    i1 = int(np.floor(run.t_s[-1] * fs + 1e-9))
    ta = (i0 + np.arange(i0, i1 - n_fft + 2, n_fft // 2) - i0) / fs
    tb = ta + (n_fft - 1) / fs
    v_freq = (prof.angle_rev(tb) - prof.angle_rev(ta)) / (tb - ta)
    for v_seg, got in ((v_order, res.map.rev_per_s), (v_freq, res.freq_map.rev_per_s)):
        k = np.floor(v_seg / 5.0)
        want = [v_seg[k == u].mean() for u in np.unique(k)]
        np.testing.assert_allclose(got, want, atol=2e-4)
        assert np.array_equal(np.floor(np.asarray(got) / 5.0), np.unique(k))  # one column per multiple of 5
        # bins counted from the lowest segment's speed would group them otherwise
        k_low = np.floor((v_seg - v_seg.min()) / 5.0)
        low = [v_seg[k_low == u].mean() for u in np.unique(k_low)]
        assert len(low) != len(want) or np.max(np.abs(np.asarray(low) - want)) > 0.5
    assert len(res.map.rev_per_s) >= 7


def test_a_step_too_fine_is_refused_naming_it_before_anything_is_allocated():
    """--rpm-step 1e-6 over a 600..3000 rpm run-up would make 2.4e9 speed bins (their dense
    arrays, bins x orders, were allocated: a MemoryError); --time-step 1e-9 over 6 s 6e9 windows.
    Each is refused naming its parameter, with the least step that works; that least step
    works."""
    fs, prof = 4000.0, profile("runup", 6.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    x, shaft = synth(prof.angle_rev(t)), true_shaft(prof)
    with pytest.raises(BadParameter) as exc:
        order_spectrum(x, fs, shaft, OrderParams(max_order=10, map=True, map_rpm_step=1e-6))
    assert exc.value.param == "map_rpm_step" and "more than 2000" in str(exc.value), str(exc.value)
    least = float(str(exc.value).split("(to ")[1].split(" rpm")[0])
    assert 2400 / 2000 < least < 1.01 * 2400 / 1998
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, map=True, freq_map=True, map_rpm_step=least))
    assert len(res.map.rev_per_s) > 10 and np.all(np.diff(res.map.rev_per_s) > 0)
    with pytest.raises(BadParameter) as exc:
        order_spectrum(x, fs, shaft, OrderParams(max_order=10, track_orders=[1], track_time_step_s=1e-9))
    assert exc.value.param == "track_time_step_s" and "more than 1,000,000" in str(exc.value)


def test_a_fine_step_numbers_only_the_occupied_bins_and_counts_in_the_memory_estimate():
    """Three segments at 10, 10.5 and 40 rev/s in bins of 1e-3 rev/s: three bins (not the 30,001
    between the lowest and the highest, which the combining arrays were sized by), in speed
    order; time windows likewise. The memory estimate counts the speed bins a step makes."""
    from engine.orders.analysis import analysis_memory
    from engine.orders.spectrum import _speed_bins, _time_windows, speed_binned_power

    v = np.array([40.0, 10.0, 10.5, 10.0002])
    idx, n = _speed_bins(v, 40, 1e-3)
    assert n == 3 and idx.tolist() == [2, 0, 1, 0]
    power = np.arange(8.0).reshape(4, 2)
    vb, pb = speed_binned_power(power, v, step_rev_per_s=1e-3)
    np.testing.assert_allclose(vb, [10.0001, 10.5, 40.0])
    np.testing.assert_allclose(pb, [[4.0, 5.0], [4.0, 5.0], [0.0, 1.0]])
    idx, n = _time_windows(np.array([0.0, 0.1, 500.0]), 1e-6)
    assert n == 3 and idx.tolist() == [0, 1, 2]
    # 3000 revolutions in map segments of 8 revolutions at a hop of 4: 751 segments; 161 map orders.
    # 30 rpm makes 101 speed bins over 0..3000 rpm, 1.5 rpm 2001, of which at most 751 can be
    # occupied: the map's cells (orders x speed bins) grow 751 / 101 times and are put down to the step
    sizes = {"n_samples": 400_000, "fs_hz": 4000.0, "revolutions": 3000.0, "max_rev_per_s": 50.0}
    mid = analysis_memory(OrderParams(map=True, map_rpm_step=30.0), **sizes)
    fine = analysis_memory(OrderParams(map=True, map_rpm_step=1.5), **sizes)
    assert "map_bins" not in fine and "map_rpm_step" not in mid  # 161 orders > 101 speed bins: the orders'
    assert fine["map_rpm_step"] / mid["map_resolution"] == pytest.approx(751 / 101, rel=0.02)


@pytest.mark.parametrize("given, param", [
    ({"freq_max_hz": 100.0}, "freq_max_hz"), ({"freq_resolution_hz": 1.0}, "freq_resolution_hz"),
    ({"map_rpm_step": 300.0}, "map_rpm_step"), ({"average": "peak-hold"}, "average"),
    ({"track_time_step_s": 0.5}, "track_time_step_s"),
])
def test_an_option_without_what_it_modifies_is_ignored_with_a_warning(given, param):
    """Each of these only changes a map or the tracks: asked for without them it changes nothing
    (the spectrum is the same to the bit) and a warning line says so, naming it; with what it
    modifies there is no such line."""
    fs, prof = 4000.0, profile("runup", 3.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    x, shaft = synth(prof.angle_rev(t), noise_rms=0.01), true_shaft(prof)
    plain = order_spectrum(x, fs, shaft, OrderParams(max_order=10))
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, **given))
    assert res.amplitude == plain.amplitude and res.map is res.freq_map is res.tracks is None
    mine = [w for w in res.warnings if w.startswith(param + ":")]
    assert len(mine) == 1 and "ignored" in mine[0], res.warnings
    needs = {"freq_max_hz": {"freq_map": True}, "freq_resolution_hz": {"freq_map": True},
             "map_rpm_step": {"map": True}, "average": {"track_orders": [1]}, "track_time_step_s": {"track_orders": [1]}}
    used = order_spectrum(x, fs, shaft, OrderParams(max_order=10, **given, **needs[param]))
    assert not [w for w in used.warnings if "ignored" in w], used.warnings


def test_a_highpass_above_every_order_says_so():
    """Orders up to 10 of a 10 -> 50 rev/s run-up lie below 500 Hz: a high-pass at 600 Hz takes
    every one out (order 1 at its top speed, 50 Hz, is down by 1 / (1 + 12^8)), and a warning
    says so; at 5 Hz (every order passes within 0.4 % from 10 Hz) there is none."""
    fs, prof = 4000.0, profile("runup", 3.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    x, shaft = synth(prof.angle_rev(t)), true_shaft(prof)
    res = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="peak", highpass_hz=600.0))
    assert max(res.amplitude) < 1e-3  # order 1 was 1 peak
    mine = [w for w in res.warnings if w.startswith("highpass_hz:")]
    assert len(mine) == 1 and "above every analysed order's frequency" in mine[0], res.warnings
    ok = order_spectrum(x, fs, shaft, OrderParams(max_order=10, amplitude="peak", highpass_hz=5.0))
    assert not [w for w in ok.warnings if w.startswith("highpass_hz")] and max(ok.amplitude) > 0.99


# --- order waveforms ---------------------------------------------------------------------------------

def test_order_waveform_matches_the_analytic_component():
    """Order 1 grows 1 -> 1.5 over the run-up, order 4 is steady (TRUTH phase), beside order 2.5,
    a fixed 300 Hz line and noise: each reconstructed order is its analytic component, sample by
    sample on the signal clock, within 0.5 % of its amplitude; there is none within half the
    filter's length of the run's ends."""
    fs, prof = 4000.0, profile("runup", 6.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    th = prof.angle_rev(t)
    a1 = 1.0 + 0.5 * t / prof.duration_s
    comp1 = a1 * np.cos(2 * np.pi * th + np.radians(37.0))
    comp4 = 0.3 * np.cos(2 * np.pi * 4 * th + np.radians(179.6))
    x = comp1 + 0.5 * np.cos(2 * np.pi * 2.5 * th) + comp4 + 0.4 * np.cos(2 * np.pi * 300.0 * t)
    x += 0.002 * np.random.default_rng(7).standard_normal(t.size)
    wf = order_waveform(x, fs, true_shaft(prof), [1, 4], OrderParams(max_order=10))
    assert wf.x.shape == (2, wf.t_s.size) and wf.orders == [1.0, 4.0]
    i = np.round(wf.t_s * fs).astype(int)
    half_revs = (waveform_filter(26, 0.5).size // 2) / 26
    an = analyse_orders(x, fs, true_shaft(prof), OrderParams(max_order=10)).angle_signals[0]
    # the first and last sample: half the filter inside the run (to the signal's sample step)
    th0, th1 = an.angle_rev[0] + half_revs, an.angle_rev[-1] - half_revs
    step = prof.rev_per_s(wf.t_s[[0, -1]]) / fs
    assert th[i[0]] == pytest.approx(th0, abs=step[0]) and th[i[-1]] == pytest.approx(th1, abs=step[1])
    for row, truth, amp in ((0, comp1[i], a1[i]), (1, comp4[i], 0.3)):
        err = np.abs(wf.x[row] - truth) / amp
        assert err.max() <= 0.005, (row, err.max())
    with pytest.raises(BadParameter) as exc:
        order_waveform(x, fs, true_shaft(prof), [0.2], OrderParams(max_order=10))
    assert exc.value.param == "waveform_orders"
    with pytest.raises(BadParameter) as exc:
        order_waveform(x, fs, true_shaft(prof), [12], OrderParams(max_order=10))
    assert exc.value.param == "waveform_orders"


@pytest.mark.parametrize("orders, loc, needle", [
    ([0.0], ("waveform_orders", 0), "greater than 0"), ([-2.0], ("waveform_orders", 0), "greater than 0"),
    ([1.0, float("nan")], ("waveform_orders", 1), "finite"), ([float("inf")], ("waveform_orders", 0), "finite"),
    ([0.2], ("waveform_orders",), "3/4 of the waveform bandwidth 0.5"), ([12.0], ("waveform_orders",), "max_order 10"),
])
def test_waveform_orders_are_checked_by_the_model(orders, loc, needle):
    """What the waveform needs is checked where the parameters are (the CLI's flags, the API's
    request), not after the whole analysis: a NaN order used to give an empty table, 0 or -2 to
    fail the job at its end."""
    with pytest.raises(ValidationError) as exc:
        OrderParams(max_order=10, waveform_orders=orders)
    e = exc.value.errors()[0]
    assert e["loc"] == loc and needle in e["msg"], e
    # 3/4 of the bandwidth is allowed; a narrower band lets a lower order through
    assert OrderParams(max_order=10, waveform_orders=[0.375, 10]).waveform_orders == [0.375, 10]
    assert OrderParams(waveform_bandwidth=0.2, waveform_orders=[0.2]).waveform_orders == [0.2]


def test_order_waveform_skips_a_stop_and_is_calibrated():
    """Two runs with a stop between: no samples where the shaft stands; volts at 100 mV/g come
    back in g."""
    fs = 4000.0
    tk = np.array([0.0, 3.0, 3.5, 4.5, 5.0, 8.0])
    shaft = shaft_from_speed(tk, [25.0, 25.0, 0.0, 0.0, 25.0, 25.0], method="linear")
    t = np.arange(int(fs * 8.0)) / fs
    th = shaft.angle_rev(t)
    g = 0.8 * np.cos(2 * np.pi * 3 * th + 1.0)
    an = analyse_orders(0.1 * g, fs, shaft, OrderParams(max_order=10, sensitivity="100mV/g"))
    from engine.orders.waveform import waveform_from_analysis

    wf = waveform_from_analysis(an, shaft, [3], fs_hz=fs, t0_s=0.0, n_samples=t.size, bandwidth_orders=0.5)
    assert not np.any((wf.t_s > 3.6) & (wf.t_s < 4.4))
    i = np.round(wf.t_s * fs).astype(int)
    inside = np.abs(wf.t_s - 4.0) > 1.6
    inside &= (wf.t_s > 0.9) & (wf.t_s < 7.1)
    assert np.abs(wf.x[0] - g[i])[inside].max() <= 0.005 * 0.8


# --- the job's outputs: the waveform table, the plots -------------------------------------------------

def test_job_writes_the_waveform_table_and_the_plots(tmp_path):
    """Through the job the CLI and the worker share: a volts CSV at 100 mV/g, the waveform table
    holds the analytic orders in g (t_s on the signal's clock), the result says its units and
    fixed lines, and every plot is a PNG."""
    from service.jobs.orders import OrderOutputs, run

    fs, prof = 4000.0, profile("runup", 6.0)
    t = np.arange(int(fs * prof.duration_s)) / fs
    th = prof.angle_rev(t)
    comp = {1.0: 0.8 * np.cos(2 * np.pi * th + 0.4), 3.0: 0.25 * np.cos(2 * np.pi * 3 * th - 2.0)}
    rng = np.random.default_rng(9)
    b, a = signal.iirpeak(RESONANCE_HZ, 30.0, fs)
    g = comp[1.0] + comp[3.0] + 0.1 * signal.lfilter(b, a, rng.standard_normal(t.size))
    g += 0.002 * rng.standard_normal(t.size)
    sig = tmp_path / "run.csv"
    np.savetxt(sig, np.c_[t, 0.1 * g], delimiter=",", header="t,acc", comments="", fmt="%.12g")
    tk = np.linspace(0, prof.duration_s, 61)
    speed = {"t_s": tk.tolist(), "rev_per_s": prof.rev_per_s(tk).tolist()}
    params = OrderParams.model_validate({
        "speed": speed, "max_order": 10, "sensitivity": "100mV/g", "map": True, "fixed_hz": [47.0],
        "track_orders": [1, 3], "waveform_orders": [1, 3], "db_ref": 1e-6})
    out = {k: str(tmp_path / n) for k, n in (("result", "r.json"), ("waveform_csv", "w.csv"), ("bode", "b.png"))}
    res = run(str(sig), params, OrderOutputs(**out)).result
    assert res.units == "g" and res.amplitude_unit == "dB re 1e-06 g rms"
    assert res.freq_map.fixed_lines[0].stated_hz == 47.0
    table = np.loadtxt(out["waveform_csv"], delimiter=",", skiprows=1)
    with open(out["waveform_csv"]) as fh:
        assert fh.readline().strip() == "t_s,order_1,order_3"
    i = np.round(table[:, 0] * fs).astype(int)
    np.testing.assert_allclose(table[:, 0], t[i], atol=1e-9)
    # away from the resonance (its noise passes with an order crossing 46 Hz): 0.5 %
    for col, o, amp in ((1, 1.0, 0.8), (2, 3.0, 0.25)):
        away = np.abs(o * prof.rev_per_s(table[:, 0]) - RESONANCE_HZ) > 15
        assert away.mean() > 0.4
        assert np.abs(table[away, col] - comp[o][i][away]).max() <= 0.005 * amp, o
    assert OrderSpectrumResult.model_validate_json(open(out["result"]).read()).meta["waveform"]["orders"] == [1, 3]
    with open(out["bode"], "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_bode_and_polar_draw_the_tracks_and_the_campbell_plot_marks_the_fixed_line():
    """What the figures hold: the Bode plot's curves are the tracks' amplitude and phase against
    rpm; the polar plot's radius is the linear amplitude (dB re db_ref undone) at the phase; the
    Campbell panel has the found line across it at its frequency."""
    import matplotlib.pyplot as plt

    from engine.plots.orders import bode_figure, order_spectrum_figure, polar_figure

    t, x, prof = runup_with_resonance(seed=4)
    res = order_spectrum(x, 4000.0, true_shaft(prof), OrderParams(max_order=10, track_orders=[1, 4], db_ref=1e-3,
                                                                  fixed_hz=[46.0], map_bins=10))
    vt = res.tracks.vs_time
    fig = bode_figure(res)
    try:
        amp_ax, ph_ax = fig.axes
        np.testing.assert_allclose(amp_ax.get_lines()[1].get_xdata(), np.asarray(vt.rev_per_s) * 60)
        np.testing.assert_allclose(amp_ax.get_lines()[1].get_ydata(), vt.amplitude[1])
        ph = np.array([np.nan if v is None else v for v in vt.phase_deg[0]], dtype=float)
        np.testing.assert_allclose(ph_ax.get_lines()[0].get_ydata(), ph)
        assert "dB re 0.001" in amp_ax.get_ylabel()
    finally:
        plt.close(fig)
    fig = polar_figure(res)
    try:
        line = fig.axes[0].get_lines()[0]
        ok = np.isfinite(np.array([np.nan if v is None else v for v in vt.phase_deg[0]], dtype=float))
        np.testing.assert_allclose(line.get_ydata(), 1e-3 * 10 ** (np.asarray(vt.amplitude[0])[ok] / 20), rtol=1e-9)
    finally:
        plt.close(fig)
    fig = order_spectrum_figure(res)
    try:
        campbell = fig.axes[-2]  # the last panel (its colour bar after it)
        assert campbell.get_ylabel() == "frequency (Hz)"
        found = res.freq_map.fixed_lines[0].freq_hz
        assert abs(found - RESONANCE_HZ) <= res.freq_map.resolution_hz
        flat = [ln for ln in campbell.get_lines() if np.ptp(ln.get_ydata()) == 0 and ln.get_ydata()[0] == found]
        assert len(flat) == 1
    finally:
        plt.close(fig)


def test_job_refuses_outputs_without_what_they_need(tmp_path):
    from service.jobs.orders import OrderOutputs, run

    p = OrderParams.model_validate({"speed": {"t_s": [0, 1], "rev_per_s": [5, 5]}})
    for outputs, param in ((OrderOutputs(bode=str(tmp_path / "b.png")), "track_orders"),
                           (OrderOutputs(polar=str(tmp_path / "p.png")), "track_orders"),
                           (OrderOutputs(waveform_csv=str(tmp_path / "w.csv")), "waveform_orders"),
                           (OrderOutputs(waterfall=str(tmp_path / "wf.png")), "map")):
        with pytest.raises(BadParameter) as exc:
            run(str(tmp_path / "never-read.csv"), p, outputs)
        assert exc.value.param == param
