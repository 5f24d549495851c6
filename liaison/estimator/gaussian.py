"""The augmented filter as one Gaussian over [x, J]: its coordinates and one step of it.

A ``handed`` tuple is (a, P, AugmentedConfig, coordinates): the mean (12 + nJ,) and
covariance of the augmented state, the filter's unscented settings, and "elements" (each
spacecraft in equinoctial elements, :mod:`liaison.elements`) or "cartesian". The filter's
math is :mod:`liaison.augmented` (UKF) and :mod:`liaison.ekf` (EKF); this module is what the
stages use of it. Units: km, s.
"""

from __future__ import annotations

import numpy as np

from liaison import augmented, ekf
from liaison.errors import DivergenceError
from liaison.estimator import _small
from liaison.estimator.settings import FilterConfig


def aug_config(config: FilterConfig, rule) -> augmented.AugmentedConfig:
    """The augmented filter's configuration: every estimated coefficient in the state."""
    return augmented.AugmentedConfig(
        names=config.names, fixed=config.fixed,
        weights=augmented.augmented_weights(len(config.names), rule.alpha, rule.beta, rule.kappa),
        omega=config.omega, W0=config.W0)


def finite(a, P) -> bool:
    """Whether every value of the arrays a and P is finite (compiled for float64 arrays when
    Numba is there: the NumPy form costs more in calls than the filter's step in arithmetic)."""
    if (_all_finite is not None and isinstance(a, np.ndarray) and isinstance(P, np.ndarray)
            and a.dtype == np.float64 and P.dtype == np.float64):
        return _all_finite(a.reshape(-1), P.reshape(-1))
    return bool(np.isfinite(a).all() and np.isfinite(P).all())


_all_finite = augmented._augmented_kernels.all_finite if augmented._augmented_kernels.AVAILABLE else None


def in_elements(config: FilterConfig) -> bool:
    """Whether the augmented filter runs in equinoctial elements (the UKF's option; the
    EKF's transition matrix is Cartesian)."""
    return config.filter == "ukf" and config.handover.coordinates == "elements"


def as_handed(a, P, aug, config: FilterConfig):
    """The ``handed`` tuple of a Cartesian augmented Gaussian a (n,), P (n, n): in elements
    when the filter runs in them and every point maps to a bound orbit, else Cartesian."""
    if in_elements(config):
        ae, Pe = augmented.cartesian_to_elements_gaussian(a, P, config.mu, aug.weights)
        if finite(ae, Pe):
            return ae, Pe, aug, "elements"
    return a, P, aug, "cartesian"


def cartesian(handed, config: FilterConfig):
    """The filter's mean and covariance in Cartesian coordinates: (12 + nJ,), (12 + nJ, 12 + nJ).

    Each step asks this of the same Gaussian twice (for the step's record or the mixture's
    moments, then for the next step's split test), so the last few conversions are kept,
    keyed by the identity of the (never modified) arrays a and P: the second ask returns
    the first one's arrays, which the callers do not modify either."""
    a, P, aug, coordinates = handed
    if coordinates == "elements":
        key = (id(a), id(P), augmented._augmented_kernels.AVAILABLE)  # (the reference's own under numpy_reference)
        kept = _CONVERSIONS.get(key)
        if kept is not None and kept[0] is a and kept[1] is P and kept[2] == config.mu and kept[3] is aug.weights:
            return kept[4]
        out = augmented.elements_to_cartesian_gaussian(a, P, config.mu, aug.weights)
        if len(_CONVERSIONS) >= _KEPT_CONVERSIONS:
            _CONVERSIONS.clear()
        _CONVERSIONS[key] = (a, P, config.mu, aug.weights, out)  # a, P held: their ids are not reused meanwhile
        return out
    return a, P


_CONVERSIONS: dict = {}  # (id(a), id(P), compiled) -> (a, P, mu, weights, (a_c, P_c)), for cartesian
_KEPT_CONVERSIONS = 64  # more than a mixture's components by default (24; with more, some are converted again)


