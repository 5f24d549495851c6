"""The augmented-state UKF's math: one filter on [x (12), J (nJ)].

Once the MMAE bank has localised the coefficients, the bank is replaced by a single
unscented filter whose state carries J as constant parameters (docs/method.md,
"Hand-over"). It moves J continuously instead of on a grid, carries the state-J
cross-covariance the bank cannot represent, and costs one filter instead of N. When and
how it starts (from the bank's weights, or from a batch fit) is the hand-over stage's,
:mod:`liaison.estimator.handover`; how it runs a pass, :mod:`liaison.estimator.augmented`.
This module is its numerical core: sigma-point propagation (Cartesian or equinoctial
elements, :mod:`liaison.elements`), the iterated and tempered updates, and the moment
transforms between the two coordinates.

Every sigma point carries its own J2, J3, C22, S22 through the propagation
(:func:`field_columns`), in the field that turns with the body (``AugmentedConfig.omega``,
``W0``) from each step's start time ``t``. With a degree-N set (``AugmentedConfig.names``
a :func:`liaison.shfield.degree_names` set, issue 29) each point carries its own Cbar_nm,
Sbar_nm of degrees 2..N instead, propagated by :func:`liaison.shfield.propagate_points` on
the NumPy path.

Units: km, km/s, s; J dimensionless. Shapes: ``L = 12 + nJ``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liaison import _augmented_kernels, elements, ukf
from liaison.dynamics import RKN_A, RKN_B, RKN_BBAR, RKN_C, propagate_components
from liaison.measurements import close_approach, range_rangerate
from liaison.scenario import COEFFICIENTS, TRUTH_COEFFICIENTS


@dataclass(frozen=True)
class AugmentedConfig:
    """What the augmented filter needs. ``names``: estimated coefficients in state order
    (columns 12..; J2, J3, C22, S22 may appear); ``fixed``: the other coefficients' known
    values (a coefficient in neither is 0); ``weights``: the unscented weights for
    L = 12 + nJ; ``omega`` rad/s and ``W0`` rad: the body's rotation
    (:func:`liaison.dynamics.rotation_angle`), which turns C22/S22 when they are nonzero."""

    names: tuple[str, ...]
    fixed: dict
    weights: ukf.Weights
    omega: float = 0.0
    W0: float = 0.0

    @property
    def degree_n(self) -> bool:
        """Whether ``names`` is a degree-N set (:func:`liaison.shfield.is_degree_set`, issue 29):
        then the model is that set's field, propagated by :func:`liaison.shfield.propagate_points`."""
        cached = self.__dict__.get("_degree_n")
        if cached is None:
            from liaison import shfield

            cached = shfield.is_degree_set(self.names)
            object.__setattr__(self, "_degree_n", cached)
        return cached

    def sh_layout(self):
        """For the degree-N model: the basis tables (:func:`liaison.shfield.basis_tables`), and
        for each name of the set its state column and its fixed value (unused: all estimated)."""
        cached = self.__dict__.get("_sh_layout")
        if cached is None:
            from liaison import shfield

            cols = [ukf.L_STATE + c for c in range(len(self.names))]
            cached = (shfield.basis_tables(self.names), cols, [0.0] * len(self.names))
            object.__setattr__(self, "_sh_layout", cached)
        return cached


def augmented_weights(n_coefficients: int, alpha: float, beta: float, kappa: float) -> ukf.Weights:
    """Unscented weights for the augmented dimension 12 + nJ."""
    return ukf.Weights(L=ukf.L_STATE + n_coefficients, alpha=alpha, beta=beta, kappa=kappa)


def coefficient_columns(chi: np.ndarray, config: AugmentedConfig) -> tuple[np.ndarray, np.ndarray]:
    """(J2, J3) of each sigma point: chi (..., 12 + nJ) -> two (...,) arrays."""
    shape = chi.shape[:-1]
    cols = {name: chi[..., ukf.L_STATE + c] for c, name in enumerate(config.names)}
    return tuple(cols.get(n, np.full(shape, config.fixed.get(n, 0.0))) for n in COEFFICIENTS)


def field_columns(chi: np.ndarray, config: AugmentedConfig) -> tuple[np.ndarray, ...]:
    """(J2, J3, C22, S22) of each sigma point: chi (..., 12 + nJ) -> four (...,) arrays."""
    shape = chi.shape[:-1]
    cols = {name: chi[..., ukf.L_STATE + c] for c, name in enumerate(config.names)}
    return tuple(cols.get(n, np.full(shape, config.fixed.get(n, 0.0))) for n in TRUTH_COEFFICIENTS)



