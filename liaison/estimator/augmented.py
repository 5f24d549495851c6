"""The augmented filter's stage: from the hand-over to the end of the series.

One filter on [x (12), J (nJ)] (:mod:`liaison.estimator.gaussian`), which becomes a
Gaussian sum at a pass too curved for one Gaussian (``handover.passes`` "split",
:mod:`liaison.estimator.mixture`) and is tested once per pass against a batch fit
(``handover.pass_check``, :func:`liaison.estimator.checks.pass_check`). :func:`run` steps it
and records each step's estimate: the state and covariance from the filter's Cartesian
moments, J and sigma_J from its own coordinates (the same columns). Units: km, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liaison.errors import Cancelled, DivergenceError
from liaison.estimator import _small, checks, gaussian, mixture
from liaison.estimator.mixture import Mixture
from liaison.estimator.results import History, ProcessNoise, Series
from liaison.estimator.settings import FilterConfig


@dataclass(frozen=True)
class Outcome:
    """What the augmented stage gives: the filter at its last step (``handed``, or a mixture),
    the steps of its pass checks' resets and of its gated measurements, its batch fits, the
    last accepted fit's (x0, J), its repairs, and ``reverted_at``: the step at which a
    hand-over before a pass diverged at once, so the bank takes that step (None: it ran to
    the end)."""

    handed: object
    resets: tuple
    gated_steps: tuple
    fits: tuple
    last_fit: tuple | None
    repairs: int
    reverted_at: int | None = None


@dataclass(frozen=True)
class _Step:
    handed: object
    a: np.ndarray  # the filter's own mean and covariance (J, sigma_J are read from them)
    P: np.ndarray
    a_c: np.ndarray  # its Cartesian moments (the recorded state and covariance)
    P_c: np.ndarray
    nis: float
    innovation: np.ndarray
    gated: bool
    repairs: int
    check: checks.CheckOutcome | None


def run(series: Series, config: FilterConfig, handed, k_first: int, history: History, noise: ProcessNoise,
        last_fit=None, may_revert: bool = False, on_step=None, should_stop=None) -> Outcome:
    """Step the augmented filter from step k_first to the end of the series.

    handed : the filter at step k_first - 1 (from :func:`liaison.estimator.handover.start`);
    may_revert : the bank handed over before a pass, so a divergence at the first step gives
    the step back to the bank instead of raising :class:`DivergenceError`."""
    resets, gated, fits, repairs = [], [], [], 0
    for k in range(k_first, series.K + 1):
        if should_stop is not None and should_stop():
            raise Cancelled(f"stopped before step {k}")
        t_start = series.t_start(k)
        dt = series.times[k - 1] - t_start
        try:
            s = _step(series, config, handed, k, t_start, dt, noise(dt), history, last_fit, should_stop)
        except DivergenceError as err:
            if not (may_revert and k == k_first):
                raise
            return Outcome(handed, tuple(resets), tuple(gated), tuple(fits), last_fit,
                           repairs + getattr(err, "repairs", 0), reverted_at=k)
        handed, repairs = s.handed, repairs + s.repairs
        if s.gated:
            gated.append(k)
        if s.check is not None:
            fits.append(s.check.fit.record)
            last_fit = s.check.fit.fit or last_fit
            if s.check.reset:
                resets.append(k)
        _record(history, k, series, s, on_step)
    return Outcome(handed, tuple(resets), tuple(gated), tuple(fits), last_fit, repairs)


def _step(series: Series, config: FilterConfig, handed, k, t_start, dt, Q, history: History, last_fit,
          should_stop=None) -> _Step:
    """One step of the filter (one Gaussian or a mixture) and, just past a farthest range, its pass check."""
    rule, z = config.handover, series.z[k - 1]
    if rule.split is not None:
        handed = mixture.split_components(Mixture.of(handed), float(z[0]), config)
    check_due = rule.pass_check and checks.past_farthest_range(series.z, k)
    if isinstance(handed, Mixture):
        m = mixture.step(handed, k, t_start, dt, Q, z, config)
        mix, a_c, P_c, check = m.mixture, m.a_c, m.P_c, None
        several = rule.split.weights == "innovation-fit" and len(mix.components) > 1
        if check_due and not several:
            check = checks.pass_check(series, k, mix, a_c, P_c, mix.components[0][2], history.x[:k], config, last_fit,
                                      should_stop)
            mix, a_c, P_c = check.handed, check.a_c, check.P_c
        if isinstance(mix, Mixture) and len(mix.components) == 1:
            mix = mix.components[0]
        return _Step(mix, a_c, P_c, a_c, P_c, m.nis, m.innovation, m.gated, m.repairs, check)
    handed, post, gated, repairs = gaussian.advance(handed, k, t_start, dt, Q, z, config)
    a_c, P_c = gaussian.cartesian(handed, config)
    check = None
    if check_due:
        check = checks.pass_check(series, k, handed, a_c, P_c, handed[2], history.x[:k], config, last_fit,
                                  should_stop)
        handed, a_c, P_c = check.handed, check.a_c, check.P_c
    e, S = post.innovation[0], post.S[0]
    return _Step(handed, handed[0], handed[1], a_c, P_c, float(e @ _small.solve(S, e)), e, gated, repairs, check)


def _record(history: History, k, series: Series, s: _Step, on_step) -> None:
    """Record step k and report it to ``on_step``: J and sigma_J from (a, P), in the filter's own
    coordinates (the same columns as the Cartesian ones), the state and covariance from (a_c, P_c)."""
    t = series.times[k - 1]
    J, sJ = s.a[12:], np.sqrt(np.clip(np.diag(s.P)[12:], 0.0, None))
    history.record(k, t, s.a_c[:12], s.P_c[:12, :12], J, sJ, np.nan, s.nis, s.innovation)
    if on_step is not None:
        on_step({"step": k, "steps": series.K, "t": float(t), "psi": None, "J": J.tolist(),
                 "sigma_J": sJ.tolist(), "refined": False, "stage": "handover"})
