"""Which workers are still starting (loading the engine): for ``/api/health`` and the job page.

A worker writes ``<data_dir>/.workers/<its id>.json`` with ``state`` ``starting`` when it
begins, ``ready`` once its executor has warmed up (a local one loads or compiles its Numba
kernels: up to about a minute on a cold cache), and removes it when it stops. A file left
by a killed worker is ignored: on this host once its process is gone, from another host
(a shared volume) once it is older than :data:`STARTING_MAX_S`.
"""

from __future__ import annotations

import json
import os
import re
import socket
import time
from pathlib import Path

STATE_DIR = ".workers"
STARTING_MAX_S = 600.0  # seconds after which a "starting" file from another host is stale


def _path(data_dir: Path, worker_id: str) -> Path:
    return Path(data_dir) / STATE_DIR / (re.sub(r"[^A-Za-z0-9_.-]", "_", worker_id) + ".json")


def mark(data_dir: Path, worker_id: str, state: str) -> None:
    """Record ``state`` (``starting`` or ``ready``); a write failure only loses the hint."""
    path = _path(data_dir, worker_id)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"state": state, "host": socket.gethostname(), "pid": os.getpid(),
                                   "t": time.time()}))
        os.replace(tmp, path)
    except OSError:
        pass


def clear(data_dir: Path, worker_id: str) -> None:
    try:
        _path(data_dir, worker_id).unlink()
    except OSError:
        pass


def _alive(info: dict, mtime: float) -> bool:
    if info.get("host") == socket.gethostname():
        try:
            os.kill(int(info.get("pid", -1)), 0)
            return True
        except (OSError, ValueError):
            return False
    return time.time() - mtime < STARTING_MAX_S


def starting(data_dir: Path) -> int:
    """How many live workers are still starting."""
    n = 0
    try:
        files = list((Path(data_dir) / STATE_DIR).glob("*.json"))
    except OSError:
        return 0
    for f in files:
        try:
            info, mtime = json.loads(f.read_text()), f.stat().st_mtime
        except (OSError, ValueError):
            continue
        n += info.get("state") == "starting" and _alive(info, mtime)
    return n
