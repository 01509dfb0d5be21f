"""Row 8: one progress style (bar, count, ETA) for every long command; a line per update, no
``\\r``, when stderr is not a terminal; redrawn in place on one."""

from __future__ import annotations

import io
import re

from service.cli.progress import ProgressBar

from .conftest import cli

LINE = re.compile(r"^(tracking|rendering) \[[# ]{30}\] (\d+)/(\d+) frames  (?:[0-9.]+|--) frames/s, "
                  r"(ETA (?:\d+:)?\d+:\d\d|ETA --:--|done in (?:\d+:)?\d+:\d\d)$")


class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_log_lines_with_eta(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr("service.cli.progress.time.perf_counter", clock)
    out = io.StringIO()
    bar = ProgressBar("tracking", stream=out)
    assert not bar.tty  # a StringIO is no terminal
    for done in range(0, 101):
        clock.t += 0.5
        bar(done, 100)
    bar.close()
    text = out.getvalue()
    assert "\r" not in text and text.endswith("\n")
    lines = text.splitlines()
    assert 10 <= len(lines) <= 12, lines  # one per tenth, plus the start
    for ln in lines:
        assert LINE.match(ln), ln
    assert lines[1].startswith("tracking [###                           ] 10/100 frames  2.0 frames/s, ETA 0:45")
    assert lines[-1] == "tracking [##############################] 100/100 frames  2.0 frames/s, done in 0:50"


def test_slow_work_reports_every_10_s_in_a_log(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr("service.cli.progress.time.perf_counter", clock)
    out = io.StringIO()
    bar = ProgressBar("rendering", stream=out)
    for done in range(0, 6):  # 5 frames of 10 000, 6 s each
        bar(done, 10000)
        clock.t += 6.0
    assert len(out.getvalue().splitlines()) == 3  # at 0, 12 and 24 s


def test_terminal_redraws_in_place(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr("service.cli.progress.time.perf_counter", clock)
    out = io.StringIO()
    bar = ProgressBar("tracking", stream=out, tty=True)
    for done in range(0, 11):
        clock.t += 0.3
        bar(done, 10)
    bar.close()
    text = out.getvalue()
    assert text.count("\n") == 1 and text.endswith("\n") and text.count("\r") == 11
    assert "10/10 frames" in text.split("\r")[-1]


def test_delay_and_quiet(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr("service.cli.progress.time.perf_counter", clock)
    out = io.StringIO()
    bar = ProgressBar("orders", stream=out, unit="steps", delay_s=2.0)
    bar(0, 3)
    clock.t += 0.5
    bar(3, 3)
    bar.close()
    assert out.getvalue() == ""  # over before the delay: nothing shown
    quiet = ProgressBar(stream=out, enabled=False)
    quiet(1, 2)
    quiet.close()
    assert out.getvalue() == ""
    slow = ProgressBar("orders", stream=out, unit="steps", delay_s=2.0)
    slow(0, 3)
    clock.t += 3
    slow(1, 3)
    assert out.getvalue() == "orders [##########                    ] 1/3 steps  ETA 0:06\n"


def _progress_lines(stderr: str, label: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith(label + " [")]


def test_synth_shows_progress(tmp_path):
    r = cli("synth", "fan.mp4", "--seconds", "2", "--width", "320", "--height", "240", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.splitlines()) == 1  # the summary line stays alone on stdout
    assert "\r" not in r.stderr
    lines = _progress_lines(r.stderr, "rendering")
    assert len(lines) >= 2 and all(LINE.match(ln) for ln in lines), r.stderr
    assert lines[-1].startswith("rendering [##############################] 60/60 frames")
    quiet = cli("synth", "q.mp4", "--seconds", "0.5", "--width", "320", "--height", "240", "--quiet", cwd=tmp_path)
    assert quiet.returncode == 0 and quiet.stderr == ""


def test_track_progress_in_a_log(tracked):
    r, _ = tracked
    assert "\r" not in r.stderr
    lines = _progress_lines(r.stderr, "tracking")
    assert len(lines) >= 2 and all(LINE.match(ln) for ln in lines), r.stderr
    assert any("ETA" in ln for ln in lines)
    assert lines[-1].startswith("tracking [##############################] 90/90 frames")
