"""``ordertrack demo``: render a synthetic fan video, track it, compare with the truth.

By default the tracking goes through the REST service, as a user's would: an
``ordertrack serve`` app is started in this process on a free loopback port
(its data dir a temporary folder), the clip is uploaded with the Python client
(:mod:`service.client`), the job is followed with a progress bar and its result
fetched. ``--direct`` calls the engine in this process instead (and can use
the same number of tracking processes).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from .common import examples


DESCRIPTION = """\
Render a short synthetic phone video of a fan with a known speed, track it
(through the REST service started in this process, or with --direct in this
process), print the measured against the true speed, and write the video, the
result JSON, the speed plot and the overlay sheet to --out-dir."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "demo", help="render a short synthetic fan video, track it and compare with the truth",
        description=DESCRIPTION,
        epilog=examples("ordertrack demo", "ordertrack demo --seconds 3 --width 640 --height 360 --direct"),
    )
    p.add_argument("--out-dir", default="demo-out", metavar="DIR",
                   help="folder for the video, result and plots (created when missing)")
    p.add_argument("--seconds", type=float, default=6.0, metavar="S", help="length of the video, seconds, at least 2")
    p.add_argument("--width", type=int, default=1280, metavar="PX", help="frame width, pixels, even")
    p.add_argument("--height", type=int, default=720, metavar="PX", help="frame height, pixels, even")
    p.add_argument("--profile", default="runup", choices=("runup", "steady", "rundown", "stopstart", "constant"),
                   help="speed over time (up to 10 rev/s = 600 rpm)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                   help="tracking processes: the service's pool workers, which share out the job's chunks (or the "
                        f"engine's with --direct) (default: the number of cores, {os.cpu_count() or 1} here)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the video and the tracking")
    p.add_argument("--quiet", action="store_true", help="no progress bars on stderr")
    p.add_argument("--direct", action="store_true",
                   help="track with the engine in this process instead of through the REST service")
    p.set_defaults(func=run)


class LocalServer:
    """The REST app on a free loopback port in a background thread (a context manager)."""

    def __init__(self, data_dir: str, workers: int = 1, host: str = "127.0.0.1"):
        import socket

        import uvicorn

        from ..api.app import create_app
        from ..settings import load_settings

        self.sock = socket.socket()
        self.sock.bind((host, 0))
        port = self.sock.getsockname()[1]
        settings = load_settings(env={}, host=host, port=port, data_dir=data_dir, workers=workers)
        config = uvicorn.Config(create_app(settings), host=host, port=port, log_level="warning",
                                timeout_keep_alive=30)
        self.server = uvicorn.Server(config)
        self.url = f"http://{host}:{port}"
        self._thread = None

    def __enter__(self) -> "LocalServer":
        import threading
        import time

        self._thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]},
                                        name="ordertrack-demo-server", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 60
        while not self.server.started:
            if not self._thread.is_alive():
                raise RuntimeError("the in-process server did not start")
            if time.monotonic() > deadline:
                raise RuntimeError("the in-process server did not start within 60 s")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(30)
        self.sock.close()


def _server_available() -> bool:
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("fastapi", "uvicorn", "python_multipart"))


def _track_via_server(video: str, readout_s: float, seed: int, bar, quiet: bool, workers: int = 1):
    import shutil
    import tempfile

    from engine.errors import InputError

    from ..client import Client, OrdertrackError

    data_dir = tempfile.mkdtemp(prefix="ordertrack-demo-")
    try:
        with LocalServer(data_dir, workers=workers) as srv, Client(srv.url) as client:
            job = client.submit_video(video, readout_s=readout_s, seed=seed)
            if not quiet:
                print(f"submitted {os.path.basename(video)} to the REST service at {srv.url} as job {job.id}")
                sys.stdout.flush()
            job.wait(on_progress=bar, events=True)
            return job.result()
    except OrdertrackError as exc:
        raise InputError(f"through the REST service: {exc}") from None
    finally:
        shutil.rmtree(data_dir, ignore_errors=True)


