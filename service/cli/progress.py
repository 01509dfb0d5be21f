"""A small text progress bar on stderr (no dependency)."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    def __init__(self, label: str = "tracking", stream=None, enabled: bool = True):
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self._last = 0.0

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.2 and done < total:
            return
        self._last = now
        rate = done / max(now - self.t0, 1e-9)
        if total and total > 0:
            frac = min(1.0, done / total)
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r{self.label} [{bar:<30}] {done}/{total} frames {rate:5.1f} fps")
        else:
            self.stream.write(f"\r{self.label} {done} frames {rate:5.1f} fps")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
