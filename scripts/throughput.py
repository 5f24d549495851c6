#!/usr/bin/env python
"""The throughput to plan a study with: CPU seconds per trial of each paper preset's default
pipeline (docs/studies.md, "Planning a study: the throughput").

Trials run one after another in this process after one warm-up trial (kernels loaded), timed by
``time.process_time``; prints per preset the mean, the median and the median's 95 % bootstrap
interval (2000 resamples), then the same as JSON.

    python scripts/throughput.py
"""

from __future__ import annotations

import json
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from liaison.catalog import get_preset  # noqa: E402
from liaison.montecarlo import run_trial  # noqa: E402

TRIALS = (("ceres-j2", 20), ("vesta-j2", 20), ("vesta-j2j3", 12))
WARM_UP_TRIAL = 999  # a trial index outside the timed ones


def cpu_seconds(preset: str, n: int) -> np.ndarray:
    """(n,) CPU seconds of trials 0..n-1 of ``preset`` (seed 1), after a warm-up trial."""
    scenario = get_preset(preset)
    run_trial(scenario, WARM_UP_TRIAL)
    out = []
    for i in range(n):
        t0 = time.process_time()
        run_trial(scenario, i)
        out.append(time.process_time() - t0)
    return np.array(out)


def main() -> None:
    table = {}
    for preset, n in TRIALS:
        cpu = cpu_seconds(preset, n)
        rng = np.random.default_rng(0)  # one bootstrap stream per preset
        boots = np.median(cpu[rng.integers(0, n, (2000, n))], axis=1)
        table[preset] = {"trials": n, "mean": float(cpu.mean()), "median": float(np.median(cpu)),
                         "median_ci95": [float(x) for x in np.percentile(boots, [2.5, 97.5])],
                         "trials_per_cpu_second": float(1.0 / cpu.mean())}
        print(preset, table[preset], flush=True)
    print(json.dumps(table))


if __name__ == "__main__":
    main()
