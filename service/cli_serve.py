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
    p.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from .app import create_app
    from .settings import load_settings

    settings = load_settings(host=args.host, port=args.port, data_dir=args.data_dir, workers=args.workers,
                             max_upload_mb=args.max_upload_mb)
    app = create_app(settings)
    # No request timeout: long uploads are streamed; keep-alive timeout only bounds idle connections.
    uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level, timeout_keep_alive=30)
    return 0
