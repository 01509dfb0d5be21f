"""Load bench of the REST service on loopback.

    PYTHONPATH=. python bench/service_load.py [--seconds 30] [--uploaders 20] [--poll-rate 200]
                                             [--big-mib 1024] [--workers 1] [--worker-nice 0]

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

Loopback only; everything stops by itself. Needs ``httpx`` and ``psutil``.
"""

from __future__ import annotations

import argparse
import asyncio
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
    import json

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--uploaders", type=int, default=20)
    ap.add_argument("--poll-rate", type=float, default=200.0, help="status polls per second")
    ap.add_argument("--big-mib", type=int, default=1024, help="size of the streamed big upload, MiB (0: skip)")
    ap.add_argument("--workers", type=int, default=1, help="server pool workers")
    ap.add_argument("--worker-nice", type=int, default=0, help="server --worker-nice")
    args = ap.parse_args(argv)
    if not (0 < args.seconds <= 600 and 1 <= args.uploaders <= 200 and 0 < args.poll_rate <= 2000
            and 0 <= args.big_mib <= 4000):
        ap.error("out of the bench's bounds")
    tmp = tempfile.mkdtemp(prefix="ordertrack-load-")
    try:
        clip = small_clip(os.path.join(tmp, "clip.mp4"))
        proc, url = start_server(os.path.join(tmp, "data"), args.workers, os.path.join(tmp, "server.log"),
                                 args.worker_nice)
        try:
            print(f"server {url} (pid {proc.pid}), clip {len(clip)} bytes, {os.cpu_count()} cpu(s)")
            server = psutil.Process(proc.pid)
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
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
