"""Calibrate the protocol's per-trial NEES threshold (docs/method.md, "The evaluation protocol").

Usage: python scripts/calibrate_nees.py [--trials 2000] [--seed 20261214]
Prints, per preset geometry, the mean and lag-1 autocorrelation of the statistic, its
empirical and moment-matched 99.9 % points, and the false-alarm rate and power of
liaison.protocol.NEES_WINDOW_THRESHOLD.
"""

import argparse

import numpy as np

from liaison import protocol
from liaison.calibration import false_alarm_and_power, known_j_scenario, scaled_chi2_quantile, window_statistics
from liaison.catalog import PAPER_PRESET_NAMES, get_preset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=20261214)
    args = ap.parse_args()
    thr = protocol.NEES_WINDOW_THRESHOLD
    print(f"threshold in code: {thr}; {args.trials} trials per geometry, seed {args.seed}")
    print("| geometry | mean | sd | empirical 99.9 % | fitted 99.9 % | false alarms | power vs P 1.5x too small |")
    print("|---|---|---|---|---|---|---|")
    for name in PAPER_PRESET_NAMES:  # not vesta-mismatch: a known-J filter there is misspecified
        T = window_statistics(known_j_scenario(get_preset(name)), args.trials, args.seed)
        fa, power = false_alarm_and_power(T, thr)
        print(f"| {name} | {T.mean():.3f} | {T.std(ddof=1):.3f} | {np.quantile(T, 0.999):.3f} | "
              f"{scaled_chi2_quantile(T, 0.999):.3f} | {fa:.2%} ({int(round(fa * T.size))}/{T.size}) | {power:.1%} |")


if __name__ == "__main__":
    main()
