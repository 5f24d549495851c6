"""liaison.distributions against scipy.stats, to the bit, over the probabilities and degrees
of freedom a trial uses and the edge cases."""

import numpy as np
from scipy import stats

from liaison import distributions

P = np.concatenate([[0.0, 1.0, -0.1, 1.5, np.nan, 1e-300, 1 - 1e-16], np.geomspace(1e-12, 0.5, 60),
                    1 - np.geomspace(1e-12, 0.5, 60), np.linspace(0.01, 0.99, 99)])
DOF = [1, 2, 3, 12, 13, 14, 24, 200, 412, 2 * 200 - 14, 4000, 0, -1, 2.5]


def _same(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True) and np.shape(a) == np.shape(b)


def test_chi2_quantiles_are_scipys_to_the_bit():
    for dof in DOF:
        assert _same(distributions.chi2_isf(P, dof), stats.chi2.isf(P, dof)), dof
        assert _same(distributions.chi2_ppf(P, dof), stats.chi2.ppf(P, dof)), dof
    for p, dof in [(0.01, 12), (0.001, 400), (1e-6, 2), (0.5, 13)]:  # scalars, as the smoother asks
        assert distributions.chi2_isf(p, dof) == stats.chi2.isf(p, dof)
        assert type(distributions.chi2_isf(p, dof)) is type(stats.chi2.isf(p, dof))
    assert _same(distributions.chi2_ppf([0.025, 0.975], 100 * 2), stats.chi2.ppf([0.025, 0.975], 100 * 2))


def test_normal_quantile_is_scipys_to_the_bit():
    assert _same(distributions.norm_ppf(P), stats.norm.ppf(P))
    assert distributions.norm_ppf(0.975) == stats.norm.ppf(0.975)


def test_a_trial_does_not_import_scipy_stats():
    """A worker process that runs a trial does not pay for scipy.stats (about 40 MB)."""
    import subprocess
    import sys
    code = ("import sys; from liaison.catalog import get_preset; from liaison.montecarlo import run_trial; "
            "run_trial(get_preset('vesta-j2'), 0, 1); print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
