"""estimate(): the stages in order, on one measurement series.

    bank  ->  hand-over  ->  augmented filter (one Gaussian or a Gaussian sum, pass checks)  ->  smoother
        [->  repair, with estimator.repair "wider-fit", when the self-check flags the answer]

Each stage takes the series, the settings and what the stage before it gave, and returns a
frozen outcome; the per-step history is written by whichever stage runs that step. A
hand-over just before a pass (``handover.passes.bank_hands_over``) whose first augmented step
diverges gives that step back to the bank, which runs on from the state it handed over.
"""

from __future__ import annotations

import numpy as np

from liaison import selfcheck
from liaison.estimator import augmented, bank, handover, repair, smoother
from liaison.estimator.results import EstimateResult, History, ProcessNoise, Series, StageResult, frozen
from liaison.estimator.settings import FilterConfig


def estimate(times, z, x0, P0, config: FilterConfig, t0: float = 0.0, on_step=None, should_stop=None) -> EstimateResult:
    """Run the estimator over a measurement series.

    Parameters
    ----------
    times : (K,) s, strictly increasing, after ``t0``
    z : (K, 2) range km, range-rate km/s
    x0 : (12,) initial estimate at ``t0``;  P0 : (12, 12) its covariance
    config : :class:`liaison.estimator.FilterConfig`
    on_step : optional callable(dict) after each step (see docs/engine-api.md)
    should_stop : optional callable() -> bool, polled each step and each smoother iteration; True raises
        :class:`liaison.errors.Cancelled`

    Returns
    -------
    :class:`liaison.estimator.EstimateResult`
    """
    series = _series(times, z, x0, P0, t0)
    history, noise, runs = _start_history(series, config), ProcessNoise(config.sigma_a2), _Runs()
    state, k = bank.BankState.initial(series, config), 1
    while True:
        banked = bank.run(series, config, state, k, history, noise, len(runs.refine_steps), runs.stop_step,
                          runs.last_fit, on_step, should_stop)
        runs.add_bank(banked)
        if banked.request is None:
            return _finish(series, config, history, runs, banked, None, None, should_stop)
        start = handover.start(banked.request, series, history.x[:banked.step + 1], config, runs.last_fit, should_stop)
        runs.add_start(start)
        onboard = augmented.run(series, config, start.handed, banked.step + 1, history, noise, runs.last_fit,
                                banked.before_pass is not None, on_step, should_stop)
        runs.add_onboard(onboard)
        if onboard.reverted_at is None:
            return _finish(series, config, history, runs, banked, start, onboard, should_stop)
        state, k = banked.before_pass, onboard.reverted_at


class _Runs:
    """What the stages' runs reported, in the order they ran (a hand-over before a pass that
    was given back to the bank runs the bank twice)."""

    def __init__(self):
        self.refine_steps, self.grids, self.gated_steps, self.batch_fits = [], [], [], []
        self.resets, self.reverted, self.repairs, self.stop_step, self.last_fit = [], [], 0, None, None

    def add_bank(self, o: bank.Outcome) -> None:
        self.refine_steps += o.refine_steps
        self.grids += o.grids
        self.gated_steps += o.gated_steps
        self.batch_fits += [f.as_tuple() for f in o.fits]
        self.repairs += o.repairs
        self.stop_step, self.last_fit = o.stop_step, o.last_fit

    def add_start(self, s: handover.Start) -> None:
        self.batch_fits += [f.as_tuple() for f in s.fits]
        self.repairs += s.repairs
        self.last_fit = s.last_fit

    def add_onboard(self, o: augmented.Outcome) -> None:
        self.gated_steps += o.gated_steps
        self.batch_fits += [f.as_tuple() for f in o.fits]
        self.resets += o.resets
        self.repairs += o.repairs
        self.last_fit = o.last_fit
        if o.reverted_at is not None:
            self.reverted.append(o.reverted_at)


