"""``ordertrack orders`` (issue 4), through ``service.cli.main`` in this process; the process itself in
:func:`test_cli_as_a_process_exits_2_with_one_line` and the h5 test."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from engine.synth.signals import profile, render_tacho, synth_signal

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
FS = 8000.0


def run_cli(*args: str) -> subprocess.CompletedProcess:
    """``ordertrack orders ARGS`` in this process (as ``service.cli.main`` runs it, stdout and stderr
    captured): a subprocess per case spent most of this file's time importing. The real process, its
    exit status and its streams, is what :func:`test_cli_as_a_process_exits_2_with_one_line` and the
    h5 test run."""
    import contextlib
    import io

    from service.cli.main import main

    out, err = io.StringIO(), io.StringIO()
    argv = ["orders", *args]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse's errors and --help
            rc = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    return subprocess.CompletedProcess(argv, rc, out.getvalue(), err.getvalue())


def run_process(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "service.cli", "orders", *args],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=120,
    )


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("orders_cli")
    prof = profile("runup", 5.0)
    _, x = synth_signal(prof, FS, fixed_hz=400.0, seed=1)
    tacho, _ = render_tacho(prof, FS, pulses_per_rev=2, jitter_s=2e-6, seed=1)
    sig = d / "sig.csv"
    np.savetxt(sig, np.c_[x, tacho], delimiter=";", header="acc;tacho", comments="", fmt="%.9g")
    tk = np.linspace(0, 5, 51)
    rpm = d / "rpm.csv"
    np.savetxt(rpm, np.c_[tk, 60 * prof.rev_per_s(tk)], delimiter=",", header="t_s,rpm", comments="")
    return d, sig, rpm


def _peak(d: dict, order: float) -> tuple[float, float]:
    o, a = np.asarray(d["orders"]), np.asarray(d["amplitude"])
    sel = np.abs(o - order) < 0.2
    k = np.argmax(np.where(sel, a, -1))
    return o[k], a[k]


def test_cli_rpm_profile_map_plot(files):
    d, sig, rpm = files
    out, png = d / "spec.json", d / "spec.png"
    r = run_cli(str(sig), "--fs", str(FS), "--rpm", str(rpm), "--max-order", "10", "--map",
                "--out", str(out), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    for k in ("orders", "amplitude", "amplitude_kind", "window", "resolution_orders",
              "samples_per_rev", "revolutions", "speed_source", "meta", "map"):
        assert k in res
    assert res["amplitude_kind"] == "rms" and res["window"] == "flattop" and res["speed_source"] == "profile"
    assert set(res["map"]) == {"orders", "rev_per_s", "amplitude"}
    o, a = _peak(res, 2.5)
    assert abs(o - 2.5) <= 0.5 * res["resolution_orders"] + 1e-9 and a == pytest.approx(0.5 / np.sqrt(2), rel=0.005)
    assert png.stat().st_size > 1000


def test_cli_tacho_column_stdout(files):
    _, sig, _ = files
    d = sig.parent
    r = run_cli(str(sig), "--fs", str(FS), "--tacho-column", "1", "--pulses-per-rev", "2", "--max-order", "10",
                "--tsa", "--angle-out", str(d / "angle.npy"))
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["speed_source"] == "tacho" and "map" not in res
    assert len(res["tsa"]["x"]) == res["samples_per_rev"]
    ang = np.load(d / "angle.npy")  # columns: angle rev, t s, x
    assert ang.shape[1] == 3 and ang.shape[0] == pytest.approx(res["revolutions"] * res["samples_per_rev"])
    assert np.allclose(np.diff(ang[:, 0]), 1 / res["samples_per_rev"])
    o, a = _peak(res, 1.0)
    assert a == pytest.approx(1 / np.sqrt(2), rel=0.005)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--rpm", "{rpm}"], "give --fs"),
        (["--fs", "8000", "--rpm", "{rpm}", "--time-offset-s", "100"], "does not overlap"),
        (["--fs", "8000", "--rpm", "{rpm}", "--time-offset-s", "100"], "(check --time-offset-s)"),
        (["--fs", "8000", "--tacho-column", "1", "--trigger", "50"], "(check --trigger)"),
        (["--fs", "8000", "--rpm", "{rpm}", "--column", "5"], "column"),
        (["--fs", "8000", "--speed", "{d}/missing.json"], "cannot read"),
        (["--fs", "8000", "--rpm", "{rpm}", "--max-order", "-1"], "--max-order"),
        (["--fs", "8000", "--rpm", "{rpm}", "--window", "kaiser"], "--window: 'kaiser': kaiser needs a parameter"),
        (["--fs", "8000", "--rpm", "{rpm}", "--window", "nope:3"], "--window: 'nope:3': not a scipy.signal"),
        (["--fs", "8000", "--rpm", "{rpm}", "--tracks-csv", "{d}/t.csv"], "--tracks-csv: give the orders"),
        (["--fs", "8000", "--rpm", "{rpm}", "--tracks", "1,x"], "--tracks: not a comma-separated"),
        (["--fs", "8000"], "one of the arguments"),
        (["--fs", "8000", "--rpm", "{rpm}", "--sensitivity", "100mA/g"], "--sensitivity: '100mA/g': 'mA' is not V"),
        (["--fs", "8000", "--rpm", "{rpm}", "--bode", "{d}/b.png"], "--bode: give the orders to track"),
        (["--fs", "8000", "--rpm", "{rpm}", "--rpm-step", "-1"], "--rpm-step: Input should be greater than 0"),
        (["--fs", "8000", "--rpm", "{rpm}", "--map", "--rpm-step", "1e-6"], "more than 2000: raise it (to "),
        (["--fs", "8000", "--rpm", "{rpm}", "--map", "--rpm-step", "1e-6"], "(check --rpm-step)"),
        (["--fs", "8000", "--rpm", "{rpm}", "--tracks", "1", "--time-step", "1e-9"], "(check --time-step)"),
        (["--fs", "8000", "--rpm", "{rpm}", "--highpass-hz", "5000"], "(check --highpass-hz)"),
        (["--fs", "8000", "--rpm", "{rpm}", "--waveform", "1"], "--waveform: give the table to write"),
        # infinity is no number to analyse with (--db-ref inf gave -300 dB everywhere and exit 0)
        (["--fs", "8000", "--rpm", "{rpm}", "--db-ref", "inf"], "--db-ref: Input should be a finite number"),
        (["--fs", "8000", "--rpm", "{rpm}", "--fixed-hz", "46,inf"], "--fixed-hz: every value must be a finite"),
        (["--fs", "8000", "--rpm", "{rpm}", "--freq-map", "--freq-max", "inf"],
         "--freq-max: Input should be a finite number"),
        (["--fs", "8000", "--rpm", "{rpm}", "--time-offset-s", "nan"], "--time-offset-s: Input should be a finite"),
        (["--fs", "8000", "--rpm", "{rpm}", "--waveform", "1,nan", "--waveform-csv", "{d}/w.csv"],
         "--waveform: every value must be a finite number"),
        (["--fs", "8000", "--rpm", "{rpm}", "--waveform", "0", "--waveform-csv", "{d}/w.csv"],
         "--waveform: Input should be greater than 0"),
        (["--fs", "8000", "--rpm", "{rpm}", "--waveform", "0.2", "--waveform-csv", "{d}/w.csv"],
         "--waveform: order 0.2 is closer to 0 than 3/4 of the waveform bandwidth 0.5"),
        (["--fs", "8000", "--rpm", "{sig}"], "not strictly increasing"),
    ],
)
def test_cli_bad_input_exit_2_one_line(files, args, needle):
    d, sig, rpm = files
    args = [a.format(d=d, sig=sig, rpm=rpm) for a in args]
    r = run_cli(str(sig), *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ordertrack: error:"), r.stderr
    assert needle in lines[0]


def test_cli_warns_of_options_that_change_nothing(files):
    """--freq-max without a frequency map and --average peak-hold without a map or tracks are
    ignored: one warning line each naming the flag; a --highpass-hz above every order's
    frequency (10 x 50 rev/s) one more; the run still succeeds and its result carries them."""
    d, sig, rpm = files
    out = d / "ignored.json"
    r = run_cli(str(sig), "--fs", str(FS), "--rpm", str(rpm), "--max-order", "10", "--freq-max", "100",
                "--average", "peak-hold", "--highpass-hz", "600", "--out", str(out))
    assert r.returncode == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if ln.startswith("ordertrack: warning:")]
    assert len(warn) == 3, r.stderr
    assert warn[0].startswith("ordertrack: warning: freq_max_hz: ignored") and warn[0].endswith("(check --freq-max)")
    assert warn[1].startswith("ordertrack: warning: average: peak-hold ignored") and warn[1].endswith("(check --average)")
    assert warn[2].startswith("ordertrack: warning: highpass_hz: 600 Hz is above") and warn[2].endswith(
        "(check --highpass-hz)")
    assert [w.split(":")[0] for w in json.loads(out.read_text())["warnings"]] == ["freq_max_hz", "average",
                                                                                 "highpass_hz"]


def test_cli_campbell_map_fixed_line_db_and_waveform(files):
    """The run-up's fixed 400 Hz line (synth_signal), stated 2 % off: found at 400 Hz and named in
    the summary line; amplitudes in dB re 1e-3 as the result says; the waveform table of order 1
    against its analytic amplitude (1 peak)."""
    d, sig, rpm = files
    out, wave = d / "campbell.json", d / "wave.csv"
    r = run_cli(str(sig), "--fs", str(FS), "--rpm", str(rpm), "--column", "acc", "--max-order", "10",
                "--fixed-hz", "392", "--freq-max", "500", "--db-ref", "1e-3", "--waveform", "1",
                "--waveform-csv", str(wave), "--out", str(out))
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    line = res["freq_map"]["fixed_lines"][0]
    assert abs(line["freq_hz"] - 400.0) <= res["freq_map"]["resolution_hz"] and line["stated_hz"] == 392.0
    assert f"fixed lines {line['freq_hz']:.4g} Hz (stated 392)" in r.stderr
    assert res["amplitude_unit"] == "dB re 0.001 signal units rms" and "top orders 1 (56.9" in r.stderr, r.stderr
    table = np.loadtxt(wave, delimiter=",", skiprows=1)
    assert table.shape[1] == 2 and np.abs(table[:, 1]).max() == pytest.approx(1.0, rel=0.01)


# --- row 4 of "the first hour": the signal and the speed record span different times -------------

@pytest.mark.parametrize("fs, sig_s", [(2000.0, "20 s"), (32000.0, "1.25 s")])
def test_cli_warns_when_spans_differ(files, fs, sig_s):
    """A 5 s rpm profile with an 8 kHz signal read at the wrong rate: it spans 20 s (or 1.25 s)."""
    d, sig, rpm = files
    r = run_cli(str(sig), "--fs", str(fs), "--rpm", str(rpm), "--max-order", "5", "--out", str(d / "w.json"))
    assert r.returncode == 0, r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("ordertrack: warning:")]
    assert len(warnings) == 1, r.stderr
    w = warnings[0]
    assert f"the signal spans {sig_s} (40000 samples at {fs:g} Hz) but the speed record 5 s (0..5 s)" in w, w
    assert "check --fs" in w


def test_cli_no_warning_when_spans_agree(files):
    d, sig, rpm = files
    r = run_cli(str(sig), "--fs", str(FS), "--rpm", str(rpm), "--max-order", "5", "--out", str(d / "ok.json"))
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr
    assert r.stderr.startswith("orders: ") and len(r.stderr.splitlines()) == 1


def test_span_warning_rules():
    from service.cli.orders import span_warning

    meta = {"signal_span_s": [0.0, 10.0], "speed_span_s": [0.0, 9.8], "n_samples": 100, "fs_hz": 10.0,
            "speed": {"source": "ias"}}
    assert span_warning(meta) is None  # 2 %: within a few %
    assert "the signal spans 10 s" in span_warning({**meta, "speed_span_s": [0.0, 9.0]})
    assert span_warning({**meta, "speed_span_s": [0.0, 2.0], "speed": {"source": "tacho"}}) is None
    assert span_warning({}) is None


# --- issue 15: phase, tracks table, any window, top orders, the max_order clamp ------------------

#: order -> (peak amplitude, cosine phase deg) of the signal with known phases
PHASED = {1.0: (1.0, 40.0), 2.5: (0.5, -160.0)}


@pytest.fixture(scope="module")
def phased(files):
    """Orders with known phases on the run-up of ``files`` (its rpm profile starts at t = 0, the
    shaft's angle zero)."""
    d, _, rpm = files
    prof = profile("runup", 5.0)
    th = prof.angle_rev(np.arange(int(FS * 5.0)) / FS)
    x = sum(a * np.cos(2 * np.pi * o * th + np.radians(ph)) for o, (a, ph) in PHASED.items())
    x = x + 0.3 * np.cos(2 * np.pi * 4.0 * th) + 0.005 * np.random.default_rng(2).standard_normal(th.size)
    sig = d / "phased.csv"
    np.savetxt(sig, x[:, None], fmt="%.10g")
    return sig, rpm, prof


def _dphase(a, b):
    return (np.asarray(a, dtype=float) - b + 180.0) % 360.0 - 180.0


def test_cli_tracks_csv_and_phase(phased):
    sig, rpm, prof = phased
    out, table = sig.parent / "ph.json", sig.parent / "tracks.csv"
    r = run_cli(str(sig), "--fs", str(FS), "--rpm", str(rpm), "--max-order", "10", "--amplitude", "peak",
                "--tracks", "1,2.5", "--tracks-csv", str(table), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert str(table) in r.stderr.splitlines()[-1]
    res = json.loads(out.read_text())
    o = np.asarray(res["orders"])
    assert len(res["phase_deg"]) == o.size
    for order, (a, ph) in PHASED.items():
        k = int(np.argmin(np.abs(o - order)))
        assert res["amplitude"][k] == pytest.approx(a, rel=0.003)
        assert abs(_dphase(res["phase_deg"][k], ph)) <= 0.5
    header = table.read_text().splitlines()[0]
    assert header == "t_s,rpm,order_1_amplitude,order_1_phase_deg,order_2.5_amplitude,order_2.5_phase_deg"
    import csv

    with open(table, newline="") as fh:
        got = list(csv.DictReader(fh))
    rows = {k: np.array([float(r[k]) for r in got]) for k in got[0]}  # every phase is defined here
    assert len(got) == len(res["tracks"]["vs_time"]["t_s"]) > 20
    np.testing.assert_allclose(rows["rpm"], 60 * prof.rev_per_s(rows["t_s"]), rtol=0.003)
    for order, (a, ph) in PHASED.items():
        name = f"order_{order:g}"
        np.testing.assert_allclose(rows[name + "_amplitude"], a, rtol=0.01)
        assert np.abs(_dphase(rows[name + "_phase_deg"], ph)).max() <= 0.5


def test_cli_window_kaiser_and_chebwin(phased):
    sig, rpm, _ = phased
    for name in ("kaiser:8.6", "chebwin:100"):
        r = run_cli(str(sig), "--fs", str(FS), "--rpm", str(rpm), "--max-order", "10", "--amplitude", "peak",
                    "--window", name)
        assert r.returncode == 0, r.stderr
        res = json.loads(r.stdout)
        assert res["window"] == name
        o = np.asarray(res["orders"])
        for order, (a, ph) in PHASED.items():
            k = int(np.argmin(np.abs(o - order)))
            assert res["amplitude"][k] == pytest.approx(a, rel=0.003), (name, order)
            assert abs(_dphase(res["phase_deg"][k], ph)) <= 0.5


def test_cli_max_order_clamped_with_one_warning_line(phased):
    """Top speed 50 rev/s at 8 kHz: 0.8 x 4000 / 50 = 64 orders at most."""
    sig, rpm, _ = phased
    r = run_cli(str(sig), "--fs", str(FS), "--rpm", str(rpm), "--max-order", "100", "--out", str(sig.parent / "c.json"))
    assert r.returncode == 0, r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if "warning:" in ln]
    assert len(warnings) == 1, r.stderr
    assert warnings[0].startswith("ordertrack: warning: max_order 100 ") and "max_order_used 64" in warnings[0]
    res = json.loads((sig.parent / "c.json").read_text())
    assert res["max_order_used"] == 64 and res["warnings"] and res["orders"][-1] <= 64


def test_cli_top_orders_skip_dc_and_shoulders(files):
    """A DC offset and flattop at resolution 0.125 (main lobe +-0.625 orders): the top orders are
    the three orders, not DC's lobe or order 2's shoulders."""
    d, _, rpm = files
    prof = profile("runup", 5.0)
    th = prof.angle_rev(np.arange(int(FS * 5.0)) / FS)
    x = 3.0 + np.cos(2 * np.pi * 2 * th) + 0.5 * np.cos(2 * np.pi * 5 * th) + 0.3 * np.cos(2 * np.pi * 8 * th)
    sig = d / "dc.csv"
    np.savetxt(sig, x[:, None], fmt="%.10g")
    r = run_cli(str(sig), "--fs", str(FS), "--rpm", str(rpm), "--max-order", "10", "--resolution", "0.125",
                "--out", str(d / "dc.json"))
    assert r.returncode == 0, r.stderr
    top = r.stderr.split("top orders ")[1].split(";")[0]
    assert [float(p.split(" (")[0]) for p in top.split(", ")] == [2.0, 5.0, 8.0], r.stderr


# --- issue 15 items 5-6: columns by name, time columns, file formats, speed inputs ----------------

from tests.orders.test_formats import (  # noqa: E402  (the writers of every format, one synthetic record)
    FORMATS,
    record,
    wheel_60_2,
    write_text,
)


@pytest.fixture(scope="module")
def named(tmp_path_factory):
    """A CSV with a header row (t, acc, tacho) of the 5 s run-up: no --fs needed."""
    d = tmp_path_factory.mktemp("orders_named")
    t, acc, tacho, prof = record()
    write_text(d / "rec.csv", t, acc, tacho)
    return d, d / "rec.csv", prof


def _check_default_orders(res: dict, tol_rel: float = 0.005) -> None:
    from engine.synth.signals import DEFAULT_ORDERS

    for order, amp in DEFAULT_ORDERS:
        o, a = _peak(res, order)
        assert abs(o - order) <= 0.5 * res["resolution_orders"] + 1e-9
        assert a == pytest.approx(amp / np.sqrt(2), rel=tol_rel), order


def _one_error_line(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ordertrack: error:"), r.stderr
    return lines[0]


def test_cli_as_a_process_exits_2_with_one_line(named):
    """The real process: a bad column is one stderr line and exit status 2, a good run prints JSON."""
    _, sig, _ = named
    line = _one_error_line(run_process(str(sig), "--tacho-column", "tach", "--max-order", "10"))
    assert f"tacho column 'tach': {sig} has no column of that name" in line, line
    r = run_process(str(sig), "--column", "acc", "--tacho-column", "tacho", "--max-order", "10")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["meta"]["fs_hz"] == pytest.approx(FS)


def test_cli_columns_by_name_fs_from_the_time_column(named):
    d, sig, _ = named
    r = run_cli(str(sig), "--column", "acc", "--tacho-column", "tacho", "--max-order", "10")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["meta"]["fs_hz"] == pytest.approx(FS) and res["meta"]["fs_source"] == "time column 't'"
    assert res["meta"]["signal_column"] == "acc" and res["meta"]["tacho_column"] == "tacho"
    _check_default_orders(res)
    # left out, --column is the first column that is neither time nor tacho
    r2 = run_cli(str(sig), "--tacho-column", "2", "--max-order", "10")
    assert r2.returncode == 0, r2.stderr
    assert json.loads(r2.stdout)["meta"]["signal_column"] == "acc"


@pytest.mark.parametrize("fmt", ["csv_decimal_comma", "tsv_time_ms", "mat_v5", "mat_v73", "hdf5", "wav_2ch",
                                 "tdms", "uff58"])
def test_cli_reads_every_format(tmp_path, fmt):
    name, write, col, tcol, fs_source = FORMATS[fmt]
    t, acc, tacho, _ = record()
    write(tmp_path / name, t, acc, tacho)
    r = run_cli(str(tmp_path / name), "--column", str(col), "--tacho-column", str(tcol), "--max-order", "10")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["meta"]["fs_source"] == fs_source and res["meta"]["fs_hz"] == pytest.approx(FS, rel=1e-9)
    _check_default_orders(res)


@pytest.mark.parametrize("args, needle", [
    (["--column", "t"], "column 't': column 0 't' of {sig} is its time column (it gives the sample times, not a "
                        "signal); choose a signal column: 1 'acc', 2 'tacho' (check --column)"),
    (["--column", "0"], "is its time column"),
    (["--column", "ay"], "column 'ay': {sig} has no column of that name (its columns: 0 't', 1 'acc', 2 'tacho') "
                         "(check --column)"),
    (["--tacho-column", "tach"], "tacho column 'tach': {sig} has no column of that name"),
    (["--tacho-column", "9"], "tacho column 9: {sig} has 3 column(s)"),
    (["--time-column", "acc", "--column", "tacho"], "time column 1 'acc' does not increase"),
    (["--fs", "4000"], "{sig}: fs 4000 contradicts time column 't' (8000 Hz) (check --fs)"),
    (["--missing-teeth", "2", "--pulses-per-rev", "60"], "missing_teeth 2: no gap of 3 tooth pitches among the "
                                                         "150 pulses"),
    (["--missing-teeth", "-1"], "--missing-teeth: Input should be greater than or equal to 0"),
])
def test_cli_bad_columns_exit_2(named, args, needle):
    _, sig, _ = named
    if "--tacho-column" not in args:
        args = [*args, "--tacho-column", "tacho"]
    line = _one_error_line(run_cli(str(sig), *args, "--max-order", "10"))
    assert needle.format(sig=sig) in line, line


@pytest.mark.parametrize("edit, needle", [
    # 40000 rows after the header line: the last is line 40001
    ("short_last", "line 40001: 2 field(s), the table has 3: a short row (the last row: is the file cut off?)"),
    ("text_cell", "line 101, column 1 ('acc'): 'n/a' is not a number"),
    ("gap", "time column 0 't' is not uniform: it steps 0.0005 s from line 2001 to the next row"),
    ("empty_cell", "column 1 'acc' is empty or NaN at line 51"),
])
def test_cli_bad_tables_name_the_line(named, tmp_path, edit, needle):
    _, sig, _ = named
    lines = sig.read_text().splitlines()
    if edit == "short_last":
        lines[-1] = lines[-1].rsplit(",", 1)[0]
    elif edit == "text_cell":
        f = lines[100].split(",")
        lines[100] = ",".join([f[0], "n/a", f[2]])
    elif edit == "gap":
        del lines[2001:2004]  # three rows (samples) missing after line 2001
    else:
        f = lines[50].split(",")
        lines[50] = ",".join([f[0], "", f[2]])
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    line = _one_error_line(run_cli(str(bad), "--tacho-column", "tacho", "--max-order", "10"))
    assert needle in line, line


def test_cli_missing_extra_is_one_line(named, tmp_path):
    """h5py not installed (a stub that fails to import, first on the path): one line naming the extra."""
    from tests.orders.test_formats import write_hdf5

    t, acc, tacho, _ = record()
    write_hdf5(tmp_path / "rec.h5", t, acc, tacho)
    stub = tmp_path / "stub" / "h5py"
    stub.mkdir(parents=True)
    (stub / "__init__.py").write_text("raise ImportError('no h5py here')\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(stub.parent), ROOT]), MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, "-m", "service.cli", "orders", str(tmp_path / "rec.h5"), "--column", "acc",
                        "--tacho-column", "tacho"], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    line = _one_error_line(r)
    assert "reading HDF5 needs the Python package h5py, which is not installed: pip install 'ordertrack[formats]'" \
        in line, line


def test_cli_pulse_times_column_and_speed_csv(named, tmp_path):
    """Tacho event times in a column of the signal file, shorter than the others (empty cells), as
    wind-turbine records store them; --speed-csv writes the derived speed against time."""
    from engine.synth.signals import render_tacho

    _, sig, prof = named
    _, t_rise = render_tacho(prof, FS, pulses_per_rev=1, seed=5)
    lines = sig.read_text().splitlines()
    rows = [lines[0] + ",tacho_times_s"] + [ln + "," + (f"{t_rise[i]:.12g}" if i < t_rise.size else "")
                                            for i, ln in enumerate(lines[1:])]
    wt = tmp_path / "wt.csv"
    wt.write_text("\n".join(rows) + "\n")
    speed_csv = tmp_path / "speed.csv"
    r = run_cli(str(wt), "--column", "acc", "--pulse-times", f"{wt}:tacho_times_s", "--max-order", "10",
                "--speed-csv", str(speed_csv), "--out", str(tmp_path / "o.json"))
    assert r.returncode == 0, r.stderr
    assert str(speed_csv) in r.stderr
    res = json.loads((tmp_path / "o.json").read_text())
    assert res["speed_source"] == "tacho" and res["meta"]["speed"]["input"] == "pulse times"
    _check_default_orders(res)
    table = np.loadtxt(speed_csv, delimiter=",", skiprows=1)
    assert speed_csv.read_text().splitlines()[0] == "t_s,rev_per_s,rpm"
    assert table.shape[0] == t_rise.size - 1  # one row per interval between pulses
    np.testing.assert_allclose(table[:, 1], prof.rev_per_s(table[:, 0]), rtol=3e-3)
    np.testing.assert_allclose(table[:, 2], 60 * table[:, 1], rtol=1e-9)


def test_cli_pulse_times_60_2_wheel(named, tmp_path):
    """A separate list of 60-2 wheel pulse times: --missing-teeth 2 states it; the gap is angle 0
    and no pulse counts as missed."""
    from engine.synth.signals import Profile

    prof = Profile("linear", 4.0, 5.0, 15.0)
    tp = wheel_60_2(prof)
    fs = 4000.0
    t = np.arange(int(fs * prof.duration_s)) / fs
    x = np.cos(2 * np.pi * 3 * prof.angle_rev(t)) + 0.005 * np.random.default_rng(3).standard_normal(t.size)
    np.savetxt(tmp_path / "acc.csv", x, header="acc", comments="", fmt="%.10g")
    np.savetxt(tmp_path / "pulses.txt", tp, fmt="%.12g")
    base = [str(tmp_path / "acc.csv"), "--fs", str(fs), "--pulse-times", str(tmp_path / "pulses.txt"),
            "--pulses-per-rev", "60", "--max-order", "10", "--amplitude", "peak"]
    r = run_cli(*base, "--missing-teeth", "2")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    sp = res["meta"]["speed"]
    assert sp["missing_teeth"] == 2 and sp["n_missed"] == 0 and sp["gaps"] >= 39
    assert "missing-teeth gap" in res["meta"]["phase_reference"]
    o, a = _peak(res, 3.0)
    assert o == 3.0 and a == pytest.approx(1.0, rel=0.003)
    k = res["orders"].index(3.0)
    # angle 0 is tooth 60 (the first after the first gap), at true angle 1 + 0.25 / 60 rev
    assert abs(_dphase(res["phase_deg"][k], 360.0 * 3 * (1 + 0.25 / 60))) <= 0.5
    line = _one_error_line(run_cli(*base[:-4], "--pulses-per-rev", "50", "--missing-teeth", "2"))
    assert "not a multiple of pulses_per_rev 50" in line and line.endswith("(check --missing-teeth)")


@pytest.mark.parametrize("header, scale", [("t_s,rev_per_s", 1.0), ("time,rps", 1.0), ("t;speed [rpm]", 60.0),
                                           ("t,hz", 1.0)])
def test_cli_rpm_profile_unit_by_name(named, tmp_path, header, scale):
    _, sig, prof = named
    tk = np.linspace(0, 5, 51)
    delim = ";" if ";" in header else ","
    np.savetxt(tmp_path / "p.csv", np.c_[tk, scale * prof.rev_per_s(tk)], delimiter=delim, header=header,
               comments="", fmt="%.10g")
    r = run_cli(str(sig), "--column", "acc", "--rpm", str(tmp_path / "p.csv"), "--max-order", "10")
    assert r.returncode == 0, r.stderr
    _check_default_orders(json.loads(r.stdout))


def test_cli_several_channels_in_one_run(tmp_path):
    """--column ax,ay: one spectrum per channel, keyed by name, each with its own truth (ay: the
    orders at other amplitudes and phases); the tracks table has a column set per channel."""
    from engine.synth.signals import profile

    prof = profile("runup", 5.0)
    t = np.arange(int(FS * 5.0)) / FS
    th = prof.angle_rev(t)
    truth = {"ax": {1.0: (1.0, 40.0), 2.5: (0.5, -160.0)}, "ay": {1.0: (0.3, -20.0), 2.5: (0.8, 75.0)}}
    rng = np.random.default_rng(11)
    cols = {k: sum(a * np.cos(2 * np.pi * o * th + np.radians(ph)) for o, (a, ph) in v.items())
            + 0.005 * rng.standard_normal(t.size) for k, v in truth.items()}
    tk = np.linspace(0, 5, 51)
    np.savetxt(tmp_path / "rpm.csv", np.c_[tk, prof.rev_per_s(tk)], delimiter=",", header="t_s,rev_per_s",
               comments="")
    np.savetxt(tmp_path / "xy.csv", np.c_[t, cols["ax"], cols["ay"]], delimiter=";", header="t;ax;ay", comments="",
               fmt="%.10g")
    table = tmp_path / "tracks.csv"
    r = run_cli(str(tmp_path / "xy.csv"), "--column", "ax,ay", "--rpm", str(tmp_path / "rpm.csv"), "--max-order",
                "10", "--amplitude", "peak", "--tracks", "1,2.5", "--tracks-csv", str(table),
                "--angle-out", str(tmp_path / "angle.csv"), "--out", str(tmp_path / "o.json"))
    assert r.returncode == 0, r.stderr
    assert "top orders ax: 1 " in r.stderr and "; ay: 2.5 " in r.stderr, r.stderr
    res = json.loads((tmp_path / "o.json").read_text())
    assert list(res["channels"]) == ["ax", "ay"] and res["meta"]["columns"] == ["ax", "ay"]
    assert res["channels"]["ax"]["amplitude"] == res["amplitude"]  # the top level is the first channel
    o = np.asarray(res["orders"])
    for key, spec in truth.items():
        ch = res["channels"][key]
        assert ch["column"] == {"ax": 1, "ay": 2}[key]
        for order, (a, ph) in spec.items():
            k = int(np.argmin(np.abs(o - order)))
            assert ch["amplitude"][k] == pytest.approx(a, rel=0.003), (key, order)
            assert abs(_dphase(ch["phase_deg"][k], ph)) <= 0.5, (key, order)
            assert ch["tracks"]["orders"] == [1.0, 2.5]
    import csv

    with open(table, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:4] == ["t_s", "rpm", "ax:order_1_amplitude", "ax:order_1_phase_deg"]
    for key, spec in truth.items():
        for order, (a, _) in spec.items():
            amp = np.array([float(row[f"{key}:order_{order:g}_amplitude"]) for row in rows])
            np.testing.assert_allclose(amp, a, rtol=0.01)
    angle = np.loadtxt(tmp_path / "angle.csv", delimiter=",", skiprows=1)
    assert (tmp_path / "angle.csv").read_text().splitlines()[0] == "angle_rev,t_s,ax,ay" and angle.shape[1] == 4
    for j, key in ((2, "ax"), (3, "ay")):  # each channel's samples at the shared angles: its own orders
        want = sum(a * np.cos(2 * np.pi * o * angle[:, 0] + np.radians(ph)) for o, (a, ph) in truth[key].items())
        assert np.sqrt(np.mean((angle[:, j] - want) ** 2)) < 0.02, key
    # by index in a file without names (a 3-channel WAV): keyed by index
    from scipy.io import wavfile

    wavfile.write(tmp_path / "xy.wav", int(FS), np.c_[cols["ax"], cols["ay"], cols["ax"]].astype(np.float32))
    r = run_cli(str(tmp_path / "xy.wav"), "--column", "1,2", "--rpm", str(tmp_path / "rpm.csv"), "--max-order", "10",
                "--amplitude", "peak")
    assert r.returncode == 0, r.stderr
    chans = json.loads(r.stdout)["channels"]
    assert list(chans) == ["1", "2"]
    k = int(np.argmin(np.abs(o - 2.5)))
    assert chans["1"]["amplitude"][k] == pytest.approx(0.8, rel=0.003)
    assert chans["2"]["amplitude"][k] == pytest.approx(0.5, rel=0.003)


@pytest.mark.parametrize("columns, needle", [
    ("ax,ax", "columns: 1 'ax' is given twice (check --column)"),
    ("ax,t", "columns 't': column 0 't' of"),
    ("ax,az", "columns 'az': "),
])
def test_cli_several_channels_bad(tmp_path, columns, needle):
    n = 4000
    t = np.arange(n) / FS
    np.savetxt(tmp_path / "xy.csv", np.c_[t, np.sin(t * 300), np.cos(t * 300)], delimiter=",", header="t,ax,ay",
               comments="")
    np.savetxt(tmp_path / "rpm.csv", [[0, 600], [0.5, 600]], delimiter=",", header="t,rpm", comments="")
    line = _one_error_line(run_cli(str(tmp_path / "xy.csv"), "--column", columns, "--rpm", str(tmp_path / "rpm.csv")))
    assert needle in line, line


def test_cli_speed_csv_checked_before_the_analysis(named, tmp_path):
    _, sig, _ = named
    bad = tmp_path / "no" / "such" / "dir" / "speed.csv"
    line = _one_error_line(run_cli(str(sig), "--tacho-column", "tacho", "--speed-csv", str(bad)))
    assert line.startswith(f"ordertrack: error: --speed-csv {bad}: cannot write"), line
