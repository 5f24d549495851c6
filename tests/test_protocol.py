"""The evaluation protocol held to known cases: Wilson intervals against scipy, the
efficiency on a linear problem with a closed-form bound, the NEES test's calibrated
false-alarm rate and power, and the verdicts on constructed trials."""

import numpy as np
import pytest
from scipy.stats import binomtest, chi2

from conftest import small_scenario
from liaison import protocol
from liaison.calibration import false_alarm_and_power, known_j_scenario, scaled_chi2_quantile, window_statistics
from liaison.crlb import bound_from_fisher
from liaison.montecarlo import TrialResult, run_trial
from liaison.catalog import get_preset
from liaison.scenario import ConvergenceSpec


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (97, 100), (100, 100), (250, 300), (1, 1)])
def test_wilson_interval_matches_scipy(k, n):
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = protocol.wilson_interval(k, n)
    assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12)


def test_efficiency_of_an_efficient_estimator_on_a_linear_problem_is_one():
    """y = H theta + v with a prior on part of theta: the MAP estimator is efficient, its
    covariance is F^-1 in closed form, so sqrt(mean z^2) -> 1 for every parameter."""
    rng = np.random.default_rng(3)
    n_par, n_obs, n_trials = 4, 30, 4000
    H = rng.standard_normal((n_obs, n_par))
    R = np.diag(rng.uniform(0.5, 2.0, n_obs))
    prior = np.diag([1 / 0.3**2, 1 / 0.5**2, 0.0, 0.0])  # no prior on the last two ("J")
    F = H.T @ np.linalg.inv(R) @ H + prior
    cov, _ = bound_from_fisher(F)
    np.testing.assert_allclose(cov, np.linalg.inv(F), rtol=1e-10)
    theta = rng.standard_normal(n_par)
    sigma = np.sqrt(np.diag(cov))
    z = np.empty((n_trials, 2))
    for i in range(n_trials):
        theta0 = theta + rng.standard_normal(n_par) * np.sqrt(np.r_[0.3**2, 0.5**2, 0.0, 0.0])
        y = H @ theta + rng.standard_normal(n_obs) * np.sqrt(np.diag(R))
        est = np.linalg.solve(F, H.T @ np.linalg.solve(R, y) + prior @ theta0)
        z[i] = protocol.crlb_z(est[2:], theta[2:], sigma[2:])
    eff = protocol.efficiency(["J2", "J3"], z, np.ones(n_trials, bool))
    for name in ("J2", "J3"):
        assert eff[name]["all"] == pytest.approx(1.0, abs=0.04)  # sampling spread 1/sqrt(2 n) = 0.011
        assert eff[name]["catastrophic"] == 0
    # and an estimator 2x worse than the bound reads 2
    assert protocol.efficiency(["J2"], 2 * z[:, :1], np.ones(n_trials, bool))["J2"]["all"] == pytest.approx(2.0, abs=0.08)


def test_catastrophic_trials_are_counted_and_left_out_of_the_rest():
    z = np.array([[0.5], [-1.0], [30.0], [np.nan], [1.5]])
    eff = protocol.efficiency(["J2"], z, np.array([True, True, False, False, True]))["J2"]
    assert eff["catastrophic"] == 2  # |z| > 10 and a missing bound
    assert eff["without_catastrophic"] == pytest.approx(np.sqrt((0.25 + 1 + 2.25) / 3))
    assert eff["all"] == pytest.approx(np.sqrt((0.25 + 1 + 900 + 2.25) / 4))  # NaN has no z to average


def test_paper_3sigma_and_rule_verdicts_name_their_cause():
    err = np.zeros((10, 12))
    P = np.ones((10, 12))
    assert protocol.paper_3sigma_verdict(err, P).passed
    err[4, 7] = 3.5
    v = protocol.paper_3sigma_verdict(err, P)
    assert not v.passed and "state 7" in v.reason and "1 of 10" in v.reason
    spec = ConvergenceSpec()
    ok = protocol.rule_verdict(np.array([0.0318]), np.array([0.0318]), np.array([1e-5]), ["J2"], np.zeros((10, 12)), P, spec)
    bad = protocol.rule_verdict(np.array([0.0330]), np.array([0.0318]), np.array([1e-5]), ["J2"], np.zeros((10, 12)), P, spec)
    assert ok.passed and not bad.passed and "J2 off by" in bad.reason


