"""docker/: what can be checked without a Docker engine.

The Dockerfile and compose.yaml are parsed and checked; the image's health
check runs against a live server; ``docker compose config`` runs when a docker
CLI with compose is present; and the image's install (the files the
Dockerfile copies, ``pip install ".[server,dask]"`` into a fresh venv) is made and
``ordertrack serve`` started from it."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time

import httpx
import pytest

from tests.server import ROOT, free_port

DOCKER = os.path.join(ROOT, "docker")


def parse_dockerfile(path: str) -> list[dict]:
    """Stages of a Dockerfile: ``[{"from": str, "as": str|None, "ins": [(KEYWORD, args)]}]``."""
    lines, buf = [], ""
    for raw in open(path).read().splitlines():
        s = raw.strip()
        if not buf and (not s or s.startswith("#")):
            continue
        if buf and s.startswith("#"):
            continue
        if s.endswith("\\"):
            buf += s[:-1] + " "
            continue
        lines.append(buf + s)
        buf = ""
    stages: list[dict] = []
    for line in lines:
        key, _, args = line.partition(" ")
        key, args = key.upper(), args.strip()
        if key == "FROM":
            words = args.split()
            stages.append({"from": words[0], "as": words[2] if len(words) > 2 and words[1].lower() == "as" else None,
                           "ins": []})
        elif key == "ARG" and not stages:
            continue
        else:
            stages[-1]["ins"].append((key, args))
    return stages


def _one(stage: dict, key: str) -> str:
    found = [a for k, a in stage["ins"] if k == key]
    assert len(found) == 1, (key, found)
    return found[0]


def _env(stage: dict) -> dict:
    env = {}
    for k, a in stage["ins"]:
        if k == "ENV":
            for item in shlex.split(a):
                name, _, value = item.partition("=")
                env[name] = value
    return env


@pytest.fixture(scope="module")
def dockerfile():
    return parse_dockerfile(os.path.join(DOCKER, "Dockerfile"))


def _healthcheck_argv(stage: dict) -> list[str]:
    hc = _one(stage, "HEALTHCHECK")
    opts, _, cmd = hc.partition("CMD ")
    assert "--interval=" in opts and "--timeout=" in opts
    argv = json.loads(cmd)  # exec form
    return argv


def test_dockerfile_stages_user_cmd(dockerfile):
    assert len(dockerfile) >= 2, "multi-stage"
    for st in dockerfile:
        assert re.fullmatch(r"python:\$\{PYTHON_VERSION\}-slim|python:3\.1[1-9][.0-9]*-slim(-\w+)?", st["from"]), st
    build, final = dockerfile[0], dockerfile[-1]
    runs = " ".join(a for k, a in build["ins"] if k == "RUN")
    assert re.search(r"pip install [\"']?\.\[server,dask\][\"']?", runs), runs
    assert any(k == "COPY" and "--from=" + (build["as"] or "0") in a for k, a in final["ins"])
    assert not any(k == "RUN" and "pip install" in a for k, a in final["ins"]), "installs belong in the build stage"

    user = _one(final, "USER")
    name = user.split(":")[0]
    assert name not in ("root", "0"), user
    if name.isdigit():
        assert int(name) >= 1000
    # USER comes before CMD (the server never runs as root)
    keys = [k for k, _ in final["ins"]]
    assert keys.index("USER") < keys.index("CMD")

    cmd = json.loads(_one(final, "CMD"))  # exec form: a JSON array
    assert cmd[:4] == ["ordertrack", "serve", "--host", "0.0.0.0"], cmd
    data_dir = cmd[cmd.index("--data-dir") + 1] if "--data-dir" in cmd else _env(final)["ORDERTRACK_DATA_DIR"]
    volumes = json.loads(_one(final, "VOLUME"))
    assert data_dir in volumes
    env = _env(final)
    assert os.path.commonpath([env["TMPDIR"], data_dir]) == data_dir, "TMPDIR on the data volume"
    # the non-root user cannot write site-packages: the compiled kernels' cache must live where it can
    assert os.path.commonpath([env["NUMBA_CACHE_DIR"], data_dir]) == data_dir, "numba cache on the data volume"
    port = env.get("ORDERTRACK_PORT", "8000")
    assert _one(final, "EXPOSE").split("/")[0] == port
    argv = _healthcheck_argv(final)
    assert argv[0] == "python" and "/healthz" in argv[-1] and "curl" not in " ".join(argv)
    from service.cli.main import build_parser

    args = build_parser().parse_args(cmd[1:])  # the CMD's flags exist
    assert args.host == "0.0.0.0" and args.data_dir == data_dir


def test_dockerfile_copies_what_the_package_needs(dockerfile):
    """The build stage copies every file pyproject.toml packages (and the README it names)."""
    copied = set()
    for k, a in dockerfile[0]["ins"]:
        if k == "COPY" and "--from" not in a:
            *srcs, _dest = a.split()
            copied.update(s.rstrip("/") for s in srcs)
    assert {"pyproject.toml", "README.md", "engine", "service"} <= copied, copied
    ignore = open(os.path.join(DOCKER, "Dockerfile.dockerignore")).read().split()
    for name in ("pyproject.toml", "README.md", "engine/", "service/"):
        assert "!" + name in ignore


@pytest.fixture(scope="module")
def compose():
    import yaml

    return yaml.safe_load(open(os.path.join(DOCKER, "compose.yaml")))


def _interpolate(value: str, env: dict) -> str:
    """Compose's ``${VAR:-default}`` / ``${VAR}`` interpolation (enough for our file)."""
    def sub(m):
        name, default = m.group(1), m.group(3) or ""
        return env.get(name) or default

    return re.sub(r"\$\{(\w+)(:?-([^}]*))?\}", sub, value)


