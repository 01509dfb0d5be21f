"""What the command-line tests share: ``python -m service.cli`` as a subprocess and one short
rendered clip (3 s, 640x360, constant 5 rev/s: a track of it has the verdict good)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def cli(*args: str, cwd: str | os.PathLike | None = None, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    """``ordertrack ARGS`` (stdout, stderr captured: not a terminal)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), MPLBACKEND="Agg")
    env.pop("ORDERTRACK_PORT", None)
    return subprocess.run([sys.executable, "-m", "service.cli", *args], capture_output=True, text=True, env=env,
                          cwd=cwd or ROOT, timeout=timeout, **kw)


@pytest.fixture(scope="session")
def clip(tmp_path_factory) -> str:
    from engine.synth.video import preset, render_video

    path = tmp_path_factory.mktemp("cli_clip") / "fan.mp4"
    render_video(path, preset("phone", width=640, height=360, seconds=3.0, profile="constant", max_rev_per_s=5.0))
    return str(path)


@pytest.fixture(scope="session")
def tracked(clip, tmp_path_factory):
    """One ``track`` of the clip with every output: (CompletedProcess, folder)."""
    d = tmp_path_factory.mktemp("cli_tracked")
    r = cli("track", clip, "--workers", "1", "--out", str(d / "r.json"), "--csv", str(d / "s.csv"),
            "--plot", str(d / "ias.png"), "--overlay", str(d / "overlay.png"))
    assert r.returncode == 0, r.stderr
    return r, d
