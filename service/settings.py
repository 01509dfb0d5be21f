"""Service settings: command-line flags > ``ORDERTRACK_*`` environment > defaults."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields, replace

from engine.errors import InputError


@dataclass(frozen=True)
class Settings:
    host: str = "127.0.0.1"
    port: int = 8000
    data_dir: str = "./ordertrack-data"
    workers: int = 1
    max_upload_mb: float = 2048.0  # 2 GiB
    max_queued: int = 100
    api_key: str | None = None
    #: An upload that sends nothing for this long is answered 408 (a long upload that keeps sending never times out).
    upload_idle_timeout_s: float = 60.0
    #: nice value of the pool workers (0: same priority as the server)
    worker_nice: int = 0
    #: where jobs run: "local" (a process pool on this machine) or "dask" (chunks on a Dask cluster)
    executor: str = "local"
    #: the Dask scheduler's address (executor "dask"), e.g. tcp://dask-scheduler:8786
    dask_scheduler: str | None = None
    #: free disk space kept in reserve, MiB: below it /readyz is 503 and uploads are answered 507
    min_free_mb: float = 100.0
    #: memory one order analysis may take, MiB (estimated from its parameters before it starts; 422 above it)
    max_analysis_mb: float = 1024.0

    @property
    def min_free_bytes(self) -> int:
        return int(self.min_free_mb * 1024 * 1024)

    @property
    def max_analysis_bytes(self) -> int:
        return int(self.max_analysis_mb * 1024 * 1024)

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)

    @property
    def db_path(self) -> str:
        return os.path.join(self.data_dir, "jobs.sqlite3")

    @property
    def uploads_dir(self) -> str:
        return os.path.join(self.data_dir, "uploads")

    @property
    def jobs_dir(self) -> str:
        return os.path.join(self.data_dir, "jobs")


#: setting -> (its ORDERTRACK_* environment variable, its type)
ENV_VARS = {
    "host": ("ORDERTRACK_HOST", str),
    "port": ("ORDERTRACK_PORT", int),
    "data_dir": ("ORDERTRACK_DATA_DIR", str),
    "workers": ("ORDERTRACK_WORKERS", int),
    "max_upload_mb": ("ORDERTRACK_MAX_UPLOAD_MB", float),
    "max_queued": ("ORDERTRACK_MAX_QUEUED", int),
    "api_key": ("ORDERTRACK_API_KEY", str),
    "upload_idle_timeout_s": ("ORDERTRACK_UPLOAD_IDLE_TIMEOUT_S", float),
    "worker_nice": ("ORDERTRACK_WORKER_NICE", int),
    "executor": ("ORDERTRACK_EXECUTOR", str),
    "dask_scheduler": ("ORDERTRACK_DASK_SCHEDULER", str),
    "min_free_mb": ("ORDERTRACK_MIN_FREE_MB", float),
    "max_analysis_mb": ("ORDERTRACK_MAX_ANALYSIS_MB", float),
}


def load_settings(env: dict | None = None, **flags) -> Settings:
    """Settings from ``flags`` (None = not given), then the environment, then defaults."""
    env = os.environ if env is None else env
    values: dict = {}
    for name, (var, conv) in ENV_VARS.items():
        raw = env.get(var)
        if raw is None or raw == "":
            continue
        try:
            values[name] = conv(raw)
        except ValueError:
            raise InputError(f"{var}={raw!r} is not a valid {conv.__name__}") from None
    known = {f.name for f in fields(Settings)}
    for name, value in flags.items():
        if name not in known:
            raise TypeError(f"unknown setting {name}")
        if value is not None:
            values[name] = value
    settings = replace(Settings(), **values)
    if settings.workers < 1:
        raise InputError("workers must be at least 1")
    if settings.max_upload_mb <= 0:
        raise InputError("max upload size must be positive")
    if settings.max_queued < 1:
        raise InputError("max queued jobs must be at least 1")
    if not (0 <= settings.worker_nice <= 19):
        raise InputError("worker nice must be 0..19")
    if not settings.upload_idle_timeout_s > 0:
        raise InputError("the upload idle timeout must be positive")
    if settings.executor not in ("local", "dask"):
        raise InputError(f"executor {settings.executor!r}: expected local or dask")
    if settings.executor == "dask" and not settings.dask_scheduler:
        raise InputError("executor dask needs the scheduler address (ORDERTRACK_DASK_SCHEDULER=tcp://host:8786)")
    if not (settings.min_free_mb >= 0 and math.isfinite(settings.min_free_mb)):
        raise InputError("the free-space reserve (min free MiB) must be 0 or more")
    if not (settings.max_analysis_mb > 0 and math.isfinite(settings.max_analysis_mb)):
        raise InputError("the order analysis memory budget (max analysis MiB) must be positive")
    if not (0 <= settings.port <= 65535):
        raise InputError(f"port {settings.port} is out of range")
    return settings