def propagate_points(chi: np.ndarray, dt: float, mu: float, radius: float, config: AugmentedConfig,
                     substeps: int, t: float = 0.0) -> np.ndarray:
    """Propagate augmented points, each spacecraft with the point's own coefficients (constant).

    chi : (M, S, 12 + nJ) km, km/s, dimensionless -> the same shape after ``dt`` s;
    t : s, the absolute time of the step's start (the field turns when C22 or S22 is nonzero).
    """
    if config.degree_n:  # the degree-N model (liaison.shfield)
        from liaison import shfield

        tables, cols, fixed = config.sh_layout()
        return shfield.propagate_points(chi, dt, mu, radius, config.names, cols, fixed, tables, substeps, t,
                                        config.omega, config.W0)
    M, S, L = chi.shape
    J2, J3, C22, S22 = field_columns(chi, config)  # (M, S) each

    def both(c):  # one value per propagated 6-state: spacecraft 1's points, then spacecraft 2's
        return np.concatenate([c, c], axis=1).reshape(-1)

    sc = np.concatenate([chi[..., 0:6], chi[..., 6:12]], axis=1).reshape(-1, 6)  # (M*2S, 6)
    flat = np.ascontiguousarray(sc.T)
    r, v = propagate_components(flat[:3], flat[3:], dt, mu, radius, both(J2), both(J3), substeps, C22=both(C22),
                                S22=both(S22), t=t, omega=config.omega, W0=config.W0)
    moved = np.concatenate([r, v]).T.reshape(M, 2 * S, 6)
    out = chi.copy()
    out[..., 0:6], out[..., 6:12] = moved[:, :S], moved[:, S:]
    return out


def statistical_linearisation(x, P, spread: float, h=range_rangerate):
    """Statistical linear regression of ``h`` over N(x, P), cubature points (no centre).

    x : (L,);  P : (L, L);  spread : point offset in sigmas (sqrt(L) for the cubature rule)

    Returns
    -------
    A : (m, L), b : (m,), Omega : (m, m) with h(X) ~ A X + b + e, e ~ N(0, Omega) the
    linearisation error over the distribution (Garcia-Fernandez et al. 2015, IPLF).
    """
    L = x.size
    Lf, _ = ukf.cholesky_guarded(P[None])
    off = spread * Lf[0].T  # rows: the L columns of the factor
    chi = np.concatenate([x + off, x - off])  # (2L, L)
    Z = h(chi)
    zbar = Z.mean(axis=0)
    dX, dZ = chi - x, Z - zbar
    return _regression(x, P, zbar, dX.T @ dZ / (2 * L), dZ.T @ dZ / (2 * L))


def _regression(x, P, zbar, Pxz, Pzz):
    """The linear model z ~ A x + b + e from the moments of a quadrature over N(x, P):
    A = Pxz^T P^-1, b = zbar - A x, Omega = Pzz - A P A^T (symmetrised)."""
    A = np.linalg.solve(P, Pxz).T
    Om = Pzz - A @ P @ A.T
    return A, zbar - A @ x, 0.5 * (Om + Om.T)


_GH_NODES, _GH_WEIGHTS = np.polynomial.hermite_e.hermegauss(3)  # probabilists' Gauss-Hermite, 3 nodes
GH_POINTS = np.stack(np.meshgrid(*([_GH_NODES] * 6), indexing="ij"), -1).reshape(-1, 6)  # (729, 6) unit nodes
GH_WEIGHTS = np.prod(np.stack(np.meshgrid(*([_GH_WEIGHTS / _GH_WEIGHTS.sum()] * 6), indexing="ij"), -1)
                     .reshape(-1, 6), axis=1)  # (729,), summing to 1