def test_crlb5_verdict():
    assert protocol.crlb5_verdict([1.0 + 4e-6], [1.0], [1e-6], ["J2"]).passed
    v = protocol.crlb5_verdict([1.0 + 6e-6, 2.0], [1.0, 2.0], [1e-6, np.nan], ["J2", "J3"])
    assert not v.passed and "J2 off by 6" in v.reason and "J3: no finite" in v.reason


def test_a_trial_carries_every_criterion_and_its_bound_round_trips():
    s = small_scenario(steps=20, count=20)
    tr = run_trial(s, 0, seed=3)
    assert set(tr.criteria) == set(protocol.CRITERIA)
    assert tr.converged == (tr.criteria["nees"].passed and tr.criteria["crlb5"].passed)
    assert tr.crlb_sigma_J.shape == (1,) and 0 < tr.crlb_sigma_J[0] < 1e-3
    back = TrialResult.from_arrays(tr.to_arrays())
    assert back.criteria == tr.criteria and np.array_equal(back.crlb_sigma_J, tr.crlb_sigma_J)
    summary = tr.summary()
    assert len(summary["nees"]) == s.steps + 1 and set(summary["criteria"]["crlb5"]) == {"pass", "reason"}


CALIBRATION_TRIALS = 300


@pytest.mark.slow
def test_nees_test_false_alarm_rate_and_power_on_a_consistent_filter():
    """The known-J UKF in the near-linear regime is consistent (mean statistic 1), so the
    test's false alarms must stay at the calibrated <= 0.1 % (the moment-matched 99.9 %
    point lies below the threshold), and its power against a covariance 1.5x too small is
    the low figure docs/method.md states (a single trial's window holds about one
    independent NEES sample)."""
    T = window_statistics(known_j_scenario(get_preset("vesta-j2")), CALIBRATION_TRIALS, seed=77)
    assert T.mean() == pytest.approx(1.0, abs=0.08)  # sd of the mean about 0.023
    assert scaled_chi2_quantile(T, 0.999) < protocol.NEES_WINDOW_THRESHOLD
    fa, power = false_alarm_and_power(T, protocol.NEES_WINDOW_THRESHOLD)
    assert fa <= 2 / CALIBRATION_TRIALS
    assert 0.0 <= power <= 0.10
    # the naive chi-square test on 12 W degrees of freedom would flag far more trials
    W = 20
    naive = chi2.ppf(0.975, 12 * W) / (12 * W)
    assert np.mean(T > naive) > 0.15
    # and the test does catch a grossly overconfident filter (covariance 4x too small)
    assert false_alarm_and_power(T, protocol.NEES_WINDOW_THRESHOLD, shrink=4.0)[1] > 0.5


def test_nis_verdict_is_the_chi_square_test_of_the_window_sum():
    rng = np.random.default_rng(11)
    W = 40
    limit = chi2.isf(protocol.NIS_FALSE_ALARM, 2 * W)
    assert protocol.nis_verdict(np.full(W, limit / W)).passed  # exactly at the limit
    bad = protocol.nis_verdict(np.full(W, limit / W * 1.001))
    assert not bad.passed and "innovations larger than predicted" in bad.reason
    assert protocol.nis_verdict(np.r_[np.full(W, 1.0), np.nan]).passed  # steps without an update are left out
    assert not protocol.nis_verdict(np.full(3, np.nan)).passed
    # its false-alarm rate on white chi-square(2) innovations, and its power against an innovation covariance
    # 2x too small (0.93 at W = 40)
    draws = rng.chisquare(2, size=(20000, W))
    fa = np.mean([not protocol.nis_verdict(d).passed for d in draws])
    assert fa < 3 * protocol.NIS_FALSE_ALARM
    power = np.mean([not protocol.nis_verdict(2.0 * d).passed for d in draws[:2000]])
    assert power > 0.85


def test_criteria_summary_of_trials_stored_before_a_criterion():
    old = {name: protocol.Verdict(True) for name in protocol.CRITERIA if name != "nis"}
    new = {**old, "nis": protocol.Verdict(False, "x")}
    summary = protocol.criteria_summary([old, new, new], [0, 1, 2])
    assert summary["nis"]["judged"] == 2 and summary["nis"]["rate"] == 0.0 and summary["nis"]["outliers"] == [1, 2]
    assert summary["converged"]["rate"] == 1.0 and "judged" not in summary["converged"]
    assert "nis" not in protocol.criteria_summary([old], [0])
