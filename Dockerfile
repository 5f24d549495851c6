# liaison: engine + service + dashboard in one image, installed from the wheel (no build
# step for the dashboard, no CDN). The same wheel CI smoke-tests (.ci/wheel_smoke.py).

# --- build the wheel from the checkout -------------------------------------------------
FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY liaison ./liaison
COPY app ./app
COPY migrations ./migrations
COPY frontend ./frontend
RUN pip install --no-cache-dir build && python -m build --wheel --outdir /dist .

# --- the runtime: the installed wheel and nothing of the source tree --------------------
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 \
    LIAISON_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/tmp/numba-cache

COPY --from=build /dist /dist
# the wheel carries frontend/ and migrations/ as package data (app/frontend, app/migrations)
RUN WHEEL="$(ls /dist/liaison-*.whl)" && pip install "${WHEEL}[dask]" && rm -rf /dist \
    && useradd --create-home --uid 1000 liaison \
    && mkdir -p /data && chown liaison /data
USER liaison
WORKDIR /home/liaison
VOLUME ["/data"]
EXPOSE 8000

# Inside a container the API must listen on all interfaces; publish the port on
# 127.0.0.1 (see docker-compose.yml) to keep it local.
CMD ["liaison", "serve", "--host", "0.0.0.0", "--port", "8000"]