def _finish(series: Series, config: FilterConfig, history: History, runs: _Runs, banked: bank.Outcome,
            start: handover.Start | None, onboard: augmented.Outcome | None, should_stop=None) -> EstimateResult:
    """The estimate from the stages' outcomes: each stage's own answer, and the pipeline's
    (the smoother's when it runs and passes its test, else the filter's last step)."""
    K = series.K
    reverted = {"lookahead_reverted": len(runs.reverted)} if runs.reverted else {}
    if start is None:
        stages = {"bank": StageResult(history.J[-1], history.sigma_J[-1], K, frozen(reverted))}
        weights = np.exp(banked.state.log_w)
    else:
        k = banked.request.k
        stages = {"bank": StageResult(history.J[k], history.sigma_J[k], k, frozen({**start.diagnostics, **reverted})),
                  "handover": StageResult(history.J[-1], history.sigma_J[-1], K,
                                          frozen({"resets": len(runs.resets)} if config.handover.pass_check else {}))}
        weights = banked.request.w
    J_final, sigma_J_final = history.J[-1].copy(), history.sigma_J[-1].copy()
    smoothed = None
    if config.smoother:
        stages["smoother"], adopted, smoothed = smoother.run(series, history.x, history.J[-1], config.names, config,
                                                               should_stop)
        if adopted:
            J_final, sigma_J_final = stages["smoother"].J.copy(), stages["smoother"].sigma_J.copy()
    result = EstimateResult(
        J_names=config.names, t=history.t, x=history.x, P=history.P, J=history.J, sigma_J=history.sigma_J,
        psi=history.psi, nis=history.nis, innovation=history.innovation, refine_steps=runs.refine_steps,
        gated_steps=runs.gated_steps, batch_fits=runs.batch_fits, resets=runs.resets, last_fit=runs.last_fit,
        repairs=runs.repairs, grids=[(0, config.grid.axes), *runs.grids], final_weights=weights,
        handover_step=None if start is None else banked.request.k, lookahead_reverted=runs.reverted,
        stop_step=runs.stop_step, stages={name: st.as_record() for name, st in stages.items()},
        J_final=J_final, sigma_J_final=sigma_J_final)
    if config.repair != "off":
        _repair(result, series, config, banked, onboard, smoothed, runs.last_fit, should_stop)
    return result


def _repair(result: EstimateResult, series: Series, config: FilterConfig, banked, onboard, smoothed, last_fit,
            should_stop=None) -> None:
    """The repair stage (:mod:`liaison.estimator.repair`): when the self-check does not call
    the answer ok, the wider search; its record goes in ``result.repair`` and, when adopted,
    its fit's J and sigma_J become the answer. A trial the check calls ok is not touched."""
    check = selfcheck.self_check(result, config.check_window)
    if check.ok:
        result.repair = repair.not_tried(config.repair)
        return
    found = repair.run(series, config, banked, onboard, smoothed, last_fit, check.verdict.value, should_stop)
    result.repair = {**found.to_json(), "J_before": [float(v) for v in result.J_final],
                     "sigma_J_before": [float(v) for v in result.sigma_J_final]}
    if found.adopted:
        result.J_final, result.sigma_J_final = found.best.fit.J.copy(), found.best.fit.sigma_J.copy()


def _start_history(series: Series, config: FilterConfig) -> History:
    """The history with step 0 filled in: x0, P0, and J the initial grid's uniform mean and
    spread (the off-grid coefficients at their prior)."""
    grid = config.grid
    history = History(series.K, len(config.names))
    w = np.full(grid.size, 1.0 / grid.size)
    J0 = w @ grid.values
    J0, sJ0 = config.with_priors(J0, np.sqrt(w @ (grid.values - J0) ** 2))
    history.record(0, series.t0, series.x0, series.P0, J0, sJ0, 100.0, None, None)
    return history


def _series(times, z, x0, P0, t0) -> Series:
    """The checked :class:`Series`; a ValueError names the argument at fault."""
    times, z = np.asarray(times, float), np.asarray(z, float)
    if times.ndim != 1 or times.size == 0:
        raise ValueError("times: need a non-empty 1-D series")
    if z.shape != (times.size, 2):
        raise ValueError(f"measurements: expected shape ({times.size}, 2), got {z.shape}")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(z))):
        raise ValueError("measurements: NaN or infinite values")
    if np.any(np.diff(np.concatenate([[t0], times])) <= 0):
        raise ValueError("times: must be strictly increasing and after t0")
    if np.shape(x0) != (12,) or not np.all(np.isfinite(x0)):
        raise ValueError("x0: need 12 finite values [r1, v1, r2, v2]")
    P0 = np.asarray(P0, float)
    if P0.shape != (12, 12) or not np.all(np.isfinite(P0)) or np.any(np.linalg.eigvalsh(0.5 * (P0 + P0.T)) <= 0):
        raise ValueError("P0: need a finite, symmetric positive-definite 12 x 12 matrix")
    return Series(times, z, x0, P0, t0)