def relative_linearisation(x, P):
    """Statistical linear regression of range and range-rate over N(x, P), exact to degree 5.

    The measurement depends on the state only through the relative state y = T x
    (r1 - r2, v1 - v2; 6 dimensions), so the regression on x is the regression on y,
    A = A_y T. Over N(T x, T P T^T) the 3-point Gauss-Hermite product rule (3^6 = 729
    points, all weights positive) integrates polynomials up to degree 5 in each direction
    exactly, where the cubature rule of :func:`statistical_linearisation` stops at 3 and
    sees no curvature along its own axes. Cost: 729 evaluations of h, no propagation.

    x : (L,) with L >= 12 ([r1, v1, r2, v2, ...]);  P : (L, L)

    Returns
    -------
    A : (2, L), b : (2,), Omega : (2, 2), as :func:`statistical_linearisation`
    """
    L = x.size
    T = np.zeros((6, L))
    T[:, 0:6] = np.eye(6)
    T[:, 6:12] = -np.eye(6)
    y, Py = T @ x, T @ P @ T.T
    Lf, _ = ukf.cholesky_guarded(Py[None])
    pts = y + GH_POINTS @ Lf[0].T  # (729, 6) relative states
    Z = range_rangerate(np.concatenate([pts, np.zeros_like(pts)], axis=1))  # spacecraft 2 at the origin
    zbar = GH_WEIGHTS @ Z
    dY, dZ = pts - y, Z - zbar
    Ay, _, Om = _regression(y, Py, zbar, (dY * GH_WEIGHTS[:, None]).T @ dZ, (dZ * GH_WEIGHTS[:, None]).T @ dZ)
    A = Ay @ T
    return A, zbar - A @ x, Om


def iterated_update(x, P, z, Rm, iterations: int, h=range_rangerate, rule: str = "cubature",
                    temper: float = 1.0):
    """Iterated posterior linearisation update (IPLF): re-linearise ``h`` over the current
    posterior iterate, then update the prior (x, P) with that linear model and R + Omega.

    x : (L,) predicted mean;  P : (L, L) predicted covariance;  z : (m,);  Rm : (m, m)
    temper : the linear model's noise (R + Omega) is multiplied by it (1: the measurement
      itself; see :func:`progressive_update`)

    Returns
    -------
    x_post, P_post, innovation (m,) and S (m, m) of the last iteration
    """
    spread = np.sqrt(x.size)
    xj, Pj = x, P
    for _ in range(iterations):
        if rule == "gauss-hermite":
            A, b, Om = relative_linearisation(xj, Pj)
        else:
            A, b, Om = statistical_linearisation(xj, Pj, spread, h)
        Rj = temper * (Rm + Om)
        S = A @ P @ A.T + Rj
        K = np.linalg.solve(S, A @ P).T
        e = z - (A @ x + b)
        IKA = np.eye(x.size) - K @ A
        xj = x + K @ e
        Pj = IKA @ P @ IKA.T + K @ Rj @ K.T
        Pj = 0.5 * (Pj + Pj.T)
    return xj, Pj, e, S


def to_elements(chi: np.ndarray, mu: float) -> np.ndarray:
    """Augmented points (..., 12 + nJ) in Cartesian -> the same with each spacecraft's
    6-state replaced by its equinoctial elements (:mod:`liaison.elements`); J unchanged."""
    out = np.array(chi, float, copy=True)
    both = elements.from_cartesian(np.stack([chi[..., 0:6], chi[..., 6:12]]), mu)  # one call for both spacecraft
    out[..., 0:6], out[..., 6:12] = both[0], both[1]
    return out


def to_cartesian(chi: np.ndarray, mu: float) -> np.ndarray:
    """Inverse of :func:`to_elements`."""
    out = np.array(chi, float, copy=True)
    both = elements.to_cartesian(np.stack([chi[..., 0:6], chi[..., 6:12]]), mu)
    out[..., 0:6], out[..., 6:12] = both[0], both[1]
    return out


LAMBDAS = (elements.ANGLE, 6 + elements.ANGLE)  # mean longitudes of the two spacecraft in an element state


def transformed(a, P, f, weights: ukf.Weights):
    """Mean and covariance of f(X) for X ~ N(a, P) by the unscented transform of ``weights``.

    a : (L,);  P : (L, L);  f : maps (1, S, L) points to (1, S, L') -> (L',), (L', L')
    """
    pred = ukf.predict(a[None], P[None], f, 0.0, weights)
    return pred.x[0], 0.5 * (pred.P[0] + pred.P[0].T)


def cartesian_to_elements_gaussian(a, P, mu: float, weights: ukf.Weights):
    """A Cartesian augmented Gaussian re-expressed in elements (the hand-over's one-time
    change of coordinates), each point's mean longitude kept within pi of the centre's."""
    def f(chi):
        out = to_elements(chi, mu)
        for c in LAMBDAS:
            out[..., c] = elements.unwrap_near(out[..., c], out[:, :1, c])
        return out
    return transformed(a, P, f, weights)


