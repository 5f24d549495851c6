# liaison service: one-shot migrations, the API + dashboard, scalable workers, one volume.
#   docker-compose build && docker-compose up          (or `docker compose ...`, Compose v2)
#   docker-compose up --scale worker=4
#   docker-compose --profile dask up    trials run on the Dask cluster: the local `worker`
#                                       is in the `local` profile, which .env turns on by
#                                       default and --profile replaces
# One image, built once (by `migrate`; the other services reuse its tag). README's "Docker
# Compose" section has the build arguments (offline base, a proxy's CA bundle).
# Every command below is also run without Docker by tests/test_service_deploy.py, and the
# whole file for real by .ci/docker_e2e.sh.

x-liaison: &liaison
  image: ${LIAISON_IMAGE:-liaison:latest}
  volumes:
    - liaison-data:/data
  environment: &env
    LIAISON_DATA_DIR: /data
    LIAISON_API_TOKEN: ${LIAISON_API_TOKEN:-}

services:
  migrate:
    <<: *liaison
    build:
      context: .
      args:
        BASE_IMAGE: ${LIAISON_BASE_IMAGE:-python:3.11-slim}
        CA_BUNDLE: ${LIAISON_CA_BUNDLE:-}
    command: ["python", "-m", "app.cli", "migrate"]
    restart: "no"

  api:
    <<: *liaison
    command: ["liaison", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    environment:
      <<: *env
      # set it (e.g. tcp://dask-scheduler:8786) and /api/health reports whether the
      # scheduler answers: `degraded`, naming it, when it does not
      LIAISON_DASK_SCHEDULER: ${LIAISON_DASK_SCHEDULER:-}
    ports:
      - "127.0.0.1:${LIAISON_PORT:-8000}:8000"
    healthcheck:
      # no curl in the image: Python asks /api/health; `degraded` (storage, scheduler) is unhealthy
      test: ["CMD", "python", "-c", "import json, sys, urllib.request as u; h = json.load(u.urlopen('http://127.0.0.1:8000/api/health', timeout=8)); print(h['status']); sys.exit(h['status'] == 'degraded')"]
      interval: 10s
      timeout: 10s
      retries: 3
      start_period: 30s
    depends_on:
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

  worker:
    <<: *liaison
    profiles: ["local"]
    command: ["liaison", "worker"]
    depends_on:
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped
    stop_grace_period: 15s

  # --- optional Dask cluster: `docker-compose --profile dask up` (no local worker) -------
  dask-scheduler:
    <<: *liaison
    profiles: ["dask"]
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    depends_on:
      migrate:
        condition: service_completed_successfully

  dask-worker:
    <<: *liaison
    profiles: ["dask"]
    command: ["dask", "worker", "tcp://dask-scheduler:8786", "--nthreads", "1", "--nworkers", "2"]
    depends_on: [dask-scheduler]

  dask-dispatcher:
    # a worker whose trials run on the cluster (remote workers never touch SQLite)
    <<: *liaison
    profiles: ["dask"]
    command: ["liaison", "worker"]
    environment:
      <<: *env
      LIAISON_DASK_SCHEDULER: tcp://dask-scheduler:8786
    depends_on:
      migrate:
        condition: service_completed_successfully
      dask-scheduler:
        condition: service_started
    restart: unless-stopped

volumes:
  liaison-data:
