"""Peak memory of a process' descendants, for the benches (Linux ``/proc``).

``resource.getrusage(RUSAGE_CHILDREN)`` sees only children that were waited
for: the tracking pool's workers are forked by the engine's fork server, so
they are grandchildren, never waited for here. This samples the high-water
mark (``VmHWM``) of every descendant while it lives.
"""

from __future__ import annotations

import os
import threading


def _children_of() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        kids.setdefault(ppid, []).append(int(name))
    return kids


def _hwm_mb(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


class DescendantPeak:
    """``with DescendantPeak() as p: ...``; then ``p.largest_mb``: the largest peak RSS of any descendant (MB)."""

    def __init__(self, interval_s: float = 0.05):
        self.interval_s = interval_s
        self.largest_mb = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        me = os.getpid()
        while not self._stop.wait(self.interval_s):
            if not os.path.isdir("/proc"):
                return
            kids, todo = _children_of(), [me]
            while todo:
                for pid in kids.get(todo.pop(), []):
                    self.largest_mb = max(self.largest_mb, _hwm_mb(pid))
                    todo.append(pid)

    def __enter__(self) -> "DescendantPeak":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
