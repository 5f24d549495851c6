"""Inter-satellite range and range-rate (paper, "Measurement Model")."""

from __future__ import annotations

import numpy as np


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
