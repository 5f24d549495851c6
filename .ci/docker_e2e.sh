#!/usr/bin/env bash
# End-to-end test of docker-compose.yml with a real Docker engine (called by .ci/run).
#
#   bash .ci/docker_e2e.sh        # as root; about 10 minutes cold, 3-4 warm
#
# 1. Docker: installs Debian's docker.io, docker-compose (1.29) and debootstrap when they are
#    missing; starts dockerd when none runs, and always stops the one it started (trap).
# 2. The base image: pulled if it can be; else the stand-in of scripts/docker_base.sh, whose
#    root file system is cached in /var/cache/liaison-ci (a warm run only imports it).
# 3. `docker-compose build` (one build; the host's pip CA bundle, PIP_CERT, as CA_BUNDLE);
#    every package in the image's venv must be the one requirements.lock pins.
# 4. `up -d`: the api's healthcheck must say healthy; a 2-trial job to `succeeded` over HTTP,
#    its results.nc; `down -v`.
# 5. `--profile dask up -d`: no local worker may run; the api reports the scheduler reachable;
#    a job to `succeeded` through the dispatcher; then the api with a wrong
#    LIAISON_DASK_SCHEDULER must report `degraded` naming it; `down -v`.
# Skips (exit 0, with the reason) only where Docker cannot run at all: not root, no apt-get
# to install it, or a dockerd that does not come up. Every wait is bounded; on a failure it
# prints the containers' state and logs before it cleans up.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT="$PWD"

T0=$(date +%s)
say() { echo "[docker-e2e $(date -u +%H:%M:%S) +$(( $(date +%s) - T0 ))s] $*"; }
skip() { echo "docker-e2e: SKIPPED, Docker cannot run here: $*"; exit 0; }
fail() { echo "docker-e2e: FAILED: $*" >&2; exit 1; }

BUILD_TIMEOUT_S=1500   # a cold build downloads ~50 wheels and compiles the kernels (~3 min here)
HEALTHY_TIMEOUT_S=240  # from `up -d` to the api's healthcheck saying healthy
JOB_TIMEOUT_S=420      # one 2-trial job, first trial included
DOCKERD_TIMEOUT_S=90   # a dockerd we start must answer within this

export COMPOSE_PROJECT_NAME=liaison-e2e
export LIAISON_IMAGE=liaison-e2e:latest
export LIAISON_BASE_IMAGE="${LIAISON_BASE_IMAGE:-python:3.11-slim}"
export COMPOSE_INTERACTIVE_NO_CLI=1
unset LIAISON_DASK_SCHEDULER LIAISON_API_TOKEN COMPOSE_PROFILES COMPOSE_FILE

WORK="$(mktemp -d /tmp/liaison-docker-e2e.XXXXXX)"
STARTED_DOCKERD=""
CA_COPY=""
PHASE=""      # the compose profile arguments of the phase running, for its logs
PHASE_NAME="" # what it is doing, said on a failure
PASSED=0

compose() { timeout 600 docker-compose "$@"; }

show_logs() {
  [ -n "$PHASE" ] || return 0
  echo "----- docker-compose $PHASE ps -----"
  timeout 60 docker-compose $PHASE ps || true
  echo "----- docker-compose $PHASE logs (last 150 lines per container) -----"
  timeout 120 docker-compose $PHASE logs --no-color --tail=150 || true
}

