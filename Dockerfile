# liaison: engine + service + dashboard in one image (no build step, no CDN).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 \
    LIAISON_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/tmp/numba-cache

WORKDIR /srv/liaison
COPY pyproject.toml README.md* ./
COPY liaison ./liaison
COPY app ./app
COPY migrations ./migrations
COPY alembic.ini ./
COPY frontend ./frontend
# Editable install: app/ finds migrations/ and frontend/ next to it, as in a checkout.
RUN pip install -e ".[dask]" \
    && useradd --create-home --uid 1000 liaison \
    && mkdir -p /data && chown liaison /data
USER liaison
VOLUME ["/data"]
EXPOSE 8000

# Inside a container the API must listen on all interfaces; publish the port on
# 127.0.0.1 (see docker-compose.yml) to keep it local.
CMD ["liaison", "serve", "--host", "0.0.0.0", "--port", "8000"]
