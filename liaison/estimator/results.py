"""What the stages take and give: the measurement series, the per-step history, each
stage's frozen answer, and the estimate that the driver assembles from them.

Shapes: K measurements, nJ estimated coefficients, n = 12 + nJ augmented states.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping

import numpy as np

from liaison.dynamics import process_noise


@dataclass(frozen=True)
class Series:
    """The measurements and the filter's start: every stage's input.

    times : (K,) s, strictly increasing, after ``t0``;  z : (K, 2) range km, range-rate km/s;
    x0 : (12,) initial estimate at ``t0`` s;  P0 : (12, 12) its covariance.
    """

    times: np.ndarray
    z: np.ndarray
    x0: np.ndarray
    P0: np.ndarray
    t0: float

    @property
    def K(self) -> int:
        return int(self.times.size)

    def t_start(self, k: int) -> float:
        """s, the start of step k (1-based): t0 for the first, else measurement k - 1's time."""
        return self.t0 if k == 1 else float(self.times[k - 2])


class ProcessNoise:
    """Q (12, 12) of a step of dt s, computed once per distinct dt: ``noise(dt)``. Uniform
    steps still give a few distinct dt (differences of the measurement times differ in the
    last bits), so every one computed is kept (a handful per trial; bounded at 256)."""

    def __init__(self, sigma_a2: float):
        self.sigma_a2, self._Q = sigma_a2, {}

    def __call__(self, dt: float) -> np.ndarray:
        Q = self._Q.get(dt)
        if Q is None:
            if len(self._Q) >= 256:
                self._Q.clear()
            Q = self._Q[dt] = process_noise(dt, self.sigma_a2)
        return Q


@dataclass(frozen=True)
class BatchFit:
    """One batch fit of (x0, J) to measurements 1..k: its chi-square and whether it passed its
    test (NaN chi-square: the fit's normal equations were singular)."""

    step: int
    chi2: float
    accepted: bool

    def as_tuple(self) -> tuple:
        return (self.step, self.chi2, self.accepted)


@dataclass(frozen=True)
class StageResult:
    """A stage's own answer: J, sigma_J (nJ,) at ``step``, and its tests (``diagnostics``:
    e.g. a fit's chi-square and limit, the resets, the hand-over's batch start)."""

    J: np.ndarray
    sigma_J: np.ndarray
    step: int
    diagnostics: Mapping = field(default_factory=lambda: MappingProxyType({}))

    def as_record(self) -> dict:
        """The stage's entry of :attr:`EstimateResult.stages`."""
        return {"J": self.J.copy(), "sigma_J": self.sigma_J.copy(), "step": self.step, **self.diagnostics}


def frozen(d: dict) -> Mapping:
    """A read-only view of a diagnostics dict."""
    return MappingProxyType(dict(d))


class History:
    """The fused estimate at every step, written by whichever stage runs that step.

    t : (K+1,) s;  x : (K+1, 12);  P : (K+1, 12, 12);  J, sigma_J : (K+1, nJ);  psi : (K+1,)
    percent (NaN after the hand-over);  nis : (K,);  innovation : (K, 2). Step 0 is the start.
    """

    def __init__(self, K: int, nJ: int):
        self.t, self.x, self.P = np.empty(K + 1), np.empty((K + 1, 12)), np.empty((K + 1, 12, 12))
        self.J, self.sigma_J, self.psi = np.empty((K + 1, nJ)), np.empty((K + 1, nJ)), np.empty(K + 1)
        self.nis, self.innovation = np.empty(K), np.empty((K, 2))

    def record(self, k, t, x, P, J, sJ, psi, nis, innovation) -> None:
        """Store the fused estimate of step k (and the innovation of measurement k; not at k = 0)."""
        self.t[k], self.x[k], self.P[k], self.J[k], self.sigma_J[k], self.psi[k] = t, x, P, J, sJ, psi
        if k > 0:
            self.nis[k - 1], self.innovation[k - 1] = nis, innovation


@dataclass
class EstimateResult:
    """Per-step history of the fused estimate (K measurements, nJ coefficients).

    t : (K+1,) s;  x : (K+1, 12);  P : (K+1, 12, 12);  J, sigma_J : (K+1, nJ);
    psi : (K+1,) percent;  nis : (K,);  innovation : (K, 2);
    refine_steps : steps k at which the grid was refined (after measurement k);
    stop_step : step at which the stop rule ended the refinements (None: never);
    handover_step : step after which the augmented filter took over (None: never);
      from then on ``psi`` is NaN and J, sigma_J come from the augmented state;
    stages : stage name ("bank", "handover", "smoother") -> {"J", "sigma_J", "step", ...}: each
      stage's own final answer (the bank's at hand-over, or at the end if it never hands over);
    J_final, sigma_J_final : (nJ,) the pipeline's answer: the smoother's when it runs and
      passes its test, else the filter's last step (the repaired fit's when a repair is adopted);
    gated_steps : steps whose measurement was skipped at a close approach;
    batch_fits : (step, chi-square, accepted) of every batch fit (the batch start, the checks);
    resets : steps at which the pass check re-started the augmented filter from its fit;
    lookahead_reverted : steps at which the augmented filter, handed over before a pass,
      diverged at once and the bank took the step instead;
    last_fit : (x0 (12,) at t0, J (nJ,)) of the last accepted batch fit (None: none);
    repairs : covariance repairs plus non-finite hypotheses or components dropped;
    grids : list of (step, axes) for every grid used, the initial one at step 0;
    repair : with ``estimator.repair`` "wider-fit", the repair's record
      (:meth:`liaison.estimator.repair.Repair.to_json`; ``{"setting", "tried": False}`` when the
      self-check called the answer ok); None with the repair off. When it is adopted,
      J_final and sigma_J_final are the repaired fit's.
    J_names lists every estimated coefficient, the grid's then the off-grid ones; until the
    hand-over an off-grid coefficient's J and sigma_J are its prior mean and sigma.
    """

    J_names: tuple[str, ...]
    t: np.ndarray
    x: np.ndarray
    P: np.ndarray
    J: np.ndarray
    sigma_J: np.ndarray
    psi: np.ndarray
    nis: np.ndarray
    innovation: np.ndarray
    refine_steps: list = field(default_factory=list)
    gated_steps: list = field(default_factory=list)
    batch_fits: list = field(default_factory=list)
    resets: list = field(default_factory=list)
    last_fit: tuple | None = None
    repairs: int = 0
    grids: list = field(default_factory=list)
    final_weights: np.ndarray | None = None
    handover_step: int | None = None
    lookahead_reverted: list = field(default_factory=list)
    stop_step: int | None = None
    stages: dict = field(default_factory=dict)
    J_final: np.ndarray | None = None
    sigma_J_final: np.ndarray | None = None
    repair: dict | None = None
