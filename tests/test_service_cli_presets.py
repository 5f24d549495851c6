"""Issue 26, "also seen": ``liaison presets`` fits its terminal (the description column was
hundreds of characters wide)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest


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
    listed = {r["name"]: r["description"] for r in json.loads(presets("--json"))}
    assert max(map(len, listed.values())) > columns  # some description is longer than the terminal
    for name, description in listed.items():
        row = next(line for line in out.splitlines() if line.startswith(name + " "))
        assert " ".join(description.split()[:2]) in row  # starts as written, clipped with an ellipsis if long
        assert json.loads(presets(name))["description"] == description  # the whole text is still there
