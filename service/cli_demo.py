"""``ordertrack demo``: render a synthetic fan video, track it, compare with the truth."""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="render a short synthetic fan video, track it and compare with the truth")
    p.add_argument("--out-dir", default="demo-out", help="where the video, result and plots go (default: demo-out)")
    p.add_argument("--seconds", type=float, default=6.0)
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--profile", default="runup", choices=("runup", "steady", "rundown", "stopstart", "constant"))
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from engine.errors import InputError
    from engine.models import TrackParams
    from engine.pipeline import track_video
    from engine.plots import plot_ias, write_overlay
    from engine.synth import preset, read_truth, render_video

    from .progress import ProgressBar

    if args.seconds < 2:
        raise InputError("--seconds must be at least 2")
    os.makedirs(args.out_dir, exist_ok=True)
    video = os.path.join(args.out_dir, "fan.mp4")
    cfg = preset("phone", width=args.width, height=args.height, seconds=args.seconds, profile=args.profile,
                 max_rev_per_s=10.0, seed=args.seed)
    print(f"rendering {args.seconds:g} s synthetic phone video {args.width}x{args.height} -> {video}")
    render_video(video, cfg)
    truth = read_truth(video + ".truth.csv")
    readout_s = cfg.readout_s if cfg.readout_s is not None else 0.6 / cfg.fps
    bar = ProgressBar(enabled=not args.quiet)
    try:
        result = track_video(video, TrackParams(readout_s=readout_s, seed=args.seed), workers=args.workers,
                             progress=bar)
    finally:
        bar.close()
    out_json = os.path.join(args.out_dir, "result.json")
    with open(out_json, "w") as fh:
        fh.write(result.model_dump_json())
    t = np.asarray(result.ias.t_s)
    v = np.array([np.nan if x is None else x for x in result.ias.rev_per_s])
    true_v = np.interp(t, truth.t_s, truth.rev_per_s)
    keep = (t > t[0] + 1.0) & (t < t[-1] - 1.0) & np.isfinite(v)
    vmax = float(np.abs(truth.rev_per_s).max())
    err = v[keep] - true_v[keep]
    print(f"{'t (s)':>7} {'measured (rev/s)':>17} {'true (rev/s)':>13}")
    for k in np.linspace(0, t.size - 1, 9).round().astype(int):
        m = "   --  " if not np.isfinite(v[k]) else f"{v[k]:9.3f}"
        print(f"{t[k]:7.2f} {m:>17} {true_v[k]:13.3f}")
    print(f"IAS error (1 s trimmed at both ends): rms {100 * np.sqrt(np.mean(err ** 2)) / vmax:.3f} %, "
          f"max {100 * np.max(np.abs(err)) / vmax:.3f} % of the top speed {vmax:.2f} rev/s")
    print(f"tracked {result.meta.n_frames} frames in {result.meta.elapsed_s:.1f} s "
          f"({result.meta.n_frames / result.meta.elapsed_s:.1f} frames/s)")
    plot = os.path.join(args.out_dir, "ias.png")
    plot_ias(result, plot, truth=(truth.t_s, truth.rev_per_s))
    overlay = write_overlay(video, result, os.path.join(args.out_dir, "overlay.png"), max_frames=9)
    print(f"wrote {out_json}, {plot}, {overlay}")
    sys.stdout.flush()
    return 0
