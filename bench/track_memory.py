"""Peak memory of ``ordertrack track`` against the video length.

    python bench/track_memory.py [--short 8] [--long 43] [--workers 2]

Renders two 1080p 30 fps run-ups (short and long), tracks each in a fresh
``ordertrack track`` process, and prints the peak RSS of the main process and
of the largest worker, and the long/short ratio (target <= 1.5: frames stream
from the decoder, only small per-frame records are kept).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_PROBE = r"""
import resource, sys, runpy
sys.argv = ["ordertrack"] + sys.argv[1:]
from service.cli.main import main
from bench._procs import DescendantPeak
with DescendantPeak() as peak:  # (the workers are the fork server's children: see bench/_procs.py)
    rc = main()
me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
kids = peak.largest_mb
print(f"RSS {me:.1f} {kids:.1f}", file=sys.stderr)
sys.exit(rc)
"""


def peak_rss(video: str, workers: int) -> tuple[float, float]:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, "track", video, "--workers", str(workers), "--quiet", "--out", video + ".json"],
        cwd=ROOT, capture_output=True, text=True, check=True, env={**os.environ, "PYTHONPATH": ROOT},
    )
    line = [ln for ln in out.stderr.splitlines() if ln.startswith("RSS ")][-1]
    _, me, kids = line.split()
    return float(me), float(kids)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short", type=float, default=8.0, help="s; long enough (>= 192 frames) to be split over 2 workers")
    ap.add_argument("--long", type=float, default=43.0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from engine.synth.video import preset, render_video

    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for seconds in (args.short, args.long):
            path = os.path.join(tmp, f"runup_{seconds:g}s.mp4")
            render_video(path, preset("phone", seconds=seconds, profile="runup", max_rev_per_s=12.0, seed=3))
            me, kids = peak_rss(path, args.workers)
            rows.append((seconds, me, kids))
            print(f"{seconds:5.0f} s 1080p: peak RSS main {me:7.1f} MB, largest worker {kids:7.1f} MB")
        (_, m0, k0), (_, m1, k1) = rows
        ratio_w = f"{k1 / k0:.2f}" if k0 > 0 else "n/a (short video not split)"
        print(f"long/short ratio: main {m1 / m0:.2f}, worker {ratio_w}, "
              f"main+2 workers {(m1 + 2 * k1) / (m0 + 2 * k0):.2f}  (target <= 1.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
