"""Row 5: ``track`` results as tables (``--csv``), one summary line on stdout, the JSON on
stdout only with ``--out -``."""

from __future__ import annotations

import csv
import json
import re

import numpy as np

from engine.tacho.models import TrackResult

from .conftest import cli

COLUMNS = ["t_s", "rev_per_s", "rpm", "valid", "differencing_rev_per_s", "differencing_valid",
           "hilbert_rev_per_s", "hilbert_valid", "correlation_rev_per_s", "correlation_valid"]
SUMMARY = re.compile(r"^tracked (\d+) frames at ([0-9.]+) fps, ([0-9.]+) s by (hex|polar): (\d+)(?: to (\d+))? rpm, "
                     r"verdict (good|degraded|unusable) \((\d+) % of the samples valid\); wrote (.+)$")


def _num(cell: str) -> float:
    return np.nan if cell == "" else float(cell)


def test_csv_matches_the_json(tracked):
    r, d = tracked
    res = TrackResult.model_validate_json((d / "r.json").read_text())
    with open(d / "s.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == COLUMNS
    body = rows[1:]
    assert len(body) == len(res.ias.t_s) == res.meta.n_frames
    cols = {name: [row[i] for row in body] for i, name in enumerate(COLUMNS)}
    assert np.allclose([float(v) for v in cols["t_s"]], res.ias.t_s, atol=1e-9)
    for name, series in (("", res.ias), ("differencing_", res.ias.methods.differencing),
                         ("hilbert_", res.ias.methods.hilbert), ("correlation_", res.ias.methods.correlation)):
        got = np.array([_num(v) for v in cols[name + "rev_per_s"]])
        want = np.array([np.nan if v is None else v for v in series.rev_per_s], float)
        assert np.array_equal(np.isnan(got), np.isnan(want)) and np.allclose(got[~np.isnan(got)], want[~np.isnan(want)])
        assert [v == "1" for v in cols[name + "valid"]] == list(series.valid)
        assert set(cols[name + "valid"]) <= {"0", "1"}
    rpm = np.array([_num(v) for v in cols["rpm"]])
    rev = np.array([_num(v) for v in cols["rev_per_s"]])
    ok = ~np.isnan(rpm)
    assert np.allclose(rpm[ok], 60 * rev[ok])


def test_summary_line_not_the_json(tracked):
    r, d = tracked
    res = TrackResult.model_validate_json((d / "r.json").read_text())
    lines = r.stdout.splitlines()
    assert len(lines) == 1, r.stdout[:500]
    m = SUMMARY.match(lines[0])
    assert m, lines[0]
    assert int(m.group(1)) == res.meta.n_frames == 90 and float(m.group(2)) == 30
    assert m.group(4) == res.meta.method == "hex"  # auto's choice, said on the line
    valid_rpm = [v for v, ok in zip(res.ias.rpm, res.ias.valid) if ok]
    assert int(m.group(5)) == round(min(valid_rpm)) and int(m.group(6) or m.group(5)) == round(max(valid_rpm))
    assert 280 <= int(m.group(5)) <= 320  # the clip turns at 5 rev/s = 300 rpm
    assert m.group(7) == res.meta.quality.verdict == "good"
    files = m.group(9).split(", ")
    assert [f.rsplit("/", 1)[-1] for f in files] == ["r.json", "s.csv", "ias.png", "overlay.png"]
    assert "ordertrack:" not in r.stderr  # a good verdict: no warning line


def test_out_dash_puts_the_json_on_stdout(clip, tmp_path):
    r = cli("track", clip, "--workers", "1", "--quiet", "--out", "-", "--csv", "s.csv", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    res = TrackResult.model_validate_json(r.stdout)  # stdout is the JSON and nothing else
    assert res.meta.n_frames == 90 and set(json.loads(r.stdout)) == {"meta", "frames", "ias"}
    err = r.stderr.splitlines()
    assert len(err) == 1 and err[0].startswith("tracked 90 frames at 30 fps") and "s.csv" in err[0], r.stderr
    assert (tmp_path / "s.csv").read_text().startswith(",".join(COLUMNS) + "\n")


def test_no_output_asked_says_so(clip, tmp_path):
    r = cli("track", clip, "--workers", "1", "--quiet", "--max-frames", "30", cwd=tmp_path)
    assert r.returncode in (0, 3), r.stderr  # 30 frames may be too short to confirm a speed
    line = r.stdout.strip()
    assert "\n" not in line and line.startswith("tracked 30 frames at 30 fps")
    assert line.endswith("no files written (give --out, --csv, --plot or --overlay)")
    assert list(tmp_path.iterdir()) == []


def test_csv_without_methods_and_bad_extension(tmp_path):
    from service.cli.track import speed_csv

    res = TrackResult.model_validate({
        "meta": {"n_frames": 2, "fps_nominal": 30, "width": 64, "height": 64, "roi": {"center_x": 32, "center_y": 32,
                 "size": 48}, "stages": 3, "profile": "fast", "seed": 0, "elapsed_s": 0.1},
        "frames": [],
        "ias": {"t_s": [0.0, 0.5], "rev_per_s": [None, 2.5], "rpm": [None, 150.0], "valid": [False, True],
                "methods": {"differencing": {"rev_per_s": [1.0, 2.5], "valid": [False, True]},
                            "hilbert": {"rev_per_s": [None, 2.4]}}},
    })
    assert speed_csv(res).splitlines() == [",".join(COLUMNS), "0,,,0,1,0,,,,", "0.5,2.5,150,1,2.5,1,2.4,,,"]
    r = cli("track", "fan.mp4", "--csv", "speed.txt", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.strip() == "ordertrack: error: --csv must end with .csv: speed.txt"
