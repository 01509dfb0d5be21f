# syntax=docker/dockerfile:1
# ordertrack REST service (`ordertrack serve`) in a slim Python image.
#
# Build from the repository root (the build context is the repository):
#   docker build -f docker/Dockerfile -t ordertrack .
# or use docker/compose.yaml (see docker/README.md).

ARG PYTHON_VERSION=3.11

# -- build: the package with its `server` and `dask` extras in a self-contained venv
# (one image serves the API and, with the compose `dask` profile, scheduler and workers)
FROM python:${PYTHON_VERSION}-slim AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY pyproject.toml README.md ./
COPY engine ./engine
COPY service ./service
RUN python -m venv /opt/ordertrack \
 && /opt/ordertrack/bin/pip install ".[server,dask]"

# -- runtime: the venv only, a non-root user, data and temp files on a volume ------
FROM python:${PYTHON_VERSION}-slim AS runtime
# OpenCV (headless) and PyAV wheels bundle their native libraries: no apt packages needed.
RUN groupadd --system --gid 10001 ordertrack \
 && useradd --system --uid 10001 --gid 10001 --home-dir /data --no-create-home --shell /usr/sbin/nologin ordertrack \
 && mkdir -p /data/tmp \
 && chown -R 10001:10001 /data
COPY --from=build /opt/ordertrack /opt/ordertrack
ENV PATH=/opt/ordertrack/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    HOME=/data \
    TMPDIR=/data/tmp \
    MPLCONFIGDIR=/data/tmp/matplotlib \
    NUMBA_CACHE_DIR=/data/tmp/numba-cache \
    ORDERTRACK_DATA_DIR=/data \
    ORDERTRACK_PORT=8000
USER 10001:10001
WORKDIR /data
# Jobs database, uploads, results and temporary files: keep them on a volume.
VOLUME ["/data"]
EXPOSE 8000
# No curl in slim images: the health check is a few lines of Python.
HEALTHCHECK --interval=30s --timeout=5s --start-period=30s --retries=3 \
  CMD ["python", "-c", "import os, sys, urllib.request; port = os.environ.get('ORDERTRACK_PORT') or '8000'; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:' + port + '/healthz', timeout=4).status == 200 else 1)"]
# The tracker's compiled kernels (numba) are cached under NUMBA_CACHE_DIR: the
# first job after the volume is created compiles them once (a few seconds).
# Settings from the environment: ORDERTRACK_API_KEY, ORDERTRACK_MAX_UPLOAD_MB, ORDERTRACK_WORKERS, ...
CMD ["ordertrack", "serve", "--host", "0.0.0.0", "--data-dir", "/data"]
