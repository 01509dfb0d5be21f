"""Scale-out bench: frames/s of one long rendered video on the local process
pool and on a Dask cluster (1 and 2 workers, loopback, this machine), and the
Dask scheduler's overhead per chunk task.

    PYTHONPATH=. python bench/scale.py [--seconds 30] [--width 1280 --height 720]

Same code path as the service: ``track_video(..., executor=Client.get_executor())``
with the chunk count the service uses (worker threads x DASK_CHUNKS_PER_THREAD).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.environ["PYTHONPATH"] = ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")  # Dask workers import engine


def _noop(i):
    return i


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--trivial", type=int, default=500, help="trivial tasks timed for the per-task overhead")
    a = ap.parse_args()

    import numpy as np
    from distributed import Client, LocalCluster

    from engine.tacho.models import TrackParams
    from engine.tacho.pipeline import WARMUP_FRAMES, track_video
    from engine.synth.video import preset, render_video
    from service.executors import DASK_CHUNKS_PER_THREAD, DASK_RETRIES

    tmp = tempfile.mkdtemp(prefix="ordertrack-scale-")
    path = os.path.join(tmp, "long.mp4")
    t = time.perf_counter()
    render_video(path, preset("phone", width=a.width, height=a.height, seconds=a.seconds, profile="runup", seed=1))
    print(f"rendered {a.width}x{a.height} {a.seconds:g} s in {time.perf_counter() - t:.1f} s; "
          f"{os.cpu_count()} CPU(s)")
    params = TrackParams(seed=1)
    rows, ref = [], None

    def run(label, **kw):
        nonlocal ref
        t0 = time.perf_counter()
        r = track_video(path, params, **kw)
        dt = time.perf_counter() - t0
        ias = np.array([np.nan if v is None else v for v in r.ias.rev_per_s])
        same = "" if ref is None else ("identical" if np.array_equal(ias, ref, equal_nan=True) else
                                      f"max |dIAS| {np.nanmax(np.abs(ias - ref)):.2e} rev/s = "
                                      f"{100 * np.nanmax(np.abs(ias - ref)) / np.nanmax(np.abs(ref)):.4f} % of max")
        ref = ias if ref is None else ref
        rows.append((label, len(r.frames), dt, len(r.frames) / dt, same))

    run("one process (workers=1)", workers=1)
    run("local pool, 2 processes", workers=2)
    overhead = {}
    for n in (1, 2):
        with LocalCluster(n_workers=n, processes=True, threads_per_worker=1, dashboard_address=None,
                          host="127.0.0.1") as cluster, Client(cluster) as client:
            ex = client.get_executor(retries=DASK_RETRIES, pure=False)
            ex.submit(_noop, 0).result()  # warm
            t0 = time.perf_counter()
            futs = [ex.submit(_noop, i) for i in range(a.trivial)]
            for f in futs:
                f.result()
            overhead[n] = (time.perf_counter() - t0) / a.trivial
            n_chunks = n * DASK_CHUNKS_PER_THREAD
            run(f"dask, {n} worker(s), {n_chunks} chunks", workers=n_chunks, executor=ex)

    print(f"\n{'run':<34} {'frames':>6} {'wall s':>7} {'frames/s':>9}  vs one process")
    for label, nf, dt, fps, same in rows:
        print(f"{label:<34} {nf:>6d} {dt:>7.2f} {fps:>9.1f}  {same}")
    print("\nscheduler overhead per task (submit -> result, trivial task, loopback): "
          + ", ".join(f"{n} worker(s) {overhead[n] * 1e3:.2f} ms" for n in sorted(overhead)))
    base = rows[0][3]
    nf = rows[0][1]
    w8 = 8
    k8 = min(w8 * DASK_CHUNKS_PER_THREAD, nf // (4 * WARMUP_FRAMES))
    t8 = -(-k8 // w8) * (nf / k8 + WARMUP_FRAMES) / base
    print(f"""
Scaling arithmetic. One chunk of C kept frames costs (C + {WARMUP_FRAMES}) frame-times (warm-up) plus one
scheduler round trip (~{overhead[2] * 1e3:.1f} ms here, negligible next to a chunk of seconds). With W worker
processes (one per core, any number of machines on the shared volume) and K = min(W x {DASK_CHUNKS_PER_THREAD}, N/{4 * WARMUP_FRAMES})
chunks of one video of N frames, the wall time is about ceil(K/W) x (N/K + {WARMUP_FRAMES}) / f + K x overhead
+ probe/ROI/assembly on the server, f = {base:.1f} frames/s per core measured here (one process, whole run).
E.g. N = {nf}, W = {w8}: K = {k8} chunks of {nf / k8:.0f} frames -> ~{t8:.1f} s tracking ({nf / t8:.0f} frames/s) vs {nf / base:.1f} s on one core.
A chunk is at least {4 * WARMUP_FRAMES} frames long, so one video uses at most N/{4 * WARMUP_FRAMES} workers
({nf // (4 * WARMUP_FRAMES)} for this one); past that, throughput grows with the number of jobs run at once
(ORDERTRACK_WORKERS jobs, each spread over the cluster), linearly in workers until the shared storage's
read bandwidth or the one scheduler (~1/overhead tasks/s) limits it. On this {os.cpu_count()}-CPU machine the
Dask runs share the cores with the scheduler and the client, so 2 workers cannot beat the local 2-process pool.""")


if __name__ == "__main__":
    main()
