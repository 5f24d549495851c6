"""Monte Carlo calibration of the protocol's per-trial NEES test.

The ``nees`` criterion of :mod:`liaison.protocol` compares a trial's steady-window mean
of NEES / 12 with a fixed threshold. Its distribution under a consistent filter is not
chi-square(12 W) / (12 W): successive NEES values are strongly correlated (lag-1 about
0.99), so the window mean behaves like a chi-square with far fewer degrees of freedom.
The threshold is therefore calibrated on a filter known to be consistent: a known-J UKF
(one hypothesis at the true coefficients) in the near-linear regime (P0 scaled down by
``P0_SCALE``, so the prior uncertainty is metres, not hundreds of metres), on the paper's
geometries. ``scripts/calibrate_nees.py`` runs it and prints the figures quoted in
docs/method.md; ``tests/test_protocol.py`` re-checks the false-alarm rate and the power.
"""

from __future__ import annotations

import numpy as np
from liaison import distributions, protocol
from liaison.estimator import FilterConfig, estimate
from liaison.montecarlo import fused_nees
from liaison.scenario import Scenario
from liaison.simulate import simulate, trial_rng

P0_SCALE = 1e-4  # near-linear regime: P0 / 1e4 (position sigma 3.5 m, velocity 0.9 mm/s)


def known_j_scenario(scenario: Scenario, p0_scale: float = P0_SCALE) -> Scenario:
    """The scenario with a one-hypothesis grid at the true coefficients and P0 scaled."""
    d = scenario.model_dump()
    truth = scenario.true_coefficients()
    d["mmae"]["grids"] = {n: {"min": truth[n], "max": truth[n], "count": 1, "spacing": "linear"}
                          for n in scenario.estimated}
    d["initial_covariance"]["position_variance"] *= p0_scale
    d["initial_covariance"]["velocity_variance"] *= p0_scale
    return Scenario.model_validate(d)


def window_statistics(scenario: Scenario, n_trials: int, seed: int) -> np.ndarray:
    """(n_trials,) steady-window mean NEES / 12 of ``scenario``'s filter on its own trials."""
    config = FilterConfig.from_scenario(scenario)
    window = protocol.steady_window(scenario.steps, scenario.convergence.window_fraction)
    out = np.empty(n_trials)
    for i in range(n_trials):
        sim = simulate(scenario, trial_rng(seed, i))
        est = estimate(sim.t[1:], sim.z, sim.x0_est, sim.P0, config)
        out[i] = protocol.nees_statistic(fused_nees(est.x, est.P, sim.x_true)[window])
    return out


def scaled_chi2_quantile(samples: np.ndarray, probability: float) -> float:
    """Quantile of a moment-matched g chi2(h) fit (Satterthwaite): g = var / (2 mean),
    h = 2 mean^2 / var. Smoother than an empirical 99.9 % point of a few thousand draws."""
    m, v = float(np.mean(samples)), float(np.var(samples, ddof=1))
    g, h = v / (2.0 * m), 2.0 * m * m / v
    return float(g * distributions.chi2_ppf(probability, h))


def false_alarm_and_power(samples: np.ndarray, threshold: float, shrink: float = 1.5) -> tuple[float, float]:
    """Fraction of consistent-filter trials the test rejects, and the fraction it rejects
    when the covariance is ``shrink`` times too small (every NEES scaled by ``shrink``)."""
    return float(np.mean(samples > threshold)), float(np.mean(shrink * samples > threshold))
