# liaison: engine + service + dashboard in one image, installed from the wheel (no build
# step for the dashboard, no CDN). The same wheel CI smoke-tests (.ci/wheel_smoke.py).
# Every package in the image's venv (/opt/liaison) is pinned by requirements.lock
# (refreshed by scripts/lock_requirements.sh); .ci/docker_e2e.sh checks that.
#
# Build arguments:
#   BASE_IMAGE  a Python 3.11 image with `python` on PATH (default python:3.11-slim). Where
#               it cannot be pulled, scripts/docker_base.sh builds a stand-in from Debian.
#   CA_BUNDLE   a PEM file in the build context that pip must trust besides the base's
#               roots: the CA of a TLS-inspecting proxy (e.g. the file PIP_CERT names on
#               the host). Only the build stage sees it; the final image does not hold it.
#               Never commit it (.gitignore keeps /*.pem and /*.crt out).
ARG BASE_IMAGE=python:3.11-slim

# --- build: a venv with the pinned dependencies and the wheel -----------------------------
FROM ${BASE_IMAGE} AS build
ARG CA_BUNDLE=
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_DEFAULT_TIMEOUT=120 PIP_PROGRESS_BAR=off
WORKDIR /src
# COPY needs a source: without CA_BUNDLE the lock is simply copied twice.
COPY requirements.lock ${CA_BUNDLE:-requirements.lock} /src/in/
RUN set -eu; \
    if [ -n "${CA_BUNDLE}" ]; then \
      cat /etc/ssl/certs/ca-certificates.crt "/src/in/$(basename "${CA_BUNDLE}")" > /src/ca.pem 2>/dev/null \
        || cp "/src/in/$(basename "${CA_BUNDLE}")" /src/ca.pem; \
      printf '[global]\ncert = /src/ca.pem\n' > /etc/pip.conf; \
    fi; \
    python -m venv /opt/liaison; \
    /opt/liaison/bin/pip install --no-deps --require-virtualenv -r /src/in/requirements.lock; \
    /opt/liaison/bin/pip check
COPY pyproject.toml README.md ./
COPY liaison ./liaison
COPY app ./app
COPY migrations ./migrations
COPY frontend ./frontend
# The wheel's build backend (setuptools, in pip's isolated build env) stays in this stage.
RUN /opt/liaison/bin/pip wheel --no-deps --wheel-dir /dist . \
    && /opt/liaison/bin/pip install --no-deps /dist/liaison-*.whl \
    && /opt/liaison/bin/pip check \
    && /opt/liaison/bin/pip uninstall -y -q setuptools pip

# --- the runtime: the venv and nothing of the source tree or the build -------------------
FROM ${BASE_IMAGE}

ENV PATH=/opt/liaison/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    OPENBLAS_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 \
    LIAISON_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/opt/liaison-numba-cache

COPY --from=build /opt/liaison /opt/liaison
RUN useradd --create-home --uid 1000 liaison \
    && mkdir -p /data "${NUMBA_CACHE_DIR}" && chown liaison /data "${NUMBA_CACHE_DIR}"
USER liaison
# Compile the Numba kernels now, into NUMBA_CACHE_DIR, so that no container pays the JIT
# warm-up (tens of seconds) again: one short trial of each preset family (J2/J3 and the
# rotating C22/S22 field). Numba recompiles by itself on a CPU other than the builder's.
RUN python -m app.warm_cache
WORKDIR /home/liaison
VOLUME ["/data"]
EXPOSE 8000

# Inside a container the API must listen on all interfaces; publish the port on
# 127.0.0.1 (see docker-compose.yml) to keep it local.
CMD ["liaison", "serve", "--host", "0.0.0.0", "--port", "8000"]