cleanup() {
  local rc=$?
  set +e
  if [ "$rc" -ne 0 ]; then
    say "failed (exit $rc) during: ${PHASE_NAME:-setup}"
    show_logs
  fi
  if docker info >/dev/null 2>&1; then
    timeout 180 docker-compose --profile local --profile dask down -v --remove-orphans >/dev/null 2>&1
  fi
  [ -n "$CA_COPY" ] && rm -f "$CA_COPY"
  if [ -n "$STARTED_DOCKERD" ]; then
    say "stopping the dockerd this script started (pid $STARTED_DOCKERD)"
    kill "$STARTED_DOCKERD" 2>/dev/null
    for _ in $(seq 60); do kill -0 "$STARTED_DOCKERD" 2>/dev/null || break; sleep 1; done
    kill -9 "$STARTED_DOCKERD" 2>/dev/null
    [ "$rc" -ne 0 ] && { echo "----- dockerd log (tail) -----"; tail -n 40 "$WORK/dockerd.log"; }
  fi
  rm -rf "$WORK"
  say "done in $(( $(date +%s) - T0 )) s (exit $rc)"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# --- 1. Docker -------------------------------------------------------------------------
[ "$(id -u)" = 0 ] || skip "not root (installing and starting Docker needs root)"
need=()
command -v dockerd >/dev/null || need+=(docker.io)
command -v docker-compose >/dev/null || need+=(docker-compose)
command -v debootstrap >/dev/null || need+=(debootstrap)
if [ "${#need[@]}" -gt 0 ]; then
  command -v apt-get >/dev/null || skip "no apt-get to install ${need[*]}"
  say "installing ${need[*]}"
  timeout 600 apt-get update -qq -o DPkg::Lock::Timeout=300 || fail "apt-get update failed"
  DEBIAN_FRONTEND=noninteractive timeout 900 apt-get install -y -qq -o DPkg::Lock::Timeout=300 \
    "${need[@]}" >"$WORK/apt.log" 2>&1 || { tail -n 30 "$WORK/apt.log"; fail "apt-get install ${need[*]} failed"; }
fi
if ! docker info >/dev/null 2>&1; then
  say "no Docker engine answers: starting dockerd"
  nice -n 5 dockerd --pidfile "$WORK/dockerd.pid" >"$WORK/dockerd.log" 2>&1 &   # its containers niced too
  STARTED_DOCKERD=$!
  for _ in $(seq "$DOCKERD_TIMEOUT_S"); do
    docker info >/dev/null 2>&1 && break
    kill -0 "$STARTED_DOCKERD" 2>/dev/null || break
    sleep 1
  done
  if ! docker info >/dev/null 2>&1; then
    tail -n 30 "$WORK/dockerd.log"
    kill "$STARTED_DOCKERD" 2>/dev/null; wait "$STARTED_DOCKERD" 2>/dev/null; STARTED_DOCKERD=""
    skip "dockerd did not come up within ${DOCKERD_TIMEOUT_S} s (its log above)"
  fi
fi
say "Docker $(docker version --format '{{.Server.Version}}'), $(docker-compose version --short 2>/dev/null || echo compose)"

# --- 2. the base image -----------------------------------------------------------------
if ! docker image inspect "$LIAISON_BASE_IMAGE" >/dev/null 2>&1; then
  if timeout 120 docker pull -q "$LIAISON_BASE_IMAGE" >/dev/null 2>&1; then
    say "pulled $LIAISON_BASE_IMAGE"
  else
    say "$LIAISON_BASE_IMAGE cannot be pulled: the stand-in from Debian (scripts/docker_base.sh, cached root)"
    timeout 900 nice -n 5 bash scripts/docker_base.sh "$LIAISON_BASE_IMAGE"
  fi
fi

# --- 3. build ----------------------------------------------------------------------------
cert="${PIP_CERT:-$(python3 -m pip config get global.cert 2>/dev/null || true)}"
if [ -n "$cert" ] && [ -s "$cert" ]; then
  CA_COPY="$ROOT/.docker-e2e-ca.pem"   # in the build context, git-ignored, removed on exit
  cp "$cert" "$CA_COPY"
  export LIAISON_CA_BUNDLE=.docker-e2e-ca.pem
  say "pip in the build trusts $cert (CA_BUNDLE)"
fi
PHASE=" " PHASE_NAME="the build"
timeout 60 docker-compose config -q || fail "docker-compose.yml does not validate"
old_image="$(docker image inspect -f '{{.Id}}' "$LIAISON_IMAGE" 2>/dev/null || true)"
say "docker-compose build"
timeout "$BUILD_TIMEOUT_S" nice -n 5 docker-compose build >"$WORK/build.log" 2>&1 \
  || { tail -n 60 "$WORK/build.log"; fail "docker-compose build failed or took over ${BUILD_TIMEOUT_S} s"; }
grep -E '^(warm_cache|Successfully tagged)' "$WORK/build.log" || true
new_image="$(docker image inspect -f '{{.Id}}' "$LIAISON_IMAGE")"
if [ -n "$old_image" ] && [ "$old_image" != "$new_image" ]; then
  docker rmi "$old_image" >/dev/null 2>&1 || true   # the previous run's image, now untagged
fi
builds="$(grep -E '^Building [^ ]+$' "$WORK/build.log" | tr '\n' ' ' || true)"   # compose's "Building SERVICE" lines
[ "$builds" = "Building migrate " ] || fail "expected one build (migrate), got: $builds"
LOCK_CHECK='
import importlib.metadata as md, os, re, sys
norm = lambda n: re.sub(r"[-_.]+", "-", n).lower()
lock = dict(l.strip().split("==") for l in os.environ["LOCK"].splitlines() if l.strip() and not l.startswith("#"))
have = {norm(d.metadata["Name"]): d.version for d in md.distributions()}
have.pop("liaison")
bad = {n: (v, lock.get(n)) for n, v in have.items() if lock.get(n) != v}
missing = sorted(set(lock) - set(have))
print(f"image venv: {len(have)} packages besides liaison, each the version requirements.lock pins" if not (bad or missing)
      else f"not as locked (installed, locked): {bad}; locked but missing: {missing}")
sys.exit(1 if bad or missing else 0)
'
docker run --rm -e LOCK="$(cat requirements.lock)" --entrypoint python "$LIAISON_IMAGE" -c "$LOCK_CHECK" \
  || fail "the image's packages are not the ones requirements.lock pins"
PASSED=$((PASSED + 1))

port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }

