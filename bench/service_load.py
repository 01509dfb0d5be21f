"""Load bench of the REST service on loopback.

    PYTHONPATH=. python bench/service_load.py [--seconds 30] [--uploaders 20] [--poll-rate 200]
                                             [--big-mib 1024] [--workers 1] [--worker-nice 0]
                                             [--idle-seconds 20] [--idle-workers 2] [--rounds 2]
                                             [--no-orders]

Starts a real ``ordertrack serve`` on 127.0.0.1 (a fresh data dir in a temp
folder, removed afterwards), then:

1. load, for ``--seconds``: ``--uploaders`` concurrent clients each
   uploading a small rendered clip back to back (every one a real tracking
   job), while status polls (``GET /v1/jobs/{id}`` of a random job) are
   issued open-loop at ``--poll-rate`` per second. Prints errors (anything
   but the expected status, and transport errors), the achieved rates, and
   the status latency p50/p99/max.
2. one ``--big-mib`` MiB upload streamed from a generator (the client
   holds one 1 MiB buffer, never the whole body) while the server's RSS is
   sampled every 20 ms. The bytes are not a video, so the server answers 415
   once it has streamed them all to disk; prints the peak RSS of the server
   process (target < 200 MB) and the upload rate.

3. one ``--idle-seconds`` s 1080p upload (rendered by ``ordertrack synth``) on an idle
   server with ``--idle-workers`` workers, timed from the first byte sent to the job's
   end, against ``ordertrack track --workers N --out --plot`` (the same files written) on the
   same file, ``--rounds`` times each, alternated; prints each run, the ratio of their frame
   rates (server / CLI: 1 is as fast, the target is >= 0.8) and whether the results are
   identical (they must be).
4. the largest order analysis the memory budget allows (the engine's estimate for the
   issue's case, a 6000-sample signal at 200 rev/s with ``samples_per_rev`` as large as the
   server's default ``--max-analysis-mb`` accepts; one step more is answered 422), run on a
   fresh 1-worker server while the pool worker's RSS is sampled every 20 ms: prints the
   budget, the estimate and the worker's peak RSS (and its RSS before, the engine already
   imported).

Loopback only; everything stops by itself. Needs ``httpx`` and ``psutil``. Times are this
machine's at this moment: other work on it moves them (the load average is printed).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time

import httpx
import numpy as np
import psutil

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir: str, workers: int, log_path: str, worker_nice: int = 0) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ORDERTRACK_")}
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    log = open(log_path, "w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
         "--data-dir", data_dir, "--workers", str(workers), "--max-queued", "100000", "--max-upload-mb", "4096",
         "--worker-nice", str(worker_nice), "--log-level", "warning"],
        cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}; see {log_path}")
        try:
            if httpx.get(url + "/readyz", timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError("server did not come up")
        time.sleep(0.2)


def stop_server(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _cpu_s(proc: psutil.Process) -> tuple[float, float]:
    """(CPU seconds of the process, of its children)."""
    t = proc.cpu_times()
    kids = 0.0
    for child in proc.children(recursive=True):
        try:
            c = child.cpu_times()
            kids += c.user + c.system
        except psutil.Error:
            pass
    return t.user + t.system, kids


def small_clip(path: str) -> bytes:
    from engine.synth.video import preset, render_video

    render_video(path, preset("phone", width=640, height=360, seconds=1.0, profile="steady", seed=7))
    with open(path, "rb") as fh:
        return fh.read()


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


class Conn:
    """A minimal keep-alive HTTP/1.1 client connection (httpx's connection
    pool costs several ms of client CPU per request at this concurrency,
    which would measure the client instead of the server)."""

    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        self.reader = self.writer = None

    async def request(self, method: str, path: str, body: bytes = b"", ctype: str | None = None):
        if self.writer is None:
            self.reader, self.writer = await asyncio.open_connection(self.host, self.port)
        head = f"{method} {path} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\n"
        if body or method == "POST":
            head += f"Content-Length: {len(body)}\r\n"
        if ctype:
            head += f"Content-Type: {ctype}\r\n"
        try:
            self.writer.write(head.encode() + b"\r\n" + body)
            await self.writer.drain()
            status = int((await self.reader.readline()).split()[1])
            length, close = 0, False
            while True:
                line = await self.reader.readline()
                if line in (b"\r\n", b""):
                    break
                name, _, value = line.decode("latin-1").partition(":")
                name = name.strip().lower()
                if name == "content-length":
                    length = int(value)
                elif name == "connection" and value.strip().lower() == "close":
                    close = True
            data = await self.reader.readexactly(length) if length else b""
        except (OSError, ValueError, IndexError, asyncio.IncompleteReadError):
            self.close()
            raise
        if close:
            self.close()
        return status, data

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        self.reader = self.writer = None


async def load_phase(url: str, clip: bytes, seconds: float, uploaders: int, poll_rate: float,
                     poll_conns: int = 32) -> dict:
    host, port = url.split("//", 1)[1].split(":")
    port = int(port)
    errors: dict[str, int] = {}
    lat: list[float] = []
    late: list[float] = []
    job_ids: list[str] = []
    uploads = [0]

    def err(kind: str) -> None:
        errors[kind] = errors.get(kind, 0) + 1

    first = Conn(host, port)
    status, data = await first.request("POST", "/v1/videos?stages=1", clip, "video/mp4")
    first.close()
    if status != 202:
        raise RuntimeError(f"first upload answered {status}: {data[:200]!r}")
    job_ids.append(json.loads(data)["id"])
    t_start = time.monotonic()
    t_end = t_start + seconds

    async def uploader(k: int) -> None:
        conn = Conn(host, port)
        while time.monotonic() < t_end:
            try:
                status, data = await conn.request("POST", f"/v1/videos?stages=1&seed={k}", clip, "video/mp4")
            except (OSError, ValueError, IndexError, asyncio.IncompleteReadError) as exc:
                err(f"upload {type(exc).__name__}")
                await asyncio.sleep(0.1)
                continue
            if status != 202:
                err(f"upload HTTP {status}")
                continue
            uploads[0] += 1
            job_ids.append(json.loads(data)["id"])
        conn.close()

    async def poller(j: int) -> None:
        # open loop: poll number k is due at t_start + k / poll_rate; this connection takes every poll_conns-th
        conn = Conn(host, port)
        k = 0
        while True:
            due = t_start + (j + k * poll_conns) / poll_rate
            if due >= t_end:
                break
            k += 1
            delay = due - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            job_id = random.choice(job_ids)
            t0 = time.perf_counter()
            late.append(max(0.0, -delay))
            try:
                status, _ = await conn.request("GET", f"/v1/jobs/{job_id}")
            except (OSError, ValueError, IndexError, asyncio.IncompleteReadError) as exc:
                err(f"poll {type(exc).__name__}")
                continue
            dt = time.perf_counter() - t0
            if status != 200:
                err(f"poll HTTP {status}")
                continue
            lat.append(dt)
        conn.close()

    await asyncio.gather(*(poller(j) for j in range(poll_conns)), *(uploader(k) for k in range(uploaders)))
    elapsed = time.monotonic() - t_start
    return {"elapsed_s": elapsed, "uploads": uploads[0], "polls": len(lat), "polls_sent": len(late),
            "errors": errors, "p50_ms": 1e3 * _pct(lat, 50), "p99_ms": 1e3 * _pct(lat, 99),
            "max_ms": 1e3 * max(lat, default=float("nan")), "late_p99_ms": 1e3 * _pct(late, 99)}


def big_upload_phase(url: str, server_pid: int, mib: int) -> dict:
    proc = psutil.Process(server_pid)
    base = proc.memory_info().rss
    peak = [base]
    stop = threading.Event()

    def sample() -> None:
        while not stop.is_set():
            try:
                peak[0] = max(peak[0], proc.memory_info().rss)
            except psutil.Error:
                return
            time.sleep(0.02)

    chunk = bytes(random.Random(1).getrandbits(8) for _ in range(4096)) * 256  # 1 MiB, not a video

    def body():
        for _ in range(mib):
            yield chunk

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.monotonic()
    try:
        with httpx.Client(base_url=url, timeout=httpx.Timeout(60.0)) as client:
            r = client.post("/v1/videos", content=body(), headers={"Content-Type": "application/octet-stream"})
        status = r.status_code
    except httpx.HTTPError as exc:
        status = f"{type(exc).__name__}: {exc}"
    elapsed = time.monotonic() - t0
    time.sleep(0.1)
    stop.set()
    sampler.join()
    return {"status": status, "elapsed_s": elapsed, "mib_per_s": mib / elapsed, "rss_base_mb": base / 1e6,
            "rss_peak_mb": peak[0] / 1e6}


def _wait_idle(proc: psutil.Process, timeout: float = 90.0) -> None:
    """Until the server and its pool workers use (almost) no CPU for a second: warmed up."""
    deadline = time.monotonic() + timeout
    last = sum(_cpu_s(proc))
    while time.monotonic() < deadline:
        time.sleep(1.0)
        now = sum(_cpu_s(proc))
        if now - last < 0.05:
            return
        last = now


def _job_wall(url: str, path: str, params: dict | None = None) -> tuple[float, dict, dict]:
    """Upload ``path`` as a video job and wait for it: (s from the first byte sent to the job's end,
    the job, its result)."""
    with httpx.Client(base_url=url, timeout=httpx.Timeout(120.0)) as client:
        t0 = time.monotonic()
        with open(path, "rb") as fh:
            r = client.post("/v1/videos", params=params or {}, content=fh, headers={"Content-Type": "video/mp4"})
        if r.status_code != 202:
            raise RuntimeError(f"upload answered {r.status_code}: {r.text[:200]}")
        job_id = r.json()["id"]
        while True:
            job = client.get(f"/v1/jobs/{job_id}").json()
            if job["status"] in ("succeeded", "failed", "cancelled"):
                wall = time.monotonic() - t0
                break
            time.sleep(0.05)
        if job["status"] != "succeeded":
            raise RuntimeError(f"the job {job['status']}: {job.get('error')}")
        return wall, job, client.get(f"/v1/jobs/{job_id}/result").json()


def _cli_wall(path: str, workers: int, out_dir: str) -> tuple[float, dict]:
    out = os.path.join(out_dir, "cli.json")
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "service.cli", "track", path, "--workers", str(workers), "--quiet",
                    "--out", out, "--plot", os.path.join(out_dir, "cli.png")], cwd=ROOT, env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.monotonic() - t0
    with open(out) as fh:
        return wall, json.load(fh)


def _same_result(a: dict, b: dict) -> bool:
    a, b = json.loads(json.dumps(a)), json.loads(json.dumps(b))
    for r in (a, b):
        r["meta"].pop("elapsed_s", None)
        r["meta"].pop("video", None)
    return a == b


def idle_phase(tmp: str, seconds: float, workers: int, rounds: int) -> None:
    """One upload on an idle ``workers``-worker server vs ``ordertrack track --workers N`` (see the doc)."""
    clip = os.path.join(tmp, "idle.mp4")
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    subprocess.run([sys.executable, "-m", "service.cli", "synth", clip, "--seconds", str(seconds), "--seed", "1",
                    "--quiet"], cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
    proc, url = start_server(os.path.join(tmp, "idle-data"), workers, os.path.join(tmp, "idle-server.log"))
    srv_runs, cli_runs, same, pids = [], [], True, set()
    try:
        server = psutil.Process(proc.pid)
        n_frames = None
        for k in range(rounds):
            cli_wall, cli = _cli_wall(clip, workers, tmp)
            cli_runs.append(cli_wall)
            _wait_idle(server)
            srv_wall, job, res = _job_wall(url, clip)
            srv_runs.append(srv_wall)
            n_frames = job["progress"]["total"]
            pids |= {c["worker_pid"] for c in job.get("chunks") or []}
            same = same and _same_result(res, cli)
            print(f"idle server, round {k + 1}: {n_frames} frames of {seconds:g} s 1080p in {srv_wall:.1f} s "
                  f"({n_frames / srv_wall:.1f} frames/s, upload to result, {len(job.get('chunks') or [])} chunks in "
                  f"{len({c['worker_pid'] for c in job.get('chunks') or []})} workers); ordertrack track --workers "
                  f"{workers}: {cli_wall:.1f} s ({n_frames / cli_wall:.1f} frames/s, start to exit)")
    finally:
        stop_server(proc)
    best_srv, best_cli = min(srv_runs), min(cli_runs)
    print(f"idle server vs CLI: frame-rate ratio server/CLI {best_cli / best_srv:.2f} (best of {rounds} each; "
          f"target >= 0.8; load average {os.getloadavg()[0]:.1f}); results identical: {'yes' if same else 'NO'}")


def largest_analysis_phase(tmp: str) -> None:
    """The largest order analysis the default memory budget allows, and the pool worker's peak RSS (see the doc)."""
    from engine.orders.analysis import estimate_analysis_bytes
    from engine.orders.models import OrderParams
    from service.settings import Settings

    budget = Settings().max_analysis_bytes
    fs, n, v = 2000.0, 6000, 200.0  # issue 13 row 1: 6000 samples, 200 rev/s constant
    sizes = {"n_samples": n, "fs_hz": fs, "revolutions": v * n / fs, "max_rev_per_s": v, "channels": 1}

    def params(spr: int) -> dict:
        return {"fs": fs, "max_order": 5000, "samples_per_rev": spr,
                "speed": {"t_s": [0.0, n / fs], "rev_per_s": [v, v]}}

    def estimate(spr: int) -> int:
        return estimate_analysis_bytes(OrderParams.model_validate(params(spr)), **sizes)

    lo, hi = 8, 100000  # OrderParams' bounds of samples_per_rev
    if estimate(hi) <= budget:
        lo = hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if estimate(mid) <= budget else (lo, mid)
    t = np.arange(n) / fs
    csv = "\n".join(f"{x:.6f}" for x in np.sin(2 * np.pi * 3 * v * t)).encode()
    proc, url = start_server(os.path.join(tmp, "orders-data"), 1, os.path.join(tmp, "orders-server.log"))
    try:
        server = psutil.Process(proc.pid)
        _wait_idle(server)
        workers = [c for c in server.children() if "multiprocessing" in " ".join(c.cmdline())
                   and "resource_tracker" not in " ".join(c.cmdline())]
        before = max((w.memory_info().rss for w in workers), default=0)
        peak = [before]
        stop = threading.Event()

        def sample() -> None:
            while not stop.is_set():
                for w in workers:
                    try:
                        peak[0] = max(peak[0], w.memory_info().rss)
                    except psutil.Error:
                        pass
                time.sleep(0.02)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        with httpx.Client(base_url=url, timeout=httpx.Timeout(120.0)) as client:
            over = client.post("/v1/order-spectra", files={"signal": ("sig.csv", csv),
                                                           "params": (None, json.dumps(params(lo + 1)))})
            t0 = time.monotonic()
            r = client.post("/v1/order-spectra", files={"signal": ("sig.csv", csv),
                                                        "params": (None, json.dumps(params(lo)))})
            if r.status_code != 202:
                raise RuntimeError(f"the largest analysis allowed answered {r.status_code}: {r.text[:300]}")
            while True:
                job = client.get(f"/v1/jobs/{r.json()['id']}").json()
                if job["status"] in ("succeeded", "failed", "cancelled"):
                    break
                time.sleep(0.05)
            took = time.monotonic() - t0
        stop.set()
        sampler.join()
    finally:
        stop_server(proc)
    print(f"largest order analysis within the budget ({budget / 2**20:.0f} MiB): samples_per_rev {lo} over "
          f"{sizes['revolutions']:.0f} revolutions, estimate {estimate(lo) / 2**20:.0f} MiB; job {job['status']} "
          f"in {took:.1f} s; pool worker RSS {before / 2**20:.0f} MiB before, peak {peak[0] / 2**20:.0f} MiB "
          f"(+{(peak[0] - before) / 2**20:.0f} MiB; the budget bounds the analysis, not the worker's imports); "
          f"samples_per_rev {lo + 1} answered {over.status_code}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--uploaders", type=int, default=20)
    ap.add_argument("--poll-rate", type=float, default=200.0, help="status polls per second")
    ap.add_argument("--big-mib", type=int, default=1024, help="size of the streamed big upload, MiB (0: skip)")
    ap.add_argument("--workers", type=int, default=1, help="server pool workers")
    ap.add_argument("--worker-nice", type=int, default=0, help="server --worker-nice")
    ap.add_argument("--idle-seconds", type=float, default=20.0,
                    help="length of the 1080p clip of the idle-server comparison, s (0: skip)")
    ap.add_argument("--idle-workers", type=int, default=2, help="workers of the idle server and of the CLI")
    ap.add_argument("--rounds", type=int, default=2, help="runs of the server and of the CLI each")
    ap.add_argument("--no-orders", action="store_true", help="skip the largest order analysis")
    args = ap.parse_args(argv)
    if not (0 < args.seconds <= 600 and 1 <= args.uploaders <= 200 and 0 < args.poll_rate <= 2000
            and 0 <= args.big_mib <= 4000 and 0 <= args.idle_seconds <= 120 and 1 <= args.idle_workers <= 16
            and 1 <= args.rounds <= 5):
        ap.error("out of the bench's bounds")
    tmp = tempfile.mkdtemp(prefix="ordertrack-load-")
    try:
        clip = small_clip(os.path.join(tmp, "clip.mp4"))
        proc, url = start_server(os.path.join(tmp, "data"), args.workers, os.path.join(tmp, "server.log"),
                                 args.worker_nice)
        try:
            print(f"server {url} (pid {proc.pid}), clip {len(clip)} bytes, {os.cpu_count()} cpu(s)")
            server = psutil.Process(proc.pid)
            # ready is not warm: the server and its workers import the engine first (seconds of CPU)
            _wait_idle(server)
            cpu0 = _cpu_s(server), time.process_time()
            res = asyncio.run(load_phase(url, clip, args.seconds, args.uploaders, args.poll_rate))
            cpu1 = _cpu_s(server), time.process_time()
            n_err = sum(res["errors"].values())
            print(f"load: {res['elapsed_s']:.1f} s, {args.uploaders} concurrent uploaders: {res['uploads']} uploads "
                  f"({res['uploads'] / res['elapsed_s']:.1f}/s); status polls {res['polls']} "
                  f"({res['polls'] / res['elapsed_s']:.0f}/s, {res['polls_sent']} sent)")
            print(f"load: errors {n_err} {res['errors'] or ''}")
            print(f"status latency: p50 {res['p50_ms']:.1f} ms, p99 {res['p99_ms']:.1f} ms, max {res['max_ms']:.1f} ms "
                  f"(polls sent late by the client: p99 {res['late_p99_ms']:.1f} ms)")
            print(f"cpu during load: server process {cpu1[0][0] - cpu0[0][0]:.1f} s, its pool workers "
                  f"{cpu1[0][1] - cpu0[0][1]:.1f} s, this client {cpu1[1] - cpu0[1]:.1f} s "
                  f"(of {res['elapsed_s'] * (os.cpu_count() or 1):.0f} core-s; load average "
                  f"{os.getloadavg()[0]:.1f})")
            if args.big_mib:
                big = big_upload_phase(url, proc.pid, args.big_mib)
                print(f"big upload: {args.big_mib} MiB streamed in {big['elapsed_s']:.1f} s "
                      f"({big['mib_per_s']:.0f} MiB/s), answered {big['status']} (not a video)")
                print(f"server RSS: {big['rss_base_mb']:.0f} MB before, peak {big['rss_peak_mb']:.0f} MB while "
                      f"streaming (target < 200 MB)")
            if proc.poll() is not None:
                print(f"server died with {proc.returncode}")
                return 1
        finally:
            stop_server(proc)
        if args.idle_seconds:
            idle_phase(tmp, args.idle_seconds, args.idle_workers, args.rounds)
        if not args.no_orders:
            largest_analysis_phase(tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
