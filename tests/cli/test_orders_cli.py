"""``ordertrack orders`` run as a subprocess (issue 4)."""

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
