"""Inter-satellite range and range-rate (paper, "Measurement Model")."""

from __future__ import annotations

import numpy as np

from liaison import _mmae_kernels


def range_rangerate(x) -> np.ndarray:
    """rho = |r1 - r2| and rhodot = (r1 - r2).(v1 - v2) / rho.

    Parameters
    ----------
    x : (..., 12) two-spacecraft state [r1, v1, r2, v2], km and km/s

    Returns
    -------
    (..., 2): range in km, range-rate in km/s.
    """
    x = np.asarray(x, float)
    dr = x[..., 0:3] - x[..., 6:9]
    dv = x[..., 3:6] - x[..., 9:12]
    rho = np.sqrt(np.sum(dr * dr, axis=-1))
    rhodot = np.sum(dr * dv, axis=-1) / rho
    return np.stack([rho, rhodot], axis=-1)


def measurement_noise(sigma_rho2: float, sigma_rhodot2: float) -> np.ndarray:
    """R = diag(sigma_rho^2, sigma_rhodot^2), in km^2 and km^2/s^2. Shape (2, 2)."""
    return np.diag([sigma_rho2, sigma_rhodot2])

def close_approach(x, P, w, gate: float) -> bool:
    """True when the predicted range is within ``gate`` relative-position sigmas of zero.

    Near a close approach the range is far from linear over the uncertainty (its
    gradient, the line of sight, is itself uncertain), and an unscented update with
    alpha = 0.01 (sigma points at +-0.035 sigma) collapses P while the error stays: a
    trial measured here went from NEES 29 to 10845 in one such step (range 1.2 km,
    relative sigma 4.6 km). The step is skipped when the prior-weighted majority of the
    hypotheses has rho_hat < gate * sqrt(trace(P_rel)) (the trace bounds the largest
    eigenvalue, so the test is conservative and needs no eigen-decomposition).

    x : (N, 12) predicted states;  P : (N, 12, 12);  w : (N,) prior weights;  gate : sigmas
    """
    if _mmae_kernels.AVAILABLE:  # the same operations in one loop (liaison._mmae_kernels)
        rho, sigma = _mmae_kernels.relative_range_and_sigma(np.ascontiguousarray(x, dtype=float),
                                                            np.ascontiguousarray(P, dtype=float))
    else:
        rho, sigma = relative_range_and_sigma(x, P)
    return bool(w @ (rho < gate * sigma) > 0.5)


def relative_range_and_sigma(x, P):
    """The NumPy reference of :func:`liaison._mmae_kernels.relative_range_and_sigma`: x (N, 12),
    P (N, 12, 12) -> the predicted range (N,) km and sqrt(trace(P_rel)) (N,) km."""
    P_rel = P[:, 0:3, 0:3] + P[:, 6:9, 6:9] - P[:, 0:3, 6:9] - P[:, 6:9, 0:3]
    rho = np.linalg.norm(x[:, 0:3] - x[:, 6:9], axis=1)
    return rho, np.sqrt(np.clip(np.trace(P_rel, axis1=1, axis2=2), 0.0, None))
