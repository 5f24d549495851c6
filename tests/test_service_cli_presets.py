"""Issue 26, "also seen": ``liaison presets`` fits its terminal (the description column was
hundreds of characters wide)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from liaison.catalog import PRESET_NAMES, get_preset


def presets(*args, columns: int | None = None) -> str:
    env = {**os.environ}
    if columns is not None:
        env["COLUMNS"] = str(columns)
    return subprocess.run([sys.executable, "-m", "liaison.cli", "presets", *args], capture_output=True, text=True,
                          env=env, check=True, timeout=60).stdout


@pytest.mark.parametrize("columns", [100, 160])
def test_presets_table_fits_the_terminal(columns):
    out = presets(columns=columns)
    assert max(len(line) for line in out.splitlines()) <= columns, out
    for name in PRESET_NAMES:
        row = next(line for line in out.splitlines() if line.startswith(name + " "))
        words = get_preset(name).description.split()[:2]
        assert " ".join(words) in row  # each description starts as written, clipped with an ellipsis if long
    listed = {r["name"]: r["description"] for r in json.loads(presets("--json"))}
    assert listed == {n: get_preset(n).description for n in PRESET_NAMES}  # the whole text is still there