def advance(handed, k, t_start, dt, Q, z, config: FilterConfig):
    """One predict + update of the filter from t_start (s) over dt (s), with measurement z (2,).

    In elements, a step whose points leave the bound orbits (a non-finite result) is redone
    in Cartesian from the Cartesian moments of the filter's Gaussian, and the filter stays
    Cartesian for the rest of the pass. Returns the new ``handed`` tuple, the update
    (:class:`liaison.ukf.Update`), gated (bool) and the repairs. Raises
    :class:`DivergenceError` on a non-finite state or predicted measurement."""
    a0, P0, aug, coordinates = handed
    rule, tried = config.handover, config.experimental

    def step(a, P, coordinates):
        args = (a, P, dt, config.mu, config.radius, Q, config.R, z, aug, config.substeps,
                config.close_approach_gate, tried.nis_gate, rule.update_iterations, tried.linearisation)
        if config.filter == "ekf":
            return ekf.augmented_step(*args)
        return augmented.augmented_step(*args, parts=tried.update_parts, coordinates=coordinates, t=t_start)

    a, P, _, post, gated, repairs = step(a0, P0, coordinates)
    if coordinates == "elements" and not finite(a, P):
        a0, P0 = augmented.elements_to_cartesian_gaussian(a0, P0, config.mu, aug.weights)
        coordinates = "cartesian"
        a, P, _, post, gated, repairs = step(a0, P0, coordinates)
    if not finite(a, P):
        raise DivergenceError(f"the augmented filter produced a non-finite state at step {k}")
    if not finite(post.z_pred, post.S):  # a finite state with a non-finite prediction: no NIS, no weight
        raise DivergenceError(f"the augmented filter produced a non-finite predicted measurement at step {k}")
    return (a, P, aug, coordinates), post, gated, repairs


def advance_all(components, k, t_start, dt, Q, z, config: FilterConfig) -> list:
    """:func:`advance` of each of a mixture's components: a list of its returns, or of the
    ``np.linalg.LinAlgError`` or ``FloatingPointError`` (:class:`DivergenceError` too) it
    raised, component by component. When every component is in elements with the compiled
    step's settings, their element steps run as one compiled call
    (:func:`liaison.augmented.compiled_element_steps`, the same step on each); a component
    whose step leaves the bound orbits, or a call the kernel refuses, takes :func:`advance`."""
    rule, tried = config.handover, config.experimental
    aug = components[0][2] if components else None
    batched = (len(components) > 1 and config.filter == "ukf" and augmented._augmented_kernels.AVAILABLE
               and rule.update_iterations > 0 and tried.update_parts == 1 and tried.linearisation == "cubature"
               and not aug.degree_n and all(c[3] == "elements" and c[2] is aug for c in components))
    steps = None
    if batched:
        steps = augmented.compiled_element_steps(
            np.array([c[0] for c in components]), np.array([c[1] for c in components]), dt, config.mu, config.radius,
            Q, config.R, z, aug, config.substeps, config.close_approach_gate, tried.nis_gate, rule.update_iterations,
            t_start)
    out = []
    for i, c in enumerate(components):
        try:
            if steps is None or not finite(steps[i][0], steps[i][1]):  # (advance redoes it in Cartesian)
                out.append(advance(c, k, t_start, dt, Q, z, config))
                continue
            a, P, _, post, gated, repairs = steps[i]
            if not finite(post.z_pred, post.S):
                raise DivergenceError(f"the augmented filter produced a non-finite predicted measurement at step {k}")
            out.append(((a, P, aug, "elements"), post, gated, repairs))
        except (np.linalg.LinAlgError, FloatingPointError) as err:
            out.append(err)
    return out


def squared_distance(d, P) -> float:
    """d^T P^-1 d (inf when P is singular): d (n,), P (n, n)."""
    try:
        return float(d @ _small.solve(P, d))  # np.linalg.solve's bits
    except np.linalg.LinAlgError:
        return float("inf")
