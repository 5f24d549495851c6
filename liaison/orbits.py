"""Classical orbital elements to Cartesian state (two-body, inertial body frame)."""

from __future__ import annotations

import numpy as np


def orbital_period(mu: float, a: float) -> float:
    """Keplerian period in s for semi-major axis ``a`` (km) and ``mu`` (km^3/s^2)."""
    return 2.0 * np.pi * np.sqrt(a**3 / mu)


def elements_to_cartesian(mu, a, e, i_deg, raan_deg, argp_deg, nu_deg) -> np.ndarray:
    """Classical elements to the state ``[r, v]``.

    Parameters broadcast against each other (Vallado, Algorithm 10, "COE2RV").

    Parameters
    ----------
    mu : km^3/s^2
    a : (...) km, semi-major axis
    e : (...) eccentricity, 0 <= e < 1
    i_deg, raan_deg, argp_deg, nu_deg : (...) deg, inclination, right ascension of the
        ascending node, argument of periapsis, true anomaly

    Returns
    -------
    (..., 6) array: position in km, velocity in km/s.
    """
    a, e = np.asarray(a, float), np.asarray(e, float)
    i, raan, argp, nu = (np.radians(np.asarray(v, float)) for v in (i_deg, raan_deg, argp_deg, nu_deg))
    p = a * (1.0 - e**2)
    r_pf = p / (1.0 + e * np.cos(nu))
    pos_pf = np.stack([r_pf * np.cos(nu), r_pf * np.sin(nu), np.zeros_like(r_pf)], axis=-1)
    vel_pf = np.sqrt(mu / p)[..., None] * np.stack([-np.sin(nu), e + np.cos(nu), np.zeros_like(nu)], axis=-1)
    rot = _perifocal_to_inertial(i, raan, argp)
    pos = np.einsum("...ij,...j->...i", rot, pos_pf)
    vel = np.einsum("...ij,...j->...i", rot, vel_pf)
    return np.concatenate([pos, vel], axis=-1)


def _perifocal_to_inertial(i, raan, argp) -> np.ndarray:
    """Rotation matrix R3(-raan) R1(-i) R3(-argp), shape (..., 3, 3)."""
    cO, sO, ci, si, cw, sw = np.cos(raan), np.sin(raan), np.cos(i), np.sin(i), np.cos(argp), np.sin(argp)
    rows = [
        [cO * cw - sO * sw * ci, -cO * sw - sO * cw * ci, sO * si],
        [sO * cw + cO * sw * ci, -sO * sw + cO * cw * ci, -cO * si],
        [sw * si, cw * si, ci * np.ones_like(sw)],
    ]
    return np.stack([np.stack(np.broadcast_arrays(*row), axis=-1) for row in rows], axis=-2)
