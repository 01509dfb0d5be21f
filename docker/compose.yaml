# ordertrack REST service on one machine (e.g. a plant PC); see docker/README.md.
#
#   docker compose -f docker/compose.yaml up -d --build
#
# Settings come from the environment or a .env file next to this file
# (docker/.env); every one has a safe default:
#   ORDERTRACK_BIND           address the port is published on (default 127.0.0.1:
#                             this PC only; 0.0.0.0 for the plant network, with an API key)
#   ORDERTRACK_HOST_PORT      port on this PC (default 8000)
#   ORDERTRACK_API_KEY        when set, every /v1 call needs "Authorization: Bearer <key>" (default: none)
#   ORDERTRACK_MAX_UPLOAD_MB  largest accepted upload, MiB (default 2048)
#   ORDERTRACK_WORKERS        worker processes, i.e. jobs run at once; a job's chunks use all of them (default 1)
#   ORDERTRACK_MAX_QUEUED     queued jobs before new uploads get 429 (default 100)
#   ORDERTRACK_WORKER_NICE    nice value of the tracking processes (default 10: the PC's other
#                             programs and the API stay responsive while a job runs)
#   ORDERTRACK_EXECUTOR       local (default: tracking processes in the api container) or dask
#   ORDERTRACK_DASK_SCHEDULER the Dask scheduler (default tcp://dask-scheduler:8786, the profile's)
#   ORDERTRACK_DASK_WORKERS   dask-worker containers of the "dask" profile (default 2)
#
# Optional Dask cluster (profile "dask"): a scheduler and N workers from the same
# image, sharing the data volume (tasks pass paths on it, never video bytes):
#   ORDERTRACK_EXECUTOR=dask docker compose -f docker/compose.yaml --profile dask up -d --build
# (the image must then be installed with the dask extra: pip install ".[server,dask]")
services:
  api:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: ordertrack:latest
    restart: unless-stopped
    init: true
    ports:
      - "${ORDERTRACK_BIND:-127.0.0.1}:${ORDERTRACK_HOST_PORT:-8000}:8000"
    environment:
      ORDERTRACK_API_KEY: "${ORDERTRACK_API_KEY:-}"
      ORDERTRACK_MAX_UPLOAD_MB: "${ORDERTRACK_MAX_UPLOAD_MB:-2048}"
      ORDERTRACK_WORKERS: "${ORDERTRACK_WORKERS:-1}"
      ORDERTRACK_MAX_QUEUED: "${ORDERTRACK_MAX_QUEUED:-100}"
      ORDERTRACK_WORKER_NICE: "${ORDERTRACK_WORKER_NICE:-10}"
      ORDERTRACK_EXECUTOR: "${ORDERTRACK_EXECUTOR:-local}"
      ORDERTRACK_DASK_SCHEDULER: "${ORDERTRACK_DASK_SCHEDULER:-tcp://dask-scheduler:8786}"
    volumes:
      - ordertrack-data:/data
    healthcheck:
      test: ["CMD", "python", "-c", "import os, sys, urllib.request; port = os.environ.get('ORDERTRACK_PORT') or '8000'; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:' + port + '/healthz', timeout=4).status == 200 else 1)"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 30s
    # Running jobs are put back in the queue on shutdown and finish after the restart.
    stop_grace_period: 30s
    logging:
      driver: local
      options:
        max-size: "10m"
        max-file: "3"

  dask-scheduler:
    profiles: ["dask"]
    image: ordertrack:latest
    restart: unless-stopped
    init: true
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    # no published ports: the api and the workers reach it on the compose network

  dask-worker:
    profiles: ["dask"]
    image: ordertrack:latest
    restart: unless-stopped
    init: true
    depends_on: [dask-scheduler]
    # one single-threaded worker process per container: tracking is CPU-bound and holds the GIL
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nworkers", "1", "--nthreads", "1",
              "--no-dashboard", "--local-directory", "/tmp/dask-worker"]
    volumes:
      - ordertrack-data:/data   # the uploads the chunk tasks read, at the same path as in the api
    deploy:
      replicas: ${ORDERTRACK_DASK_WORKERS:-2}

volumes:
  ordertrack-data:
    name: ordertrack-data   # the same volume as `docker run -v ordertrack-data:/data`
