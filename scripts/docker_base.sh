#!/usr/bin/env bash
# Build a stand-in for the Dockerfile's base image from Debian packages, for a machine that
# cannot pull it (no route to a container registry, only to a Debian mirror).
#
#   sudo scripts/docker_base.sh                 # tags python:3.11-slim (the Dockerfile's default)
#   sudo scripts/docker_base.sh my/base:tag     # or any tag; then build with BASE_IMAGE=my/base:tag
#
# It is Debian bookworm (minbase) with python3 (3.11), python3-venv and ca-certificates, and a
# venv at /opt/venv first on PATH (Debian refuses pip into its own Python), so `python` and
# `pip` answer as in the official image. Needs root, debootstrap and a running Docker engine.
# The root file system is kept as a tarball in $LIAISON_BASE_CACHE (default
# /var/cache/liaison-ci), so a second run only imports it (seconds, against about 1.5 minutes).
# The mirror is the one apt already uses ($DEBIAN_MIRROR overrides it).
set -euo pipefail

TAG="${1:-python:3.11-slim}"
CACHE="${LIAISON_BASE_CACHE:-/var/cache/liaison-ci}"
TARBALL="$CACHE/base-bookworm-python3.11.tar"
SUITE=bookworm
PACKAGES=python3,python3-venv,ca-certificates

apt_mirror() {
  # the first Debian main archive in apt's sources (deb822 or one-line format)
  local m
  m="$(grep -hs '^URIs:' /etc/apt/sources.list.d/*.sources | awk '{print $2}' | grep -v security | head -n1 || true)"
  [ -n "$m" ] || m="$(grep -hs '^deb ' /etc/apt/sources.list /etc/apt/sources.list.d/*.list \
                       | awk '{print $2}' | grep -v security | head -n1 || true)"
  echo "${m:-http://deb.debian.org/debian}"
}

build_root() {
  local root mirror
  command -v debootstrap >/dev/null || { echo "docker_base: debootstrap is missing (apt-get install debootstrap)" >&2; exit 1; }
  mirror="${DEBIAN_MIRROR:-$(apt_mirror)}"
  root="$(mktemp -d /var/tmp/liaison-base.XXXXXX)"
  trap 'rm -rf "$root"' EXIT
  echo "docker_base: debootstrap $SUITE from $mirror (about 1.5 minutes)"
  debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$root" "$mirror" >"$root.log" 2>&1 \
    || { tail -n 30 "$root.log" >&2; rm -f "$root.log"; exit 1; }
  rm -f "$root.log"
  chroot "$root" python3 -m venv /opt/venv
  chroot "$root" apt-get clean
  rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/tmp/*
  mkdir -p "$CACHE"
  tar --numeric-owner -C "$root" -cf "$TARBALL.part" .
  mv "$TARBALL.part" "$TARBALL"
  rm -rf "$root"
  trap - EXIT
}

if docker image inspect "$TAG" >/dev/null 2>&1; then
  echo "docker_base: $TAG is already present"
  exit 0
fi
[ -s "$TARBALL" ] || build_root
docker import \
  --change 'ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'ENV LANG=C.UTF-8' \
  --change 'CMD ["python3"]' \
  --message "liaison stand-in base: Debian $SUITE minbase + $PACKAGES, venv /opt/venv" \
  "$TARBALL" "$TAG" >/dev/null
echo "docker_base: imported $TAG from $TARBALL ($(docker run --rm "$TAG" python --version))"
