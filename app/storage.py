"""Result files under the data directory. File names come only from integer ids.

Layout: ``jobs/<job_id>/trial_<index>.npz`` (one TrialResult, ``np.savez``, loaded with
``allow_pickle=False``) and ``jobs/<job_id>/results.json`` (the aggregate). The
database stores these paths relative to the data directory, plus their sha256.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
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


def stored_arrays(arrays: dict) -> dict[str, np.ndarray]:
    """The arrays exactly as ``load_npz(npz_bytes(arrays))`` gives them back (same dtype,
    shape, memory order and values; own, writable copies), without the round trip."""
    out = {}
    for key, value in arrays.items():
        a = np.asanyarray(value)
        out[key] = np.array(a, order="F" if a.flags.f_contiguous and not a.flags.c_contiguous else "C",
                            copy=True, subok=False)
    return out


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


def verify(data_dir: Path, rel: str | None, sha256: str | None) -> None:
    """Raise :class:`IntegrityError` unless the stored file exists and matches its sha256
    (read in 1 MiB blocks: nothing kept in memory)."""
    if not rel or not sha256:
        raise IntegrityError("no stored file")
    h = hashlib.sha256()
    try:
        with resolve(data_dir, rel).open("rb") as f:
            for block in iter(lambda: f.read(2**20), b""):
                h.update(block)
    except FileNotFoundError:
        raise IntegrityError(f"stored file is missing: {rel}") from None
    if h.hexdigest() != sha256:
        raise IntegrityError(f"stored file does not match its sha256: {rel}")


def load_npz(data: bytes) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` (``allow_pickle=False``).

    The files :func:`npz_bytes` writes (stored, not compressed, plain dtypes) are read
    straight from ``data``: ``np.load`` parses every member's header with
    ``ast.literal_eval``, which was most of the time a study cell's aggregation spent
    reading its trials (about 3.5 ms a file, against 0.8 ms here). Anything else goes
    to ``np.load``. Both give the same arrays, bit for bit.
    """
    try:
        return _load_stored_npz(data)
    except _NotPlain:
        pass
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


class _NotPlain(Exception):
    """This ``.npz`` is not the plain stored layout; read it with ``np.load``."""


_NPY_MAGIC = b"\x93NUMPY"
_HEADERS: dict[bytes, tuple[np.dtype, bool, tuple[int, ...]]] = {}  # npy header -> (dtype, fortran, shape)


def _npy_header(header: bytes) -> tuple[np.dtype, bool, tuple[int, ...]]:
    parsed = _HEADERS.get(header)
    if parsed is None:
        import ast

        d = ast.literal_eval(header.decode("latin1"))
        if not (isinstance(d, dict) and set(d) == {"descr", "fortran_order", "shape"} and isinstance(d["descr"], str)
                and isinstance(d["fortran_order"], bool) and isinstance(d["shape"], tuple)
                and all(isinstance(n, int) and n >= 0 for n in d["shape"])):
            raise _NotPlain
        dtype = np.dtype(d["descr"])
        if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
            raise _NotPlain
        parsed = (dtype, d["fortran_order"], d["shape"])
        if len(_HEADERS) < 4096:
            _HEADERS[header] = parsed
    return parsed


def _load_stored_npz(data: bytes) -> dict[str, np.ndarray]:
    view = memoryview(data)
    out = {}
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        for info in zf.infolist():
            if info.compress_type != zipfile.ZIP_STORED or info.flag_bits & 0x1 or not info.filename.endswith(".npy"):
                raise _NotPlain
            local = info.header_offset
            if data[local:local + 4] != b"PK\x03\x04":
                raise _NotPlain
            name_len = int.from_bytes(data[local + 26:local + 28], "little")
            extra_len = int.from_bytes(data[local + 28:local + 30], "little")
            start = local + 30 + name_len + extra_len
            member = view[start:start + info.file_size]
            if len(member) != info.file_size or bytes(member[:6]) != _NPY_MAGIC:
                raise _NotPlain
            major = member[6]
            if major == 1:
                hlen, hstart = int.from_bytes(member[8:10], "little"), 10
            elif major in (2, 3):
                hlen, hstart = int.from_bytes(member[8:12], "little"), 12
            else:
                raise _NotPlain
            dtype, fortran, shape = _npy_header(bytes(member[hstart:hstart + hlen]))
            count = math.prod(shape)
            body = member[hstart + hlen:]
            if len(body) != count * dtype.itemsize:
                raise _NotPlain
            array = np.frombuffer(body, dtype=dtype, count=count)
            array = array.reshape(shape[::-1]).T if fortran else array.reshape(shape)
            out[info.filename[:-4]] = array.copy(order="K")
    return out


def load_json(data: bytes):
    return json.loads(data)


def remove_job_files(data_dir: Path, job_id: int) -> None:
    shutil.rmtree(resolve(data_dir, job_dir_rel(job_id)), ignore_errors=True)