def test_compose_service(compose, dockerfile):
    svc = compose["services"]["api"]
    build = svc["build"]
    assert os.path.normpath(os.path.join(DOCKER, build["context"])) == ROOT
    assert os.path.normpath(os.path.join(ROOT, build["dockerfile"])) == os.path.join(DOCKER, "Dockerfile")
    assert svc["restart"] in ("always", "unless-stopped")

    final = dockerfile[-1]
    cmd = json.loads(_one(final, "CMD"))
    data_dir = cmd[cmd.index("--data-dir") + 1]
    (vol,) = svc["volumes"]
    name, target = vol.split(":")[:2]
    assert target == data_dir and name in compose["volumes"], "a named volume on the data dir"

    (port,) = svc["ports"]
    published = _interpolate(port, {})
    bind, host_port, container_port = published.split(":")
    assert bind == "127.0.0.1", "safe default: this machine only"
    assert container_port == _env(final).get("ORDERTRACK_PORT", "8000") and host_port.isdigit()
    assert _interpolate(port, {"ORDERTRACK_BIND": "0.0.0.0", "ORDERTRACK_HOST_PORT": "9000"}) == "0.0.0.0:9000:8000"

    hc = svc["healthcheck"]
    assert hc["test"][0] == "CMD" and hc["test"][1:] == _healthcheck_argv(final)
    assert {"interval", "timeout", "retries"} <= set(hc)


def test_compose_environment_defaults_are_valid_and_safe(compose):
    from service.settings import load_settings

    env = compose["services"]["api"]["environment"]
    assert {"ORDERTRACK_API_KEY", "ORDERTRACK_MAX_UPLOAD_MB", "ORDERTRACK_WORKERS"} <= set(env)
    resolved = {k: _interpolate(str(v), {}) for k, v in env.items()}
    s = load_settings(env=resolved)
    assert s.api_key is None and s.workers == 1 and s.max_upload_mb == 2048
    assert s.worker_nice == 10  # tracking below the API and the PC's other programs
    s = load_settings(env={k: _interpolate(str(v), {"ORDERTRACK_API_KEY": "k", "ORDERTRACK_WORKERS": "3"})
                           for k, v in env.items()})
    assert s.api_key == "k" and s.workers == 3