def elements_to_cartesian_gaussian(a, P, mu: float, weights: ukf.Weights):
    """The Cartesian mean and covariance of an element-space augmented Gaussian (what the
    filter reports: its NEES, the gate and the records are Cartesian). Compiled
    (:mod:`liaison._augmented_kernels`) when Numba is there, else
    :func:`elements_to_cartesian_gaussian_numpy`, the reference."""
    if _augmented_kernels.AVAILABLE:
        try:
            x, Pc, _ = _augmented_kernels.elements_to_cartesian_gaussian(
                np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(P, dtype=float), float(mu), weights.spread,
                weights.w, weights.extra)
            return x, Pc
        except np.linalg.LinAlgError:  # a non-finite input (the compiled repair refuses it): the reference's NaNs
            pass
    return elements_to_cartesian_gaussian_numpy(a, P, mu, weights)


def elements_to_cartesian_gaussian_numpy(a, P, mu: float, weights: ukf.Weights):
    """The NumPy reference of :func:`elements_to_cartesian_gaussian`."""
    return transformed(a, P, lambda chi: to_cartesian(chi, mu), weights)


def element_process_noise(a, Q, mu: float) -> np.ndarray:
    """Cartesian process noise Q (12, 12) mapped to the element state at ``a`` (12 + nJ,):
    Jac Q Jac^T with Jac the elements' Jacobian in Cartesian (central differences)."""
    x = to_cartesian(a[None], mu)[0, :12]
    step = np.concatenate([np.full(3, 1e-4), np.full(3, 1e-7)] * 2)  # km, km/s
    D = np.diag(step)
    lo, hi = to_elements(x - D, mu), to_elements(x + D, mu)  # row c: x -+ step along state c
    for ang in LAMBDAS:
        hi[:, ang] = elements.unwrap_near(hi[:, ang], lo[:, ang])
    Jac = ((hi - lo) / (2 * step[:, None])).T
    out = np.zeros((a.size, a.size))
    out[:12, :12] = Jac @ Q @ Jac.T
    return 0.5 * (out + out.T)


def propagate_element_points(chi, dt, mu, radius, config: AugmentedConfig, substeps: int,
                             t: float = 0.0) -> np.ndarray:
    """Propagate element-space augmented points (M, S, 12 + nJ): to Cartesian, the same
    RKN8 flow as :func:`propagate_points`, back to elements, each mean longitude kept
    continuous (within pi of its value plus the mean motion times dt)."""
    moved = to_elements(propagate_points(to_cartesian(chi, mu), dt, mu, radius, config, substeps, t), mu)
    for c in LAMBDAS:
        a = chi[..., c - elements.ANGLE]
        moved[..., c] = elements.unwrap_near(moved[..., c], chi[..., c] + np.sqrt(mu / np.abs(a) ** 3) * dt)
    return moved


def progressive_update(x, P, z, Rm, parts: int, iterations: int, h=range_rangerate, rule: str = "cubature"):
    """The measurement applied as ``parts`` tempered updates, each re-linearised.

    The likelihood is split as p(z | x) = prod_i p(z | x)^(1 / parts): each part is an
    iterated update with the linearised model's noise (R + Omega) times ``parts``, over
    the moments the previous part left (recursive update filter, Zanetti 2012, with the
    statistical linearisation of the IPLF). On a linear model it equals one update; where
    h curves over the prior, later parts linearise over a tighter distribution.

    Returns x_post, P_post, and the innovation (m,) and S (m, m) of the whole measurement
    against the prior (for the NIS).
    """
    A, b, Om = statistical_linearisation(x, P, np.sqrt(x.size), h)
    e0, S0 = z - (A @ x + b), A @ P @ A.T + Rm + Om
    xj, Pj = x, P
    for _ in range(parts):
        xj, Pj, _, _ = iterated_update(xj, Pj, z, Rm, max(iterations, 1), h, rule, temper=float(parts))
    return xj, Pj, e0, S0


