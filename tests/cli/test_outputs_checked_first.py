"""Row 3: every output path is checked before the work starts: one line naming the flag and the
reason, exit status 2, nothing tracked, rendered or analysed, nothing left behind."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from service.cli.common import check_outputs
from service.jobs.base import CannotWrite

from .conftest import cli


def _one_error_line(r) -> str:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("ordertrack: error: "), r.stderr
    assert r.stdout == ""
    return lines[0]


@pytest.mark.parametrize("flag, name", [("--out", "r.json"), ("--csv", "s.csv"), ("--plot", "x.png"),
                                        ("--overlay", "x.png"), ("--overlay", "x.mp4")])
def test_track_missing_folder(clip, tmp_path, flag, name):
    t0 = time.monotonic()
    r = cli("track", clip, "--workers", "1", flag, f"nodir/{name}", cwd=tmp_path)
    line = _one_error_line(r)
    assert line == f"ordertrack: error: {flag} nodir/{name}: cannot write (directory nodir does not exist)"
    assert "tracking" not in r.stderr  # no progress: nothing was tracked
    assert time.monotonic() - t0 < 30  # tracking 90 frames would be on top of the start-up
    assert os.listdir(tmp_path) == []


def test_track_later_output_checked_too(clip, tmp_path):
    """All outputs are checked up front, not only the first: a good --out, a bad --plot."""
    r = cli("track", clip, "--workers", "1", "--out", "r.json", "--plot", "nodir/x.png", cwd=tmp_path)
    assert "--plot nodir/x.png: cannot write (directory nodir does not exist)" in _one_error_line(r)
    assert not (tmp_path / "r.json").exists()


def test_track_output_is_a_directory_or_under_a_file(clip, tmp_path):
    (tmp_path / "afile").write_text("x")
    (tmp_path / "d.json").mkdir()
    r = cli("track", clip, "--out", "d.json", cwd=tmp_path)
    assert _one_error_line(r).endswith("--out d.json: cannot write (it is a directory)")
    r = cli("track", clip, "--plot", "afile/x.png", cwd=tmp_path)
    assert _one_error_line(r).endswith("--plot afile/x.png: cannot write (afile is not a directory)")


def test_track_same_file_twice(clip, tmp_path):
    r = cli("track", clip, "--plot", "x.png", "--overlay", "x.png", cwd=tmp_path)
    assert _one_error_line(r).endswith("--overlay x.png: cannot write (--plot writes the same file)")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_track_unwritable_folder(clip, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        r = cli("track", clip, "--out", "ro/r.json", cwd=tmp_path)
        assert _one_error_line(r).endswith("--out ro/r.json: cannot write (directory ro is not writable)")
    finally:
        ro.chmod(0o755)


def test_check_outputs_probe_leaves_nothing(tmp_path):
    check_outputs({"result": str(tmp_path / "r.json"), "plot": None, "csv": "-"})
    assert os.listdir(tmp_path) == []
    with pytest.raises(CannotWrite) as exc:
        check_outputs({"result": str(tmp_path / "no" / "r.json")})
    assert exc.value.output == "result" and "does not exist" in exc.value.reason


@pytest.fixture(scope="module")
def signal(tmp_path_factory):
    d = tmp_path_factory.mktemp("orders_out")
    t = np.arange(0, 4, 1 / 2000)
    np.savetxt(d / "acc.csv", np.sin(2 * np.pi * 5 * t))
    np.savetxt(d / "rpm.csv", np.c_[[0, 4], [300, 300]], delimiter=",")
    return d


@pytest.mark.parametrize("flag, name", [("--out", "s.json"), ("--plot", "s.png"), ("--angle-out", "a.npy")])
def test_orders_missing_folder(signal, flag, name):
    r = cli("orders", "acc.csv", "--fs", "2000", "--rpm", "rpm.csv", flag, f"nodir/{name}", cwd=signal)
    want = f"ordertrack: error: {flag} nodir/{name}: cannot write (directory nodir does not exist)"
    assert _one_error_line(r) == want


def test_synth_missing_folder(tmp_path):
    r = cli("synth", "nodir/fan.mp4", "--seconds", "2", "--width", "320", "--height", "240", cwd=tmp_path)
    assert _one_error_line(r) == "ordertrack: error: OUT nodir/fan.mp4: cannot write (directory nodir does not exist)"
    assert "rendering" not in r.stderr and os.listdir(tmp_path) == []