def _compose_cli() -> list[str] | None:
    for argv in (["docker", "compose"], ["docker-compose"]):
        if shutil.which(argv[0]) is None:
            continue
        try:
            r = subprocess.run(argv + ["version"], capture_output=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            continue
        if r.returncode == 0:
            return argv
    return None


def test_docker_compose_config():
    cli = _compose_cli()
    if cli is None:
        pytest.skip("no docker CLI with compose on this machine")
    r = subprocess.run(cli + ["-f", os.path.join(DOCKER, "compose.yaml"), "config"], capture_output=True,
                       text=True, timeout=60, env={k: v for k, v in os.environ.items()
                                                   if not k.startswith("ORDERTRACK_")})
    assert r.returncode == 0, r.stderr
    assert "ordertrack-data" in r.stdout and "127.0.0.1" in r.stdout


# -- the image's install, without the image ------------------------------------
def _clean_env(extra: dict | None = None) -> dict:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("ORDERTRACK_") and k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env.update(extra or {})
    return env


@pytest.fixture(scope="module")
def image_venv(tmp_path_factory, dockerfile):
    """The build stage's COPY + ``pip install ".[server,dask]"``, into a fresh venv (pip's wheel cache reused)."""
    root = tmp_path_factory.mktemp("image")
    src = root / "src"
    src.mkdir()
    for k, a in dockerfile[0]["ins"]:
        if k == "COPY" and "--from" not in a:
            *srcs, _ = a.split()
            for s in srcs:
                s = s.rstrip("/")
                p = os.path.join(ROOT, s)
                if os.path.isdir(p):
                    shutil.copytree(p, src / s, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
                else:
                    shutil.copy2(p, src / s)
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    r = subprocess.run([str(venv / "bin" / "pip"), "install", "--no-compile", "--disable-pip-version-check",
                        "-q", ".[server,dask]"], cwd=src, env=_clean_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return venv


def test_image_install_serves_and_runs_a_job(image_venv, dockerfile, tmp_path):
    py = str(image_venv / "bin" / "python")
    # installed, not imported from the work tree
    r = subprocess.run([py, "-c", "import service, engine, service.client; print(service.__file__)"],
                       cwd=tmp_path, env=_clean_env(), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert str(image_venv) in r.stdout and ROOT not in r.stdout
    # every file of the packages is installed (package data too: a missing one breaks only the image)
    site = os.path.dirname(os.path.dirname(r.stdout.strip()))
    for pkg in ("engine", "service"):
        for dirpath, dirnames, filenames in os.walk(os.path.join(ROOT, pkg)):
            dirnames[:] = [d for d in dirnames if d != "__pycache__"]
            for name in filenames:
                rel = os.path.relpath(os.path.join(dirpath, name), ROOT)
                assert os.path.exists(os.path.join(site, rel)), f"{rel} is not installed (package-data?)"

    hc = _healthcheck_argv(dockerfile[-1])
    port = free_port()
    env = _clean_env({"ORDERTRACK_PORT": str(port), "TMPDIR": str(tmp_path / "data" / "tmp")})
    os.makedirs(env["TMPDIR"])
    down = subprocess.run([py] + hc[1:], env=env, capture_output=True, timeout=30)
    assert down.returncode != 0, "the health check passes with no server"

    log = open(tmp_path / "serve.log", "w")
    proc = subprocess.Popen([str(image_venv / "bin" / "ordertrack"), "serve", "--host", "127.0.0.1",
                             "--data-dir", str(tmp_path / "data"), "--log-level", "warning"],
                            cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, open(tmp_path / "serve.log").read()
            try:
                if httpx.get(url + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "server did not come up"
            time.sleep(0.2)
        up = subprocess.run([py] + hc[1:], env=env, capture_output=True, text=True, timeout=30)
        assert up.returncode == 0, up.stderr  # the image's HEALTHCHECK command
        assert httpx.get(url + "/readyz", timeout=10).status_code == 200

        # a job end to end on the installed package (spawned pool workers import it too)
        from engine.synth.video import preset, render_video

        clip = str(tmp_path / "clip.mp4")
        render_video(clip, preset("phone", width=640, height=360, seconds=1.0, seed=2))
        code = ("import sys; from service.client import Client\n"
                "with Client(sys.argv[1]) as c:\n"
                "    job = c.submit_video(sys.argv[2], stages=1)\n"
                "    job.wait(timeout=120)\n"
                "    print(job.result().meta.n_frames)\n")
        r = subprocess.run([py, "-c", code, url, clip], cwd=tmp_path, env=_clean_env(), capture_output=True,
                           text=True, timeout=180)
        assert r.returncode == 0, r.stderr + open(tmp_path / "serve.log").read()
        assert int(r.stdout.strip()) == 30
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def test_compose_dask_profile(compose):
    """The optional "dask" profile: a scheduler and N workers from the api's image on the api's data volume."""
    services = compose["services"]
    assert "profiles" not in services["api"], "the api runs without the profile"
    sched, worker = services["dask-scheduler"], services["dask-worker"]
    assert sched["profiles"] == worker["profiles"] == ["dask"]
    assert sched["image"] == worker["image"] == services["api"]["image"]
    assert sched["command"][:2] == ["dask", "scheduler"] and "8786" in sched["command"]
    assert worker["command"][:3] == ["dask", "worker", "tcp://dask-scheduler:8786"]
    assert worker["volumes"] == services["api"]["volumes"], "the workers read the uploads at the api's paths"
    assert _interpolate(str(worker["deploy"]["replicas"]), {}) == "2"
    from service.settings import load_settings

    env = {k: _interpolate(str(v), {"ORDERTRACK_EXECUTOR": "dask"}) for k, v in services["api"]["environment"].items()}
    s = load_settings(env=env)
    assert s.executor == "dask" and s.dask_scheduler == "tcp://dask-scheduler:8786"