def augmented_step(a, P, dt, mu, radius, Q, Rm, z, config: AugmentedConfig, substeps: int,
                   gate: float = 0.0, nis_gate: float = 0.0, iterations: int = 0, rule: str = "cubature",
                   parts: int = 1, coordinates: str = "cartesian", t: float = 0.0):
    """Predict over ``dt`` and update with ``z`` (skipped when the close-approach gate fires).

    Parameters
    ----------
    a : (12 + nJ,) state;  P : (12 + nJ, 12 + nJ);  Q : (12, 12) process noise over dt
    Rm : (2, 2);  z : (2,) km, km/s;  gate : sigmas (0 = never), see
    :func:`liaison.measurements.close_approach`
    parts : >1 applies the measurement as that many tempered updates (:func:`progressive_update`)
    coordinates : "cartesian", or "elements": ``a`` and ``P`` hold each spacecraft's
      equinoctial elements instead of its position and velocity (:mod:`liaison.elements`);
      the prediction runs in elements, the measurement is h(to_cartesian(.)), and the
      gate tests the Cartesian moments
    t : s, the absolute time of the step's start (matters when the model has C22 or S22)

    Returns
    -------
    a_post, P_post, prediction (:class:`liaison.ukf.Prediction`), update
    (:class:`liaison.ukf.Update`), gated (bool), repairs (int)

    The default settings (elements, ``iterations`` >= 1, the cubature rule, one part) of the
    J2/J3/C22/S22 model run as one compiled call (:func:`_compiled_element_step`) when Numba is there;
    :func:`augmented_step_numpy` is the reference.
    """
    if (_augmented_kernels.AVAILABLE and coordinates == "elements" and iterations > 0 and parts == 1
            and rule == "cubature" and not config.degree_n):
        return _compiled_element_step(a, P, dt, mu, radius, Q, Rm, z, config, substeps, gate, nis_gate, iterations, t)
    return augmented_step_numpy(a, P, dt, mu, radius, Q, Rm, z, config, substeps, gate, nis_gate, iterations, rule,
                                parts, coordinates, t)


def _field_layout(config: AugmentedConfig) -> tuple[np.ndarray, np.ndarray]:
    """For J2, J3, C22, S22 (the kernel's order): the state column of each estimated one
    (-1: not estimated), and the fixed value of each other one (0 when unknown). Kept on
    the configuration after the first step (as ``degree_n`` is); the kernels do not write to them."""
    cached = config.__dict__.get("_field_layout")
    if cached is not None and cached[0] == config.fixed:
        return cached[1]
    columns = np.array([ukf.L_STATE + config.names.index(n) if n in config.names else -1
                        for n in TRUTH_COEFFICIENTS], dtype=np.int64)
    fixed = np.array([config.fixed.get(n, 0.0) for n in TRUTH_COEFFICIENTS], dtype=float)
    object.__setattr__(config, "_field_layout", (dict(config.fixed), (columns, fixed)))
    return columns, fixed


def _kernel_args(a, P, dt, mu, radius, Q, Rm, zf, config: AugmentedConfig, substeps, gate, iterations, t) -> tuple:
    """The arguments of the compiled element step (:func:`liaison._augmented_kernels.element_step`,
    and ``element_steps`` of a stack of Gaussians a, P)."""
    columns, fixed = _field_layout(config)
    w = config.weights
    return (np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(P, dtype=float), float(dt), float(mu),
            float(radius), np.ascontiguousarray(Q, dtype=float), np.ascontiguousarray(Rm, dtype=float), zf, columns,
            fixed, w.spread, w.w, w.extra, int(substeps), float(gate), int(iterations), float(t), float(config.omega),
            float(config.W0), RKN_A, RKN_C, RKN_B, RKN_BBAR)


def _compiled_element_step(a, P, dt, mu, radius, Q, Rm, z, config: AugmentedConfig, substeps, gate, nis_gate,
                           iterations, t):
    """:func:`augmented_step` in elements with the iterated cubature update, in one
    compiled call (:func:`liaison._augmented_kernels.element_step`); same returns."""
    zf = np.asarray(z, float)
    try:
        out = _augmented_kernels.element_step(*_kernel_args(a, P, dt, mu, radius, Q, Rm, zf, config, substeps, gate,
                                                            iterations, t))
    except np.linalg.LinAlgError:  # a non-finite point (the compiled solve refuses it): the reference gives the NaNs
        return augmented_step_numpy(a, P, dt, mu, radius, Q, Rm, z, config, substeps, gate, nis_gate, iterations,
                                    "cubature", 1, "elements", t)
    return _element_step_returns(*out, zf, nis_gate)


