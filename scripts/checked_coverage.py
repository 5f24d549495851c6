#!/usr/bin/env python
"""Does ``sigma_J_checked`` cover what went wrong? (issue 25, item 2, the default's answer).

Re-runs the repair study's stress cells (``scripts/repair_study.py``: P0's sigmas 20 and 40
times wider for the truth's draw and the filter's prior alike, so the model is right) with the
default pipeline (repair off) on the held-out seed 42, and over every trial the self-check
flags counts how many coefficients have |J_final - J_true| within 1, 2 and 3 ``sigma_J_checked``.

    python scripts/checked_coverage.py docs/data/selfcheck_checked_coverage.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import repair_study as RS  # noqa: E402

from liaison.montecarlo import run_trials  # noqa: E402

SEED = 42
CELLS = (("vesta-j2", 20.0), ("vesta-j2", 40.0), ("ceres-j2", 20.0), ("ceres-j2", 40.0))
TRIALS = 60


def main(out: str) -> None:
    table = {"seed": SEED, "trials_per_cell": TRIALS, "cells": {}}
    for preset, k in CELLS:
        trials = run_trials(RS.scenario(preset, {"p0": k}), range(TRIALS), seed=SEED, workers=1)
        flagged = [t for t in trials if t.self_check is not None and not t.self_check.ok]
        z = np.concatenate([np.abs(t.J_final - t.J_true) / t.self_check.sigma_J_checked for t in flagged] or [[]])
        zb = np.concatenate([np.abs(t.J_final - t.J_true) / t.crlb_sigma_J for t in flagged] or [[]])
        table["cells"][f"{preset} P0 x{k:g}"] = {
            "flagged": len(flagged), "coefficients": int(z.size),
            **{f"within_{m}": int((z <= m).sum()) for m in (1, 2, 3)},
            "max_error_over_checked_sigma": float(z.max()) if z.size else None,
            "median_checked_sigma_over_bound": float(np.median(np.concatenate(
                [t.self_check.sigma_J_checked / t.crlb_sigma_J for t in flagged]))) if flagged else None,
            "max_error_over_bound": float(zb.max()) if zb.size else None}
        print(preset, k, table["cells"][f"{preset} P0 x{k:g}"], flush=True)
    Path(out).write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs/data/selfcheck_checked_coverage.json")
