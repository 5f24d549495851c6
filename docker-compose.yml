# liaison service: one-shot migrations, the API + dashboard, scalable workers, one volume.
#   docker compose up --scale worker=4
#   docker compose --profile dask up          (trials run on the Dask cluster instead)
# Every command below is also run without Docker by tests/test_service_deploy.py.

x-liaison: &liaison
  build: .
  image: liaison:latest
  volumes:
    - liaison-data:/data
  environment: &env
    LIAISON_DATA_DIR: /data
    LIAISON_API_TOKEN: ${LIAISON_API_TOKEN:-}

services:
  migrate:
    <<: *liaison
    command: ["python", "-m", "app.cli", "migrate"]
    restart: "no"

  api:
    <<: *liaison
    command: ["liaison", "serve", "--host", "0.0.0.0", "--port", "8000", "--workers", "0"]
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

  worker:
    <<: *liaison
    command: ["liaison", "worker"]
    depends_on:
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped
    stop_grace_period: 15s

  # --- optional Dask cluster: `docker compose --profile dask up` -----------------------
  dask-scheduler:
    <<: *liaison
    profiles: ["dask"]
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]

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

volumes:
  liaison-data:
