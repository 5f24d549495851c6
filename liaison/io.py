"""File adapters for the CLI: scenarios, measurement CSVs, result files.

The engine modules are pure; this module and :mod:`liaison.cli` are the only places in
``liaison/`` that touch the filesystem.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from liaison.catalog import PRESET_NAMES, get_preset
from liaison.scenario import Scenario

MEASUREMENT_COLUMNS = ("t", "range", "range_rate")


class InputError(ValueError):
    """A user-facing input problem; the message says what and where."""


def load_scenario(ref: str) -> Scenario:
    """A preset name or a path to a scenario JSON file (as ``liaison presets NAME`` prints)."""
    if ref in PRESET_NAMES:
        return get_preset(ref)
    path = Path(ref)
    if not path.is_file():
        raise InputError(f"{ref!r} is neither a preset ({', '.join(PRESET_NAMES)}) nor a readable file")
    try:
        payload = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{ref}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    return Scenario.model_validate(payload)


def read_measurements_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``t,range,range_rate`` (s, km, km/s) with a header row.

    Returns times (K,) and z (K, 2). Raises :class:`InputError` naming the line at fault.
    """
    text = Path(path).read_text()
    return parse_measurements_csv(text, str(path))


def parse_measurements_csv(text: str, name: str = "measurements") -> tuple[np.ndarray, np.ndarray]:
    """Parse measurement CSV text; see :func:`read_measurements_csv`."""
    reader = csv.reader(io.StringIO(text))
    header = [h.strip().lower() for h in next(reader, [])]
    missing = [c for c in MEASUREMENT_COLUMNS if c not in header]
    if missing:
        raise InputError(f"{name}: header must contain {', '.join(MEASUREMENT_COLUMNS)}; missing {', '.join(missing)}")
    cols = [header.index(c) for c in MEASUREMENT_COLUMNS]
    rows = []
    for lineno, row in enumerate(reader, start=2):
        if not row or all(not v.strip() for v in row):
            continue
        try:
            values = [float(row[c]) for c in cols]
        except (ValueError, IndexError):
            raise InputError(f"{name}, line {lineno}: expected numbers in columns {', '.join(MEASUREMENT_COLUMNS)}") from None
        if not all(np.isfinite(values)):
            raise InputError(f"{name}, line {lineno}: NaN or infinite value")
        rows.append(values)
    if not rows:
        raise InputError(f"{name}: no measurement rows")
    data = np.array(rows)
    return data[:, 0], data[:, 1:3]


def write_measurements_csv(path: str | Path, t, z) -> None:
    """Write ``t,range,range_rate`` rows (s, km, km/s)."""
    lines = [",".join(MEASUREMENT_COLUMNS)]
    lines += [f"{ti:.17g},{zi[0]:.17g},{zi[1]:.17g}" for ti, zi in zip(t, z)]
    Path(path).write_text("\n".join(lines) + "\n")


def write_json(path: str | Path, obj) -> None:
    Path(path).write_text(json.dumps(obj, allow_nan=False))
