"""Tracking speed on one video: decode-only vs the tracker's profiles, and peak memory.

    python bench/track_speed.py [VIDEO] [--seconds 40] [--paper-frames 30] [--polar-runs 3]

Without VIDEO a 1080p 30 fps run-up is rendered first (``--seconds`` long).
Prints frames/s for: the OpenCV decode loop (the physical limit here: the fastest of three reads), the
``fast`` profile with 1 and 2 workers for stages 1 and 3, the ``paper``
profile on the first frames, the non-GA comparison baseline, their ratios,
and the peak RSS of this process tree. ``polar`` with 2 workers (issue 14's
target) is also timed ``--polar-runs`` times, each between two decode-only
reads, and its ratio to the faster of those two given per run and as their
median: this machine's speed was seen to swing by a factor of two within an
hour, and a ratio of runs minutes apart measures that swing too.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time


import cv2  # noqa: E402
import numpy as np  # noqa: E402

# The engine is imported inside main(): spawned pool workers re-run this
# module's top level, and should import what the CLI's workers import
# (engine.tacho.chunks), not the whole pipeline.


def decode_fps(path: str) -> float:
    cap = cv2.VideoCapture(path)
    n = 0
    t0 = time.perf_counter()
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    cap.release()
    return n / (time.perf_counter() - t0)


def cold_pool() -> None:
    """Stop the engine's fork server, so that the next run starts its workers from nothing, as one CLI run does.

    (Within one process the server outlives a run, and a later run would fork warm workers from it:
    the service's warm case, not a user's first run. A private hook of multiprocessing; without it,
    the figures are the warm case's.)
    """
    import multiprocessing.forkserver as fs

    stop = getattr(getattr(fs, "_forkserver", None), "_stop", None)
    if stop is not None:
        stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video", nargs="?")
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--paper-frames", type=int, default=30)
    ap.add_argument("--polar-runs", type=int, default=3, help="polar 2-worker runs, each between decode-only reads")
    args = ap.parse_args()
    from engine.tacho.models import TrackParams
    from engine.tacho.pipeline import track_video
    from engine.tacho.video import probe

    tmp = None
    path = args.video
    if path is None:
        from engine.synth.video import preset, render_video

        tmp = tempfile.TemporaryDirectory()
        path = os.path.join(tmp.name, "runup1080.mp4")
        t0 = time.perf_counter()
        render_video(path, preset("phone", seconds=args.seconds, profile="runup", max_rev_per_s=12.0, seed=7))
        print(f"rendered {path} in {time.perf_counter() - t0:.1f} s")
    info = probe(path)
    print(f"video: {info.width}x{info.height} {info.fps_nominal:g} fps, {info.n_frames} frames, codec {info.codec}; "
          f"machine: {os.cpu_count()} cores")
    # the physical limit, read three times over the run (before, between and after the tracking runs)
    # and the fastest taken: one read alone was seen 25 % slow on a busy moment, which flatters every ratio
    decs = [decode_fps(path)]
    print(f"{'decode only (OpenCV read loop)':44s} {decs[0]:8.1f} frames/s")
    rows = {}
    from _procs import DescendantPeak  # (bench/_procs.py: the workers are the fork server's children)

    peak = DescendantPeak(interval_s=0.5).__enter__()  # (sparse: a high-water mark needs no fine sampling)
    for stages in (1, 3):
        for workers in (1, 2):
            cold_pool()
            t0 = time.perf_counter()
            res = track_video(path, TrackParams(method="hex", stages=stages, profile="fast", readout_s=0.02),
                              workers=workers)
            fps = res.meta.n_frames / (time.perf_counter() - t0)
            rows[(stages, workers)] = fps
            print(f"{f'fast, stages {stages}, {workers} worker(s)':44s} {fps:8.1f} frames/s")
    decs.append(decode_fps(path))
    for workers in (1, 2):
        # the method for any rotating part (issue 14's target: >= 1.0 x decode at 1080p with 2 workers)
        t0 = time.perf_counter()
        res = track_video(path, TrackParams(method="polar", readout_s=0.02), workers=workers)
        fps = res.meta.n_frames / (time.perf_counter() - t0)
        rows[("polar", workers)] = fps
        print(f"{f'polar, {workers} worker(s)':44s} {fps:8.1f} frames/s")
    t0 = time.perf_counter()
    res = track_video(path, TrackParams(method="hex", profile="paper", readout_s=0.02), workers=1,
                      max_frames=args.paper_frames)
    paper = res.meta.n_frames / (time.perf_counter() - t0)
    print(f"{f'paper, stages 3, 1 worker, {args.paper_frames} frames':44s} {paper:8.2f} frames/s")
    try:
        from engine.tacho.baseline import track_baseline  # the non-GA comparison

        t0 = time.perf_counter()
        r_inner = res.frames[-1].inner.r if res.frames[-1].inner else 0.26 * res.meta.roi.size
        base = track_baseline(path, res.meta.roi.center_x, res.meta.roi.center_y, 0.3 * r_inner, 0.9 * r_inner)
        n_base = len(base.t_s)
        print(f"{'non-GA baseline (angular profile xcorr)':44s} {n_base / (time.perf_counter() - t0):8.1f} frames/s")
    except Exception as exc:  # the comparison must not hide the product's figures
        print(f"baseline not timed: {exc}")
    decs.append(decode_fps(path))
    dec = max(decs)
    print(f"{'decode only, the fastest of three reads':44s} {dec:8.1f} frames/s   "
          f"({', '.join(f'{d:.0f}' for d in decs)}); the ratios below are against it")
    for key, name in (((1, 1), "fast, stages 1, 1 worker(s)"), ((1, 2), "fast, stages 1, 2 worker(s)"),
                      ((3, 1), "fast, stages 3, 1 worker(s)"), ((3, 2), "fast, stages 3, 2 worker(s)"),
                      (("polar", 1), "polar, 1 worker(s)"), (("polar", 2), "polar, 2 worker(s)")):
        print(f"{name:44s} {rows[key]:8.1f} frames/s   {rows[key] / dec:5.2f} x decode")
    best = rows[(3, 2)]
    print(f"fast stage-3 2 workers / decode = {best / dec:.2f}   fast / paper = {best / paper:.0f}x   "
          f"paper's MATLAB reference 14 s/frame = {best * 14:.0f}x slower than fast")
    print(f"polar 2 workers / decode = {rows[('polar', 2)] / dec:.2f}")
    if args.polar_runs > 0:
        # each run against the decode-only reads just before and after it (the faster of the two)
        ratios = []
        before = decode_fps(path)
        for _ in range(args.polar_runs):
            t0 = time.perf_counter()
            res = track_video(path, TrackParams(method="polar", readout_s=0.02), workers=2)
            fps = res.meta.n_frames / (time.perf_counter() - t0)
            after = decode_fps(path)
            ratios.append(fps / max(before, after))
            print(f"{'polar, 2 workers, between two reads':44s} {fps:8.1f} frames/s   "
                  f"{ratios[-1]:5.2f} x decode ({before:.0f}, {after:.0f})")
            before = after
        print(f"polar 2 workers / adjacent decode, median of {len(ratios)} = {float(np.median(ratios)):.2f}")
    rss_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    peak.__exit__(None, None, None)
    rss_kids = peak.largest_mb
    print(f"peak RSS: main process {rss_self:.0f} MB, largest worker {rss_kids:.0f} MB")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
