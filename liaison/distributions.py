"""The chi-square and normal quantiles a trial needs, from ``scipy.special``.

``scipy.stats`` costs about 40 MB of resident memory and a second to import, in every
worker process, for the few quantiles a trial takes (the smoother's and the checks'
chi-square limits, the protocol's NIS band, the self-check's scale). Its distributions
compute them with these ``scipy.special`` functions (SciPy 1.17: ``chi2_gen._isf`` is
``chdtri(df, p)``, ``_ppf`` is ``2 * gammaincinv(df / 2, p)``, ``norm_gen._ppf`` is
``ndtri(q)``) and then scale by 1 and shift by 0, which changes no bit; here the edge cases
(a probability of 0 or 1, a degree count not above 0) are SciPy's too.
``tests/test_distributions.py`` holds each to ``scipy.stats`` to the bit.

Arguments broadcast as NumPy arrays; a 0-d result is a NumPy scalar, as SciPy returns.
``scipy.special`` is imported at the first call (the service imports this module and never
needs it).
"""

from __future__ import annotations

import numpy as np


def _quantile(values, p, valid, at_zero, at_one):
    """``values`` where valid and 0 < p < 1, ``at_zero`` / ``at_one`` where p is 0 / 1, else NaN."""
    p = np.asarray(p, dtype=float)
    inside = valid & (p > 0) & (p < 1)
    with np.errstate(invalid="ignore"):
        out = np.where(inside, values, np.nan)
    out = np.where(valid & (p == 0), at_zero, out)
    out = np.where(valid & (p == 1), at_one, out)
    return out[()] if out.ndim == 0 else out


def chi2_isf(p, df):
    """``scipy.stats.chi2.isf(p, df)``: the x with P(chi2_df > x) = p."""
    from scipy import special

    df = np.asarray(df)
    return _quantile(special.chdtri(df, p), p, df > 0, np.inf, 0.0)


def chi2_ppf(p, df):
    """``scipy.stats.chi2.ppf(p, df)``: the x with P(chi2_df <= x) = p."""
    from scipy import special

    df = np.asarray(df)
    return _quantile(2 * special.gammaincinv(df / 2, p), p, df > 0, 0.0, np.inf)


def norm_ppf(p):
    """``scipy.stats.norm.ppf(p)``: the standard normal quantile."""
    from scipy import special

    return _quantile(special.ndtri(p), p, np.True_, -np.inf, np.inf)