def compiled_element_steps(a, P, dt, mu, radius, Q, Rm, z, config: AugmentedConfig, substeps, gate, nis_gate,
                           iterations, t):
    """:func:`augmented_step` of each of C Gaussians a (C, 12 + nJ), P (C, 12 + nJ, 12 + nJ)
    with the settings of its compiled path (:func:`_compiled_element_step`), in one compiled
    call (:func:`liaison._augmented_kernels.element_steps`, the same compiled step on each):
    the list of the C returns, or None when the kernel refuses one of them (a non-finite
    point; each then takes :func:`augmented_step`)."""
    zf = np.asarray(z, float)
    try:
        out = _augmented_kernels.element_steps(*_kernel_args(a, P, dt, mu, radius, Q, Rm, zf, config, substeps, gate,
                                                             iterations, t))
    except np.linalg.LinAlgError:
        return None
    return [_element_step_returns(*(o[c] for o in out), zf, nis_gate) for c in range(len(a))]


def _element_step_returns(x_post, P_post, x_pred, P_pred, e, S, gated, repairs, zf, nis_gate):
    """:func:`augmented_step`'s returns from the compiled step's."""
    pred = ukf.Prediction(chi0=x_pred[None], D=np.empty((1, 0, x_pred.size)), x=x_pred[None], P=P_pred[None],
                          repairs=int(repairs))
    post = ukf.Update(x=x_post[None], P=P_post[None], innovation=e[None], S=S[None], z_pred=(zf - e)[None],
                      loglik=np.zeros(1))
    if nis_gate > 0 and not gated:
        gated = bool(e @ np.linalg.solve(S, e) > nis_gate)
    if gated:
        return x_pred, P_pred, pred, post, True, int(repairs)
    return x_post, P_post, pred, post, False, int(repairs)


def augmented_step_numpy(a, P, dt, mu, radius, Q, Rm, z, config: AugmentedConfig, substeps: int,
                         gate: float = 0.0, nis_gate: float = 0.0, iterations: int = 0, rule: str = "cubature",
                         parts: int = 1, coordinates: str = "cartesian", t: float = 0.0):
    """The NumPy reference of :func:`augmented_step` (same arguments and returns), and its
    path for every setting the compiled step does not cover."""
    L = a.size
    if coordinates == "elements":  # Q is Cartesian at the predicted state: mapped there, after the flow
        pred = ukf.predict(a[None], P[None], lambda chi: propagate_element_points(chi, dt, mu, radius, config, substeps, t),
                           np.zeros((L, L)), config.weights)
        Qa = element_process_noise(pred.x[0], Q, mu)
        pred = ukf.Prediction(chi0=pred.chi0, D=pred.D, x=pred.x, P=pred.P + Qa, repairs=pred.repairs)

        def h(chi):
            return range_rangerate(to_cartesian(chi, mu))
    else:
        Qa = np.zeros((L, L))
        Qa[:12, :12] = Q
        pred = ukf.predict(a[None], P[None], lambda chi: propagate_points(chi, dt, mu, radius, config, substeps, t),
                           Qa, config.weights)
        h = range_rangerate
    if iterations > 0:
        if parts > 1:
            x_i, P_i, e_i, S_i = progressive_update(pred.x[0], pred.P[0], np.asarray(z, float), Rm, parts,
                                                    iterations, h=h, rule=rule)
        else:
            x_i, P_i, e_i, S_i = iterated_update(pred.x[0], pred.P[0], np.asarray(z, float), Rm, iterations,
                                                 h=h, rule=rule)
        post = ukf.Update(x=x_i[None], P=P_i[None], innovation=e_i[None], S=S_i[None],
                          z_pred=(np.asarray(z, float) - e_i)[None], loglik=np.zeros(1))
    else:
        post = ukf.update(pred, z, Rm, Qa, config.weights, h=h)
    if gate > 0 and coordinates == "elements":
        xc, Pc = elements_to_cartesian_gaussian(pred.x[0], pred.P[0], mu, config.weights)
        gated = close_approach(xc[None, :12], Pc[None, :12, :12], np.ones(1), gate)
    else:
        gated = gate > 0 and close_approach(pred.x[:, :12], pred.P[:, :12, :12], np.ones(1), gate)
    if nis_gate > 0 and not gated:
        e = post.innovation[0]
        gated = bool(e @ np.linalg.solve(post.S[0], e) > nis_gate)
    if gated:
        return pred.x[0], pred.P[0], pred, post, True, pred.repairs
    return post.x[0], 0.5 * (post.P[0] + post.P[0].T), pred, post, False, pred.repairs
