"""``ordertrack track`` says what the tracking verdict is (run as a subprocess on rendered videos).

unusable: the result is written, one stderr line names the reason, exit status 3;
degraded: one warning line on stderr, exit status 0; good: nothing on stderr.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run_track(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "service.cli", "track", *args, "--workers", "1"],
                          capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    from engine.synth.video import preset, render_video

    d = tmp_path_factory.mktemp("verdict_clips")
    noise, normal = str(d / "noise.mp4"), str(d / "normal.mp4")
    render_video(noise, preset("phone", width=640, height=360, seconds=2, scene="noise"))
    # 5 s, not 3: a 3 s run-up is nearly all filter ends and fast change, and whether any of it can be
    # confirmed was marginal (0 % valid on one machine, some on another); 5 s is about half valid
    render_video(normal, preset("phone", width=1280, height=720, seconds=5))
    return {"noise": noise, "normal": normal}


def test_unusable_exits_3_with_one_line_and_writes_the_result(clips, tmp_path):
    from engine.tacho.models import TrackResult

    out = tmp_path / "r.json"
    r = run_track(clips["noise"], "--out", str(out), "--quiet")
    assert r.returncode == 3, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    result = TrackResult.model_validate_json(out.read_text())  # written all the same
    q = result.meta.quality
    assert q.verdict == "unusable" and q.reasons
    assert "unusable" in lines[0] and q.reasons[0] in lines[0]  # names the reason


def test_degraded_warns_once_and_exits_0(clips, tmp_path):
    from engine.tacho.models import TrackResult

    out = tmp_path / "r.json"
    r = run_track(clips["normal"], "--out", str(out), "--quiet")
    result = TrackResult.model_validate_json(out.read_text())
    q = result.meta.quality
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    if q.verdict == "good":  # the engine's verdict of this clip may improve: then nothing is said
        assert lines == []
        return
    assert q.verdict == "degraded"
    assert len(lines) == 1 and "warning" in lines[0] and "degraded" in lines[0], r.stderr
    assert f"{100 * q.valid_fraction:.0f} %" in lines[0] and q.reasons[0] in lines[0]


def test_verdict_status_directly(capsys):
    from engine.tacho.models import Quality

    from service.cli.track import EXIT_UNUSABLE, verdict_status

    class R:  # only meta.quality is read
        def __init__(self, q):
            self.meta = type("M", (), {"quality": q})()

    assert verdict_status(R(None)) == 0 and verdict_status(R(Quality(verdict="good", valid_fraction=1.0))) == 0
    assert capsys.readouterr().err == ""
    assert verdict_status(R(Quality(verdict="degraded", valid_fraction=0.5, reasons=["a", "b"]))) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "50 %" in err and "a; b" in err
    assert verdict_status(R(Quality(verdict="unusable", valid_fraction=0.0, reasons=[]))) == EXIT_UNUSABLE == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unusable" in err


def test_a_candidate_next_to_standstill_reads_0_not_minus_0(capsys):
    from engine.tacho.models import Quality
    from engine.tacho.polar import _fmt_rpm

    from service.cli.track import verdict_status

    class R:
        def __init__(self):
            self.meta = type("M", (), {"quality": Quality(verdict="degraded", valid_fraction=0.0, reasons=["x"]),
                                       "ambiguity": {"symmetry": 9, "candidates_rpm": [-0.1, 199.9, -200.1]}})()

    assert verdict_status(R()) == 0
    err = capsys.readouterr().err
    assert "one of 0, 200, -200 rpm" in err, err
    assert [_fmt_rpm(v) for v in (-0.1, 0.4, 199.9, -200.1)] == ["0", "0", "+200", "-200"]
    # halves away from zero, in the warning as in the reason (Python's round took -247.5 to -248 but 352.5 to 352)
    R.__init__ = lambda self: setattr(self, "meta", type("M", (), {
        "quality": Quality(verdict="degraded", valid_fraction=0.0, reasons=["x"]),
        "ambiguity": {"symmetry": 3, "candidates_rpm": [-247.5, 352.5, -0.5]}})())
    verdict_status(R())
    assert "one of -248, 353, -1 rpm" in capsys.readouterr().err
    assert [_fmt_rpm(v) for v in (-247.5, 352.5, -0.5, 0.5)] == ["-248", "+353", "-1", "+1"]


def test_an_ambiguous_rotor_warns_once_with_its_candidates_and_exits_0(tmp_path):
    """A plain 4-bladed rotor at 60 deg/frame: measured, but only modulo 90 deg per frame."""
    from engine.synth.appearance import Appearance
    from engine.synth.video import preset, render_video
    from engine.tacho.models import TrackResult

    clip, out = str(tmp_path / "rotor4.mp4"), tmp_path / "r.json"
    # wobble_px=0: the renderer's hub otherwise wobbles once per turn, a (genuine) once-per-revolution feature
    render_video(clip, preset("phone", width=1280, height=720, seconds=3.0, profile="steady", max_rev_per_s=5.0,
                              seed=1, scene="round_hub", appearance=Appearance(n_blades=4), wobble_px=0.0))
    r = run_track(clip, "--method", "polar", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--rpm-range" in lines[0], r.stderr
    result = TrackResult.model_validate_json(out.read_text())
    q, amb = result.meta.quality, result.meta.ambiguity
    assert q.verdict == "degraded" and q.valid_fraction == 0.0 and not any(result.ias.valid)
    assert amb["symmetry"] == 4
    # the true 300 rpm is among the candidates, and the line names them
    near = min(amb["candidates_rpm"], key=lambda c: abs(c - 300.0))
    assert abs(near - 300.0) < 3.0 and f"{near:.0f}" in lines[0]
