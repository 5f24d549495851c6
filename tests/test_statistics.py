"""Statistical tier: Monte Carlo NEES and NIS inside their chi-square bands (seeded)."""

import re

import numpy as np
import pytest
from scipy.stats import chi2

from conftest import small_scenario
from liaison.metrics import chi2_band
from liaison.montecarlo import run_monte_carlo
from liaison.scenario import Scenario

N_TRIALS = 40


def _known_j2(steps=30, **update) -> Scenario:
    """vesta-j2 with a single hypothesis at the true J2: a plain UKF with the paper's alpha,
    so NEES must be chi2(12)."""
    p = small_scenario(steps=steps, trials=N_TRIALS, **update).model_dump()
    p["ukf"]["alpha"] = 0.01
    j2 = p["body"]["J2"]
    p["mmae"]["grids"]["J2"] = {"min": j2, "max": j2, "count": 1, "spacing": "linear"}
    return Scenario.model_validate(p)


TIGHT_P0 = {"position_variance": 0.12e-4, "velocity_variance": 7.5e-13}  # the paper's P0 / 1e4


@pytest.fixture(scope="module")
def tight_campaign():
    """The known-J2 campaign with P0 / 1e4 and the preset's 2 RKN8 substeps (read-only: two
    tests judge the same 40 trials, which it runs once)."""
    s = _known_j2(initial_covariance=TIGHT_P0)
    assert s.propagator_substeps == 2
    return run_monte_carlo(s, workers=1)


def test_single_filter_nees_and_nis_in_band(tight_campaign):
    """Near-linear regime (P0 / 1e4): the averaged NEES and NIS sit in their 95 % bands."""
    mc = tight_campaign
    nees = np.array([t.nees for t in mc.trials])  # (N, K+1)
    nis = np.array([t.nis for t in mc.trials])  # (N, K)
    lo, hi = chi2_band(12, N_TRIALS)
    mean_nees = nees[:, 1:].mean(axis=0)
    inside = np.mean((mean_nees > lo) & (mean_nees < hi))
    assert inside >= 0.85, f"{inside:.0%} of steps have the mean NEES in [{lo:.2f}, {hi:.2f}]: {mean_nees.round(1)}"
    lo2, hi2 = chi2_band(2, N_TRIALS)
    assert np.mean((nis.mean(axis=0) > lo2) & (nis.mean(axis=0) < hi2)) >= 0.85
    lo_t, hi_t = chi2.ppf([0.005, 0.995], nis.size * 2)  # every trial and step: sum ~ chi2(N K 2)
    assert lo_t < nis.sum() < hi_t


def test_single_filter_with_the_papers_p0():
    """The paper's P0 (0.35 km per axis): the NIS stays in band; the NEES median stays in the
    single-trial band while a few trials run mildly overconfident (nonlinearity), measured here."""
    mc = run_monte_carlo(_known_j2(), workers=1)
    nees = np.array([t.nees for t in mc.trials])
    nis = np.array([t.nis for t in mc.trials])
    lo_t, hi_t = chi2.ppf([0.005, 0.995], nis.size * 2)
    assert lo_t < nis.sum() < hi_t
    lo1, hi1 = chi2.ppf([0.025, 0.975], 12)
    median = np.median(nees[:, 1:], axis=0)
    assert np.all((median > lo1) & (median < hi1)), median.round(1)
    assert nees[:, 1:].mean() < 20  # mean over trials and steps, against 12 for a perfect filter


def test_one_rkn8_substep_is_not_enough_for_the_papers_tiny_q(tight_campaign):
    """Why the presets use 2 substeps: with 1, the integration error (3-6e-9 km per step)
    exceeds the process noise (about 2e-9 km per step) and the NEES drifts out of band."""
    p = _known_j2(steps=30).model_dump()
    p["initial_covariance"] = TIGHT_P0
    one = run_monte_carlo(Scenario.model_validate({**p, "propagator_substeps": 1}), workers=1)
    two = tight_campaign  # the same scenario with 2 substeps, run once for the module
    assert Scenario.model_validate({**p, "propagator_substeps": 2}) == _known_j2(initial_covariance=TIGHT_P0)
    final = lambda mc: np.median([t.nees[-1] for t in mc.trials])  # noqa: E731
    lo, hi = chi2.ppf([0.005, 0.995], 12)
    assert lo < final(two) < hi
    assert final(one) > 5 * hi


def test_mmae_bank_nis_and_j2_converges():
    """The bank's fused NIS (mixture moments) is near its 2 dof, slightly conservative."""
    s = small_scenario(steps=60, count=40, trials=20)
    mc = run_monte_carlo(s, workers=1)
    nis = np.array([t.nis for t in mc.trials])
    assert 1.6 < nis.mean() < 2.4
    rel = [abs(t.J_est[-1, 0] / t.J_true[0] - 1) for t in mc.trials]
    assert np.median(rel) < 0.01


def test_assert_finite_names_the_first_non_finite_value():
    """Results must be finite JSON: the check names the path of the first NaN/inf, in a
    series (the vectorised path) or nested; None (JSON null, e.g. Psi after hand-over) passes."""
    from liaison.metrics import assert_finite

    assert_finite({"psi": [1.0, None, 2.0], "n": 3, "series": [0.5] * 1000})
    for obj, where in (({"a": [1.0, float("nan"), float("inf")]}, "results.a[1]"),
                       ({"a": [[1.0], [2.0, float("-inf")]]}, "results.a[1][1]"),
                       ({"b": {"c": float("nan")}}, "results.b.c"),
                       ({"d": [1, 2.0, float("nan")]}, "results.d[2]")):
        with pytest.raises(ValueError, match=re.escape(f"non-finite value at {where}")):
            assert_finite(obj)
