"""``ordertrack serve``: the REST service (uvicorn + the job runner)."""

from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser("serve", help="run the REST service")
    p.add_argument("--host", default=None, help="bind address (env ORDERTRACK_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="port (env ORDERTRACK_PORT, default 8000)")
    p.add_argument("--data-dir", default=None, help="jobs database, uploads and results "
                   "(env ORDERTRACK_DATA_DIR, default ./ordertrack-data)")
    p.add_argument("--workers", type=int, default=None, help="tracking processes (env ORDERTRACK_WORKERS, default 1)")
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
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from ..api.app import create_app
    from ..settings import load_settings

    settings = load_settings(host=args.host, port=args.port, data_dir=args.data_dir, workers=args.workers,
                             max_upload_mb=args.max_upload_mb, max_queued=args.max_queued,
                             upload_idle_timeout_s=args.upload_idle_timeout_s, worker_nice=args.worker_nice)
    app = create_app(settings)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level, **UVICORN_TIMEOUTS)
    return 0


#: uvicorn has no total request timeout, and must not get one: a 2 GiB upload
#: over a slow link takes as long as it takes. What is bounded instead: an
#: idle keep-alive connection (closed after 30 s), a stalled upload (408 after
#: ``upload_idle_timeout_s`` without data, in the app), and shutdown (open
#: SSE streams and uploads get 10 s after SIGTERM, then are closed).
UVICORN_TIMEOUTS = {"timeout_keep_alive": 30, "timeout_graceful_shutdown": 10}
