"""Row 9: a second ``ordertrack serve`` on a busy port says so before anything else, exit 2."""

from __future__ import annotations

import socket

import pytest

from service.cli.serve import check_port

from .conftest import cli


@pytest.fixture
def busy_port():
    with socket.socket() as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield sock.getsockname()[1]


def test_busy_port_exit_2_before_anything(busy_port, tmp_path):
    data = tmp_path / "data"
    r = cli("serve", "--port", str(busy_port), "--data-dir", str(data), cwd=tmp_path, timeout=60)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stdout == ""
    assert r.stderr.splitlines() == [
        f"ordertrack: error: port {busy_port} is in use (another ordertrack serve?); stop it or give --port"]
    assert not data.exists()  # no store, no pool: nothing was started


def test_busy_port_from_the_environment(busy_port, tmp_path):
    import os
    import subprocess
    import sys

    from .conftest import ROOT

    env = dict(os.environ, PYTHONPATH=str(ROOT), ORDERTRACK_PORT=str(busy_port),
               ORDERTRACK_DATA_DIR=str(tmp_path / "d"))
    r = subprocess.run([sys.executable, "-m", "service.cli", "serve"], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and f"port {busy_port} is in use" in r.stderr


def test_check_port_free_and_bad_host():
    from engine.errors import InputError

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    check_port("127.0.0.1", port)  # free (and nothing kept open)
    check_port("127.0.0.1", port)
    with pytest.raises(InputError, match="not an address"):
        check_port("no such host.invalid", port)
