"""``ordertrack serve``: the REST service (uvicorn + the job runner)."""

from __future__ import annotations

import argparse

from .common import examples

DESCRIPTION = """\
Run the REST service and its web page (http://HOST:PORT/): uploads, tracking
jobs on a pool of processes, results kept in a SQLite store under --data-dir.
Each setting comes from its flag, else its ORDERTRACK_* environment variable,
else the default. The port is checked first: a busy one ends the command at
once (exit status 2)."""


def add_parser(sub) -> None:
    p = sub.add_parser(
        "serve", help="run the REST service and its web page", description=DESCRIPTION,
        epilog=examples("ordertrack serve                          # http://127.0.0.1:8000",
                        "ORDERTRACK_API_KEY=secret ordertrack serve --host 0.0.0.0 --port 8080 --workers 2"),
    )
    p.add_argument("--host", default=None, help="bind address (env ORDERTRACK_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (env ORDERTRACK_PORT, default 8000)")
    p.add_argument("--data-dir", default=None, help="jobs database, uploads and results "
                   "(env ORDERTRACK_DATA_DIR, default ./ordertrack-data)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes: jobs run at once, and a video job's chunks are shared out over all of "
                        "them (env ORDERTRACK_WORKERS, default 1)")
    p.add_argument("--max-upload-mb", type=float, default=None,
                   help="largest accepted upload, MiB (env ORDERTRACK_MAX_UPLOAD_MB, default 2048)")
    p.add_argument("--max-queued", type=int, default=None,
                   help="queued jobs before new ones get 429 (env ORDERTRACK_MAX_QUEUED, default 100)")
    p.add_argument("--upload-idle-timeout-s", type=float, default=None,
                   help="408 for an upload that sends nothing this long (env ORDERTRACK_UPLOAD_IDLE_TIMEOUT_S, "
                        "default 60); a long upload that keeps sending is never cut off")
    p.add_argument("--worker-nice", type=int, default=None,
                   help="nice value 0..19 of the tracking processes, so the API keeps its CPU "
                        "(env ORDERTRACK_WORKER_NICE, default 0)")
    p.add_argument("--max-analysis-mb", type=float, default=None,
                   help="memory one order analysis may take, MiB, estimated from its parameters at submission "
                        "(422 above it; env ORDERTRACK_MAX_ANALYSIS_MB, default 1024)")
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"),
                   help="what the server logs on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from ..api.app import create_app
    from ..settings import load_settings

    settings = load_settings(host=args.host, port=args.port, data_dir=args.data_dir, workers=args.workers,
                             max_upload_mb=args.max_upload_mb, max_queued=args.max_queued,
                             upload_idle_timeout_s=args.upload_idle_timeout_s, worker_nice=args.worker_nice,
                             max_analysis_mb=args.max_analysis_mb)
    check_port(settings.host, settings.port)  # before the store, the pool or a log line
    app = create_app(settings)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level, **UVICORN_TIMEOUTS)
    return 0


def check_port(host: str, port: int) -> None:
    """InputError (exit 2, one line) when ``host:port`` cannot be listened on; the socket is closed again.

    Bound like uvicorn binds (SO_REUSEADDR), so a port left in TIME_WAIT by a
    server that just stopped counts as free, and one another server listens on
    as busy.
    """
    import errno
    import socket

    from engine.errors import InputError

    try:
        family, kind, proto, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                          flags=socket.AI_PASSIVE)[0]
    except (socket.gaierror, UnicodeError) as exc:
        why = getattr(exc, "strerror", None) or exc
        raise InputError(f"host {host}: not an address ({why}); check --host") from None
    except OverflowError:
        raise InputError(f"port {port}: not a port number (0..65535); check --port") from None
    with socket.socket(family, kind, proto) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(addr)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise InputError(f"port {port} is in use (another ordertrack serve?); stop it or give --port") from None
            if exc.errno == errno.EACCES:
                raise InputError(f"port {port}: permission denied (ports below 1024 need privileges); "
                                 "give --port") from None
            if exc.errno == errno.EADDRNOTAVAIL:
                raise InputError(f"host {host}: not an address of this machine; check --host") from None
            raise InputError(f"cannot listen on {host}:{port} ({exc.strerror or exc})") from None


#: uvicorn has no total request timeout, and must not get one: a 2 GiB upload
#: over a slow link takes as long as it takes. What is bounded instead: an
#: idle keep-alive connection (closed after 30 s), a stalled upload (408 after
#: ``upload_idle_timeout_s`` without data, in the app), and shutdown (open
#: SSE streams and uploads get 10 s after SIGTERM, then are closed).
UVICORN_TIMEOUTS = {"timeout_keep_alive": 30, "timeout_graceful_shutdown": 10}
