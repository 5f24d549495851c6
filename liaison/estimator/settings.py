"""What the estimator needs from a scenario, in the engine's own terms.

:class:`FilterConfig` is read once from a validated :class:`liaison.scenario.Scenario`
(:meth:`FilterConfig.from_scenario`) and handed to every stage; no stage reads the
scenario itself. Units: km, s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from liaison import mmae, ukf
from liaison.measurements import measurement_noise
from liaison.scenario import COEFFICIENTS, TRUTH_COEFFICIENTS, ExperimentalSpec, Scenario


@dataclass(frozen=True)
class FilterConfig:
    """What the estimator needs from a scenario (all SI-like units: km, s).

    mu : km^3/s^2;  radius : km;  fixed : non-estimated coefficients held at known values;
    grid : initial :class:`liaison.mmae.Grid`;  weights : UKF weights;
    sigma_a2 : process-noise spectral density, km^2/s^3;  R : (2, 2) measurement noise;
    psi_threshold : percent;  refinement : "paper" or "robust";  substeps : RKN8 steps per dt;
    close_approach_gate : sigmas, 0 disables (see :func:`close_approach`);
    filter : "ukf" or "ekf" (:mod:`liaison.ekf`), for the bank and the augmented stage;
    update_iterations : re-linearisations of each hypothesis' measurement update over its
      own posterior (:func:`liaison.ukf.iterated_bank_update`; 0 = the filter's own update)
    off_grid : estimated coefficients not on the grid (after the grid's in the state order);
    prior_mean, prior_sigma : their priors (the bank's model holds them at the mean, the
      augmented filter starts from both; docs/method.md, "Estimating C22 and S22")
    omega : rad/s, W0 : rad, the body's rotation: it turns the model's C22/S22 when nonzero
    repair : "off" or "wider-fit", what a flagged trial does (:mod:`liaison.estimator.repair`);
    check_window : the self-check's steady-window fraction (the scenario's convergence window)
    sh : None, or the degree-N set's :class:`liaison.shfield.SHModel` (``estimator.estimate_degree``,
      issue 29): the bank runs its (J2, J3) grid with the zonal model, ``off_grid`` are the set's
      other names with their power-law priors, and ``names`` is the whole set in canonical order
      (the grid's J_n as Cbar_n0; docs/method.md, "A degree-N estimated set")
    """

    mu: float
    radius: float
    fixed: dict
    grid: mmae.Grid
    weights: ukf.Weights
    sigma_a2: float
    R: np.ndarray
    psi_threshold: float
    refinement: str
    substeps: int = 1
    close_approach_gate: float = 0.0
    handover: object = None  # None, or a liaison.scenario.HandoverSpec
    stop_rule: object = None  # None, or a liaison.scenario.StopRuleSpec (experimental.stop_rule)
    smoother: bool = False
    smoother_alpha: float = 0.0
    filter: str = "ukf"
    update_iterations: int = 0
    off_grid: tuple[str, ...] = ()
    prior_mean: tuple[float, ...] = ()
    prior_sigma: tuple[float, ...] = ()
    omega: float = 0.0
    W0: float = 0.0
    experimental: ExperimentalSpec = field(default_factory=ExperimentalSpec)
    repair: str = "off"  # estimator.repair: "off" or "wider-fit" (liaison.estimator.repair)
    check_window: float = 0.2  # the self-check's steady window (convergence.window_fraction), for the repair
    sh: object = None

    @classmethod
    def from_scenario(cls, s: Scenario) -> "FilterConfig":
        sh = s.estimated_set_model()
        if sh is not None:
            off = dict(off_grid=sh.off_grid, prior_mean=(0.0,) * len(sh.off_grid),
                       prior_sigma=tuple(float(v) for v in sh.prior_sigma))
        else:
            off = dict(off_grid=tuple(s.estimated_off_grid),
                       prior_mean=tuple(s.prior_of(n)[0] for n in s.estimated_off_grid),
                       prior_sigma=tuple(s.prior_of(n)[1] for n in s.estimated_off_grid))
        return cls(
            mu=s.body.mu, radius=s.body.radius, fixed=s.filter_fixed_coefficients(),
            grid=mmae.grid_from_specs(s.mmae.grids),
            weights=ukf.Weights(L=ukf.L_STATE, alpha=s.ukf.alpha, beta=s.ukf.beta, kappa=s.ukf.kappa),
            sigma_a2=s.process_noise.spectral_density,
            R=measurement_noise(s.measurement_noise.range_variance, s.measurement_noise.range_rate_variance),
            psi_threshold=s.mmae.psi_threshold, refinement=s.mmae.refinement, substeps=s.propagator_substeps,
            close_approach_gate=s.ukf.close_approach_gate,
            handover=None if s.estimator.handover == "none" else s.estimator.handover,
            stop_rule=None if s.experimental.stop_rule == "none" else s.experimental.stop_rule, experimental=s.experimental,
            smoother=s.estimator.smoother, smoother_alpha=s.estimator.smoother_test_alpha, filter=s.estimator.filter, update_iterations=s.ukf.update_iterations,
            omega=s.body.omega, W0=s.body.W0, sh=sh, **off,
            repair=s.estimator.repair, check_window=s.convergence.window_fraction,
        )

    @property
    def names(self) -> tuple[str, ...]:
        """Every estimated coefficient in state order: the grid's, then the off-grid ones (a
        degree-N set: the set, canonical order)."""
        if self.sh is not None:
            return self.sh.names
        return self.grid.names + self.off_grid

    def dynamics_coefficients(self, J: np.ndarray):
        """(N, nJ) estimated values -> (J2, J3) arrays (N,) for the dynamics model."""
        cols = {name: np.ascontiguousarray(J[:, c]) for c, name in enumerate(self.grid.names)}  # as the kernels take them
        n = J.shape[0]
        return tuple(cols.get(name, np.full(n, self.fixed.get(name, 0.0))) for name in COEFFICIENTS)

    def field_coefficients(self, J: np.ndarray):
        """(N, nG) grid values -> the bank's model (J2, J3, C22, S22), four (N,) arrays: the
        grid's columns, the off-grid coefficients at their prior mean, the fixed ones, else 0
        (a degree-N set's off-grid terms are normalised, at prior mean 0: the bank's model is zonal)."""
        values = {**self.fixed, **({} if self.sh is not None else dict(zip(self.off_grid, self.prior_mean)))}
        cols = {name: np.ascontiguousarray(J[:, c]) for c, name in enumerate(self.grid.names)}  # as the kernels take them
        n = J.shape[0]
        return tuple(cols.get(name, np.full(n, values.get(name, 0.0))) for name in TRUTH_COEFFICIENTS)

    def with_priors(self, J: np.ndarray, sigma_J: np.ndarray):
        """The bank's fused (nG,) J and sigma_J, extended by the off-grid priors: (nJ,) each (a
        degree-N set: in its order, the grid's J_n as Cbar_n0, :meth:`liaison.shfield.SHModel.state_vector`)."""
        if self.sh is not None:
            return self.sh.state_vector(J, sigma_J)
        return (np.concatenate([J, self.prior_mean]), np.concatenate([sigma_J, self.prior_sigma]))
