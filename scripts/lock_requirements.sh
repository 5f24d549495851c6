#!/usr/bin/env bash
# Refresh requirements.lock: every runtime dependency of the image (liaison[dask]), pinned.
#
#   scripts/lock_requirements.sh            # rewrite requirements.lock from pyproject.toml
#   scripts/lock_requirements.sh --check    # exit 1 if requirements.lock is not what it would write
#
# pip resolves `.[dask]` afresh (--ignore-installed, no local pip configuration: only the
# index, so a wheel cached on this machine cannot sneak in) and its installation report
# names every package it would install; liaison itself is left out. Run it with a
# CPython 3.11 on Linux (the image's Python): markers are evaluated for the interpreter
# that runs it. PYTHON names another interpreter. The image installs from the lock
# (Dockerfile), and a checkout can use it as constraints:
#   pip install -c requirements.lock ".[dask]"
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3}"
LOCK=requirements.lock
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

"$PYTHON" -m venv "$work/venv"
export PIP_CONFIG_FILE=/dev/null PIP_DISABLE_PIP_VERSION_CHECK=1
unset PIP_FIND_LINKS PIP_EXTRA_INDEX_URL PIP_INDEX_URL PIP_CONSTRAINT PIP_NO_INDEX
"$work/venv/bin/python" -m pip install -q --upgrade pip
"$work/venv/bin/python" -m pip install -q --dry-run --ignore-installed --report "$work/report.json" ".[dask]"

"$work/venv/bin/python" - "$work/report.json" "$work/lock" <<'EOF'
import json, platform, re, sys

def normal(name):  # PEP 503
    return re.sub(r"[-_.]+", "-", name).lower()

report = json.load(open(sys.argv[1]))
pins = sorted((normal(i["metadata"]["name"]), i["metadata"]["version"]) for i in report["install"]
              if normal(i["metadata"]["name"]) != "liaison")
py = platform.python_version_tuple()
with open(sys.argv[2], "w") as f:
    f.write("# The runtime dependencies of the image (liaison[dask]), every one pinned.\n"
            f"# Written by scripts/lock_requirements.sh (CPython {py[0]}.{py[1]}, {platform.system()} "
            f"{platform.machine()}); refresh with it, never by hand.\n"
            "# The Dockerfile installs from it; a checkout can take it as constraints:\n"
            "#   pip install -c requirements.lock \".[dask]\"\n")
    f.writelines(f"{name}=={version}\n" for name, version in pins)
EOF

if [ "${1:-}" = "--check" ]; then
  if diff -u <(grep -v '^#' "$LOCK") <(grep -v '^#' "$work/lock"); then
    echo "$LOCK is current"
  else
    echo "$LOCK is stale: run scripts/lock_requirements.sh" >&2
    exit 1
  fi
else
  mv "$work/lock" "$LOCK"
  echo "wrote $LOCK ($(grep -vc '^#' "$LOCK") packages)"
fi
