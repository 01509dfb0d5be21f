"""What the service tests share: a real ``ordertrack serve`` on a loopback port
(:class:`Server`), waiting for a job, checking a problem+json answer, and the
run-up clip every service test module tracks (rendered, and tracked by the
engine, once per session)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import httpx

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the repository
PROBLEM = "application/problem+json"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m service.cli serve`` on a free port with its own data dir (and ``ORDERTRACK_*``
    only from ``env``); ``client`` is an ``httpx.Client`` on it."""

    def __init__(self, data_dir: str, *extra: str, env: dict | None = None):
        self.port = free_port()
        self.data_dir = data_dir
        self.url = f"http://127.0.0.1:{self.port}"
        full_env = {**os.environ, "PYTHONPATH": ROOT, **(env or {})}
        for k in list(full_env):
            if k.startswith("ORDERTRACK_") and k not in (env or {}):
                del full_env[k]
        self.log = open(os.path.join(os.path.dirname(data_dir), f"server-{self.port}.log"), "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--port", str(self.port), "--data-dir", data_dir,
             "--log-level", "warning", *extra],
            cwd=ROOT, env=full_env, stdout=self.log, stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + 60
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}")
            try:
                if httpx.get(self.url + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("server did not come up")
            time.sleep(0.2)
        self.client = httpx.Client(base_url=self.url, timeout=30)

    def uploads(self) -> set[str]:
        return set(os.listdir(os.path.join(self.data_dir, "uploads")))

    def stop(self) -> None:
        self.client.close()
        self.proc.terminate()
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


def wait_job(srv: Server, job_id: str, timeout: float = 60) -> dict:
    """Poll a job until it finishes (a Retry-After hint while it runs, none after); its last status,
    with ``_seen``: the progress of every poll."""
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        r = srv.client.get(f"/v1/jobs/{job_id}")
        assert r.status_code == 200
        body = r.json()
        seen.append(body["progress"]["done"])
        if body["status"] in ("succeeded", "failed", "cancelled"):
            assert "retry-after" not in r.headers
            body["_seen"] = seen
            return body
        assert r.headers.get("retry-after")
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} did not finish")


def assert_problem(r: httpx.Response, status: int | tuple) -> dict:
    """``r`` is a problem+json answer with (one of) ``status``; its body."""
    statuses = status if isinstance(status, tuple) else (status,)
    assert r.status_code in statuses, (r.status_code, r.text)
    assert r.headers["content-type"].startswith(PROBLEM)
    body = r.json()
    for key in ("type", "title", "status", "detail", "instance"):
        assert key in body, body
    assert body["status"] == r.status_code
    return body


_SESSION_CACHE: dict = {}


def runup_clip(tmp_path_factory) -> str:
    """The 2.5 s 720p run-up clip, rendered once per session for every service test module."""
    if "clip" not in _SESSION_CACHE:
        from engine.synth.video import preset, render_video

        path = str(tmp_path_factory.mktemp("svc_clips") / "runup.mp4")
        render_video(path, preset("phone", width=1280, height=720, seconds=2.5, profile="runup", seed=1))
        _SESSION_CACHE["clip"] = path
    return _SESSION_CACHE["clip"]


def runup_expected(tmp_path_factory):
    """The engine's own TrackResult of :func:`runup_clip` with seed 1 (computed once per session)."""
    if "expected" not in _SESSION_CACHE:
        from engine.tacho.models import TrackParams
        from engine.tacho.pipeline import track_video

        _SESSION_CACHE["expected"] = track_video(runup_clip(tmp_path_factory), TrackParams(seed=1), workers=1)
    return _SESSION_CACHE["expected"]