def run(args: argparse.Namespace) -> int:
    from engine.errors import InputError
    from engine.tacho.models import TrackParams
    from engine.tacho.pipeline import track_video
    from engine.plots.tacho import plot_ias, write_overlay
    from engine.synth.video import preset, read_truth, render_video

    from .progress import ProgressBar

    if args.seconds < 2:
        raise InputError("--seconds must be at least 2")
    os.makedirs(args.out_dir, exist_ok=True)
    video = os.path.join(args.out_dir, "fan.mp4")
    cfg = preset("phone", width=args.width, height=args.height, seconds=args.seconds, profile=args.profile,
                 max_rev_per_s=10.0, seed=args.seed)
    print(f"rendering {args.seconds:g} s synthetic phone video {args.width}x{args.height} -> {video}")
    sys.stdout.flush()
    from .synth import frames_reported

    render_bar = ProgressBar("rendering", enabled=not args.quiet)
    try:
        with frames_reported(render_bar):
            render_video(video, cfg)
    finally:
        render_bar.close()
    truth = read_truth(video + ".truth.csv")
    from engine.tacho.kernels import warm

    took_s = warm()  # compiled here once, the tracking process then loads them from the cache
    if took_s > 2.0:
        print(f"compiled the tracker's kernels in {took_s:.0f} s (once after an install; cached from now on)")
    readout_s = cfg.readout_s if cfg.readout_s is not None else 0.6 / cfg.fps
    direct = args.direct
    if not direct and not _server_available():
        sys.stderr.write("ordertrack demo: the server extra is not installed (pip install 'ordertrack[server]'); "
                         "tracking directly\n")
        direct = True
    bar = ProgressBar(enabled=not args.quiet)
    try:
        if direct:
            result = track_video(video, TrackParams(readout_s=readout_s, seed=args.seed), workers=args.workers,
                                 progress=bar)
        else:
            result = _track_via_server(video, readout_s, args.seed, bar, args.quiet, workers=args.workers)
    finally:
        bar.close()
    out_json = os.path.join(args.out_dir, "result.json")
    with open(out_json, "w") as fh:
        fh.write(result.model_dump_json())
    t = np.asarray(result.ias.t_s)
    v = np.array([np.nan if x is None else x for x in result.ias.rev_per_s])
    true_v = np.interp(t, truth.t_s, truth.rev_per_s)
    trim = min(1.0, 0.25 * (t[-1] - t[0]))  # 1 s, less on a clip shorter than 4 s
    keep = (t > t[0] + trim) & (t < t[-1] - trim) & np.isfinite(v)
    vmax = float(np.abs(truth.rev_per_s).max())
    err = v[keep] - true_v[keep]
    print(f"{'t (s)':>7} {'measured (rev/s)':>17} {'true (rev/s)':>13}")
    for k in np.linspace(0, t.size - 1, 9).round().astype(int):
        m = "   --  " if not np.isfinite(v[k]) else f"{v[k]:9.3f}"
        print(f"{t[k]:7.2f} {m:>17} {true_v[k]:13.3f}")
    if err.size:
        print(f"IAS error ({trim:.2g} s trimmed at both ends): rms {100 * np.sqrt(np.mean(err ** 2)) / vmax:.3f} %, "
              f"max {100 * np.max(np.abs(err)) / vmax:.3f} % of the top speed {vmax:.2f} rev/s")
    else:
        print(f"IAS error ({trim:.2g} s trimmed at both ends): no valid speed to compare")
    print(f"tracked {result.meta.n_frames} frames in {result.meta.elapsed_s:.1f} s "
          f"({result.meta.n_frames / result.meta.elapsed_s:.1f} frames/s)")
    plot = os.path.join(args.out_dir, "ias.png")
    plot_ias(result, plot, truth=(truth.t_s, truth.rev_per_s))
    overlay = write_overlay(video, result, os.path.join(args.out_dir, "overlay.png"), max_frames=9)
    print(f"wrote {out_json}, {plot}, {overlay}")
    sys.stdout.flush()
    return 0