wait_healthy() {  # the api container's Docker health status, until healthy
  local cid status deadline=$(( $(date +%s) + HEALTHY_TIMEOUT_S ))
  while :; do
    cid="$(docker-compose $PHASE ps -q api)"
    status="$(docker inspect -f '{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{end}}' "$cid" 2>/dev/null || echo "none")"
    case "$status" in
      "running healthy") say "api is healthy"; break ;;
      running*) ;;
      *) fail "api container is '$status', not running" ;;
    esac
    [ "$(date +%s)" -lt "$deadline" ] || fail "api not healthy within ${HEALTHY_TIMEOUT_S} s (last: $status)"
    sleep 2
  done
  docker-compose $PHASE ps | tee "$WORK/ps.txt"
  grep -qE '^[^ ]*api.*\(healthy\)' "$WORK/ps.txt" || fail "docker-compose ps does not show the api healthy"
}

running_services() { docker-compose $PHASE ps --services --filter status=running | sort | tr '\n' ' '; }

# --- 4. the default profile: migrate, api, a local worker ---------------------------------
PHASE=" " PHASE_NAME="the default profile"
export LIAISON_PORT="$(port)"
URL="http://127.0.0.1:$LIAISON_PORT"
say "docker-compose up -d (default: .env turns on the local worker) on $URL"
compose up -d
wait_healthy
[ "$(running_services)" = "api worker " ] || fail "expected api and worker running, got: $(running_services)"
python3 .ci/docker_e2e_http.py health "$URL" --expect ok
timeout $((JOB_TIMEOUT_S + 60)) python3 .ci/docker_e2e_http.py job "$URL" --trials 2 --timeout "$JOB_TIMEOUT_S" --out "$WORK/results.nc"
PASSED=$((PASSED + 1))
say "docker-compose down -v"
compose down -v

# --- 5. the dask profile: the cluster replaces the local worker ---------------------------
PHASE="--profile dask" PHASE_NAME="the dask profile"
export LIAISON_PORT="$(port)"
URL="http://127.0.0.1:$LIAISON_PORT"
export LIAISON_DASK_SCHEDULER=tcp://dask-scheduler:8786   # so that the api's health watches it
say "docker-compose --profile dask up -d on $URL"
compose $PHASE up -d
wait_healthy
[ -z "$(docker-compose $PHASE ps -q worker)" ] || fail "the local worker runs in the dask profile"
[ "$(running_services)" = "api dask-dispatcher dask-scheduler dask-worker " ] \
  || fail "expected api and the dask services only, got: $(running_services)"
python3 .ci/docker_e2e_http.py health "$URL" --expect ok --dask-ok
timeout $((JOB_TIMEOUT_S + 60)) python3 .ci/docker_e2e_http.py job "$URL" --trials 2 --timeout "$JOB_TIMEOUT_S"
docker-compose $PHASE logs --no-color dask-dispatcher >"$WORK/dispatcher.log" 2>&1 || true
grep -q "dask tcp://dask-scheduler:8786" "$WORK/dispatcher.log" \
  || fail "the dispatcher did not say it sends trials to the cluster"
[ -z "$(docker-compose $PHASE ps -q worker)" ] || fail "a local worker started during the dask job"
PASSED=$((PASSED + 1))

BAD=tcp://no-such-scheduler:8786
say "the api with LIAISON_DASK_SCHEDULER=$BAD"
PHASE_NAME="the dask profile, a wrong LIAISON_DASK_SCHEDULER"
LIAISON_DASK_SCHEDULER=$BAD compose $PHASE up -d --no-deps api
python3 .ci/docker_e2e_http.py health "$URL" --expect degraded --naming "LIAISON_DASK_SCHEDULER=$BAD" --timeout 120
PASSED=$((PASSED + 1))
say "docker-compose --profile dask down -v"
compose $PHASE down -v
PHASE="" PHASE_NAME=""
echo "docker-e2e: $PASSED passed, 0 failed"
