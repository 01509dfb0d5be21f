"""The one progress style of every long ``ordertrack`` command, on stderr (no dependency).

    tracking [###############               ] 45/90 frames  31.2 frames/s, ETA 0:01
    tracking [##############################] 90/90 frames  31.0 frames/s, done in 0:03

On a terminal the line is redrawn in place (``\\r``, at most 5 times a second).
Anywhere else (a log file, a pipe, CI) each update is a line of its own, and
there are few of them: one per tenth of the work or per 10 s, whichever comes
first, plus the last one.
"""

from __future__ import annotations

import sys
import time

#: width of the bar, characters
WIDTH = 30


def _clock(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class ProgressBar:
    """``bar(done, total)`` reports progress; ``bar.close()`` ends the line.

    Parameters
    ----------
    label : str
        What is being done ("tracking", "rendering", ...).
    unit : str
        What ``done`` counts ("frames", "steps").
    stream : file, optional
        Default ``sys.stderr``.
    enabled : bool
        False: silent (``--quiet``).
    delay_s : float
        Show nothing until the work has taken this long (a command that is
        over in a moment prints no progress at all).
    tty : bool, optional
        Redraw in place; default: whether ``stream`` is a terminal.
    """

    def __init__(self, label: str = "tracking", stream=None, enabled: bool = True, *, unit: str = "frames",
                 delay_s: float = 0.0, tty: bool | None = None):
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.delay_s = delay_s
        self.tty = _isatty(self.stream) if tty is None else tty
        self.t0 = time.perf_counter()
        self._last_t = -1e9  # time of the last line written
        self._last_step = -1  # tenth of the work of the last line (not a terminal)
        self._shown = False  # something was written
        self._open = False  # a terminal line waits for its newline
        self._final = False  # the 100 % line was written
        self._first: tuple[int, float] | None = None  # (done, time) of the first report

    def _rate(self, done: int, now: float) -> float | None:
        """Work per second since the first report (start-up before it, e.g. finding the ROI, is not work)."""
        if self._first is None:
            return None
        d0, t0 = self._first
        if done <= d0 or now - t0 < 1e-3:
            return None
        return (done - d0) / (now - t0)

    def line(self, done: int, total: int | None, now: float | None = None) -> str:
        """The text of one update."""
        now = time.perf_counter() if now is None else now
        if self._first is None:
            self._first = (done, now)
        elapsed = max(now - self.t0, 0.0)
        rate = self._rate(done, now)
        extras = []
        if self.unit == "frames":
            extras.append(f"{rate:.1f} {self.unit}/s" if rate is not None else f"-- {self.unit}/s")
        if not total or total <= 0:
            return f"{self.label} {done} {self.unit}  " + ", ".join(extras + [f"{_clock(elapsed)} elapsed"])
        frac = min(1.0, max(0.0, done / total))
        if done >= total:
            extras.append(f"done in {_clock(elapsed)}")
        elif rate:
            extras.append(f"ETA {_clock((total - done) / rate)}")
        else:
            extras.append("ETA --:--")
        bar = "#" * int(WIDTH * frac)
        return f"{self.label} [{bar:<{WIDTH}}] {done}/{total} {self.unit}  " + ", ".join(extras)

    def __call__(self, done: int, total: int | None) -> None:
        if not self.enabled or self._final:
            return
        now = time.perf_counter()
        if self._first is None:
            self._first = (done, now)
        final = bool(total) and done >= total
        if now - self.t0 < self.delay_s and not (final and self._shown):
            return
        if self.tty:
            if now - self._last_t < 0.2 and not final:
                return
        else:
            step = int(10 * done / total) if total else -1
            if not final and step <= self._last_step and now - self._last_t < 10.0:
                return
            self._last_step = step
        self._last_t = now
        text = self.line(done, total, now)
        if self.tty:
            self.stream.write(f"\r{text}\x1b[K")
            self._open = True
        else:
            self.stream.write(text + "\n")
        self._shown = True
        self._final = final
        self.stream.flush()

    def close(self) -> None:
        """End the bar's line (on a terminal); later output starts on a line of its own."""
        if self.enabled and self._open:
            self.stream.write("\n")
            self.stream.flush()
        self._open = False
