"""Result files under the data directory. File names come only from integer ids.

Layout: ``jobs/<job_id>/trial_<index>.npz`` (one TrialResult, ``np.savez``, loaded with
``allow_pickle=False``) and ``jobs/<job_id>/results.json`` (the aggregate). The
database stores these paths relative to the data directory, plus their sha256.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import time
import zipfile
from pathlib import Path

import numpy as np


class IntegrityError(RuntimeError):
    """A stored file is missing or does not match its recorded sha256."""


def job_dir_rel(job_id: int) -> str:
    return f"jobs/{int(job_id)}"


def trial_rel(job_id: int, index: int) -> str:
    return f"{job_dir_rel(job_id)}/trial_{int(index)}.npz"


def results_rel(job_id: int) -> str:
    return f"{job_dir_rel(job_id)}/results.json"


def resolve(data_dir: Path, rel: str) -> Path:
    """Absolute path of a stored relative path; refuses anything outside ``data_dir``."""
    path = (data_dir / rel).resolve()
    if not path.is_relative_to(data_dir.resolve()):
        raise IntegrityError(f"stored path escapes the data directory: {rel!r}")
    return path


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


NPZ_DATE = (1980, 1, 1, 0, 0, 0)  # fixed zip timestamp: same arrays -> same bytes -> same sha256


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """``np.savez`` layout (one ``.npy`` per key, no pickle), byte-for-byte reproducible.

    ``np.savez`` stamps each zip member with the current time, so two runs of the same
    trial would get different sha256; this writes the same format with a fixed date.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for key, value in arrays.items():
            with zf.open(zipfile.ZipInfo(f"{key}.npy", date_time=NPZ_DATE), "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)
    return buf.getvalue()


def write_temp(data_dir: Path, rel: str, data: bytes, tag: str) -> Path:
    """Write ``data`` next to its final place (``<rel>.<tag>.tmp``), fsynced."""
    final = resolve(data_dir, rel)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f"{final.name}.{tag}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    return tmp


def publish(tmp: Path, data_dir: Path, rel: str) -> None:
    os.replace(tmp, resolve(data_dir, rel))


def discard(tmp: Path) -> None:
    try:
        tmp.unlink()
    except FileNotFoundError:
        pass
    try:
        tmp.parent.rmdir()  # only if now empty
    except OSError:
        pass


def sweep_temp(data_dir: Path, older_than_s: float) -> list[Path]:
    """Delete ``*.tmp`` files under ``jobs/`` not touched for ``older_than_s`` seconds.

    A worker killed between writing a result's temporary file and publishing it leaves
    the file behind; no live writer keeps one that long (it publishes right after).
    """
    root = data_dir / "jobs"
    cutoff = time.time() - older_than_s
    removed = []
    for tmp in root.glob("*/*.tmp") if root.is_dir() else ():
        try:
            if tmp.stat().st_mtime < cutoff:
                tmp.unlink()
                removed.append(tmp)
        except FileNotFoundError:
            pass
    return removed


def discard_temps_of(data_dir: Path, rel: str) -> list[Path]:
    """Delete every temporary file of one result (a re-claimed task: its dead writer's)."""
    final = resolve(data_dir, rel)
    removed = []
    for tmp in final.parent.glob(f"{final.name}.*.tmp") if final.parent.is_dir() else ():
        try:
            tmp.unlink()
            removed.append(tmp)
        except FileNotFoundError:
            pass
    return removed


def probe_writable(data_dir: Path) -> str | None:
    """None if a small file can be written under ``data_dir``, else the reason."""
    probe = data_dir / f".probe-{os.getpid()}.tmp"
    try:
        with open(probe, "wb") as f:
            f.write(b"liaison storage probe\n" * 8)
            f.flush()
        return None
    except OSError as exc:
        return f"{exc.strerror or exc} ({data_dir})"
    finally:
        try:
            probe.unlink()
        except OSError:
            pass


def read_verified(data_dir: Path, rel: str | None, sha256: str | None) -> bytes:
    if not rel or not sha256:
        raise IntegrityError("no stored file")
    try:
        data = resolve(data_dir, rel).read_bytes()
    except FileNotFoundError:
        raise IntegrityError(f"stored file is missing: {rel}") from None
    if sha256_bytes(data) != sha256:
        raise IntegrityError(f"stored file does not match its sha256: {rel}")
    return data


def load_npz(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def load_json(data: bytes):
    return json.loads(data)


def remove_job_files(data_dir: Path, job_id: int) -> None:
    shutil.rmtree(resolve(data_dir, job_dir_rel(job_id)), ignore_errors=True)
