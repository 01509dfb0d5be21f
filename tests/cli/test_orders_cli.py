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
        (["--fs", "8000", "--rpm", "{rpm}", "--window", "kaiser"], "invalid choice"),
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
