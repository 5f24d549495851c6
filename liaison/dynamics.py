"""Two-body plus J2/J3 (and the degree-2 tesseral C22/S22) dynamics, and the propagator.

Equations are those of the paper (AAS 26-685, "Dynamics Model"): the zonal
disturbing potentials

    Phi_J2 = J2/2 mu/r (R/r)^2 (3 cos^2 phi - 1)
    Phi_J3 = J3/2 mu/r (R/r)^3 (5 cos^3 phi - 3 cos phi),   cos phi = z / r

and a = -mu r / r^3 - grad(Phi_J2) - grad(Phi_J3), with the gradients written out
component by component in the paper. Units: km, s, km/s, km/s^2.

A rotating, triaxial body (issue 12) adds the unnormalised degree-2 tesseral terms
(J_n = -C_n0; no Condon-Shortley phase; P22(sin lat) = 3 cos^2 lat):

    Phi_22 = -mu/r (R/r)^2 P22 (C22 cos 2 lon + S22 sin 2 lon)
           = -3 mu R^2 / r^5 (C22 (x^2 - y^2) + 2 S22 x y)

in the body-fixed frame, which turns about +z: its prime meridian is at the angle
theta(t) = W0 + omega t from the inertial x axis, so r_body = Rz(-theta) r_inertial.
:func:`acceleration` and :func:`potential` take body-fixed positions. The zonal terms
are symmetric about the spin axis, so with C22 = S22 = 0 the frame does not matter and
the propagators run their zonal path, unchanged; otherwise they rotate each stage's
position into the body frame at the stage's absolute time and its acceleration back.

Array convention: positions are ``(..., 3)`` and states ``(..., 6)`` (r then v) or
``(..., 12)`` for the two-spacecraft state ``[r1, v1, r2, v2]``. Coefficient arrays
(``J2``, ``J3``) broadcast against the leading axes ``...``.

The propagator is a fixed-step explicit Runge-Kutta method of order 8: the
Dormand-Prince 8(5,3) tableau (Hairer, Norsett & Wanner, "Solving ODEs I", the one
SciPy's DOP853 uses), without its error estimator, written in Runge-Kutta-Nystrom
form for r'' = a(r). The Nystrom form is algebraically the same method (its matrix is
A @ A), but each stage forms only the position, half the work. See
``tests/test_dynamics.py`` for its accuracy against SciPy's adaptive DOP853 at
rtol 1e-12.
"""

from __future__ import annotations

import importlib.util
import sys

import numpy as np

from liaison import _kernels

_DOP853 = "scipy.integrate._ivp.dop853_coefficients"


def _dop853_tableau():
    """SciPy's DOP853 tableau module (numbers only; it imports NumPy alone). Imported by its
    dotted name it would first run ``scipy.integrate``'s ``__init__`` (0.5-0.9 s: the ODE,
    quadrature and BVP solvers, scipy.optimize, scipy.special), which only the tests use;
    so it is loaded from its own file, and the already imported module is used if there is one."""
    if _DOP853 in sys.modules:
        return sys.modules[_DOP853]
    scipy_dir = importlib.util.find_spec("scipy").submodule_search_locations[0]
    spec = importlib.util.spec_from_file_location(_DOP853, f"{scipy_dir}/integrate/_ivp/dop853_coefficients.py")
    if spec is None or spec.loader is None:  # not a plain file (a zipped SciPy): the ordinary import
        return importlib.import_module(_DOP853)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# --- Dormand-Prince 8 tableau in Nystrom form --------------------------------------
_dop853 = _dop853_tableau()
N_STAGES = _dop853.N_STAGES  # 12 function evaluations per step
_A = np.asarray(_dop853.A[:N_STAGES, :N_STAGES], dtype=float)
RKN_C = np.asarray(_dop853.C[:N_STAGES], dtype=float)
RKN_A = _A @ _A  # position weights of earlier stage accelerations
RKN_B = np.asarray(_dop853.B, dtype=float)  # velocity weights
RKN_BBAR = RKN_B @ _A  # position weights


def potential(r, mu, R, J2=0.0, J3=0.0, C22=0.0, S22=0.0):
    """Total potential Phi (km^2/s^2) with a = -grad(Phi), at body-fixed positions.

    Parameters
    ----------
    r : (..., 3) km, body-fixed
    mu : km^3/s^2;  R : km (reference radius);  J2, J3, C22, S22 : unnormalised,
    broadcast against ``r[..., 0]``

    Returns
    -------
    (...) km^2/s^2: -mu/r + Phi_J2 + Phi_J3 (paper's expressions) + Phi_22.
    """
    r = np.asarray(r, float)
    rn = np.linalg.norm(r, axis=-1)
    c = r[..., 2] / rn
    phi_j2 = 0.5 * J2 * mu / rn * (R / rn) ** 2 * (3.0 * c**2 - 1.0)
    phi_j3 = 0.5 * J3 * mu / rn * (R / rn) ** 3 * (5.0 * c**3 - 3.0 * c)
    x, y = r[..., 0], r[..., 1]
    phi_22 = -3.0 * mu * R**2 / rn**5 * (C22 * (x * x - y * y) + 2.0 * S22 * x * y)
    return -mu / rn + phi_j2 + phi_j3 + phi_22


def acceleration(r, mu, R, J2=0.0, J3=0.0, C22=0.0, S22=0.0):
    """Gravitational acceleration, two-body plus J2, J3 and the tesseral C22, S22.

    Parameters
    ----------
    r : (..., 3) km, body-fixed
    mu : km^3/s^2;  R : km;  J2, J3, C22, S22 : unnormalised, broadcast against ``r[..., 0]``

    Returns
    -------
    (..., 3) km/s^2, body-fixed
    """
    r = np.asarray(r, float)
    ax, ay, az = _acceleration_xyz(r[..., 0], r[..., 1], r[..., 2], mu, R, J2, J3)
    if np.any(np.asarray(C22) != 0.0) or np.any(np.asarray(S22) != 0.0):
        tx, ty, tz = _tesseral_xyz(r[..., 0], r[..., 1], r[..., 2], mu, R, C22, S22)
        ax, ay, az = ax + tx, ay + ty, az + tz
    return np.stack([ax, ay, az], axis=-1)


def _tesseral_xyz(x, y, z, mu, R, C22, S22):
    """The degree-2 tesseral acceleration -grad(Phi_22), body-fixed components (km, km/s^2).

    With g = C22 (x^2 - y^2) + 2 S22 x y and k = 3 mu R^2, -Phi_22 = k g / r^5 and
    a = k [grad(g) / r^5 - 5 g r / r^7], grad(g) = 2 (C22 x + S22 y, S22 x - C22 y, 0).
    """
    ir2 = 1.0 / (x * x + y * y + z * z)
    k5 = (3.0 * mu * R**2) * ir2 * ir2 * np.sqrt(ir2)
    g = C22 * (x * x - y * y) + 2.0 * S22 * x * y
    f = -5.0 * g * ir2
    return (k5 * (2.0 * (C22 * x + S22 * y) + f * x), k5 * (2.0 * (S22 * x - C22 * y) + f * y), k5 * f * z)


def rotation_angle(t, omega=0.0, W0=0.0):
    """Prime-meridian angle theta = W0 + omega t (rad) of the body frame at time t (s)."""
    return W0 + omega * t


def inertial_acceleration(r, t, mu, R, J2=0.0, J3=0.0, C22=0.0, S22=0.0, omega=0.0, W0=0.0):
    """The acceleration at inertial positions r (..., 3) km at time t (s, broadcast), km/s^2.

    Rotates r into the body frame (angle :func:`rotation_angle`), evaluates
    :func:`acceleration` there and rotates the result back: the reference the propagators
    are tested against.
    """
    r = np.asarray(r, float)
    th = rotation_angle(np.asarray(t, float), omega, W0)
    c, s = np.cos(th), np.sin(th)
    rb = np.stack([c * r[..., 0] + s * r[..., 1], -s * r[..., 0] + c * r[..., 1], r[..., 2]], axis=-1)
    ab = acceleration(rb, mu, R, J2, J3, C22, S22)
    return np.stack([c * ab[..., 0] - s * ab[..., 1], s * ab[..., 0] + c * ab[..., 1], ab[..., 2]], axis=-1)


def _acceleration_xyz(x, y, z, mu, R, J2, J3, with_j3=True):
    """Acceleration components from position components (all km, km/s^2).

    The paper's gradients, regrouped so that the x and y components share one factor:
    a_x = x [-mu/r^3 + k2/r^5 (5 s^2 - 1) + k3/r^7 z (7 s^2 - 3)], s = z/r,
    k2 = 3/2 J2 mu R^2, k3 = 5/2 J3 mu R^3, and
    a_z = z [-mu/r^3 + k2/r^5 (5 s^2 - 3)] + J3 mu R^3/(2 r^5) (35 s^4 - 30 s^2 + 3).
    """
    ir2 = 1.0 / (x * x + y * y + z * z)
    ir = np.sqrt(ir2)
    ir3 = ir * ir2
    ir5 = ir3 * ir2
    s = z * ir
    s2 = s * s
    two_body = -mu * ir3
    j2_term = (1.5 * mu * R**2) * J2 * ir5
    f_xy = two_body + j2_term * (5.0 * s2 - 1.0)
    f_z = two_body + j2_term * (5.0 * s2 - 3.0)
    az = f_z * z
    if with_j3:
        ir7 = ir5 * ir2
        f_xy = f_xy + (2.5 * mu * R**3) * J3 * ir7 * z * (7.0 * s2 - 3.0)
        az = az + (0.5 * mu * R**3) * J3 * ir5 * ((35.0 * s2 - 30.0) * s2 + 3.0)
    return f_xy * x, f_xy * y, az


def process_noise(dt: float, sigma_a2: float, n_spacecraft: int = 2) -> np.ndarray:
    """Discrete white-noise-acceleration covariance Q = blkdiag(Qb, Qb) (paper eq. for Q).

    Parameters
    ----------
    dt : s;  sigma_a2 : (km/s^2)^2 / (1/s), spectral density of the unmodelled acceleration.

    Returns
    -------
    (6 n, 6 n) with blocks [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]] * sigma_a2.
    """
    eye = np.eye(3)
    qb = sigma_a2 * np.block([[dt**3 / 3 * eye, dt**2 / 2 * eye], [dt**2 / 2 * eye, dt * eye]])
    return np.kron(np.eye(n_spacecraft), qb)


def propagate(x, dt, mu, R, J2=0.0, J3=0.0, substeps=1, *, C22=0.0, S22=0.0, t=0.0, omega=0.0, W0=0.0):
    """Propagate single-spacecraft states over ``dt`` with the fixed-step RKN8 method.

    Parameters
    ----------
    x : (..., 6) km, km/s, inertial (the body's spin axis is +z)
    dt : s (may be negative)
    mu, R : body constants; J2, J3, C22, S22 : unnormalised, broadcast against ``x[..., 0]``
    substeps : number of equal steps inside ``dt``
    t : s, absolute time of the step's start;  omega : rad/s, W0 : rad, the body's
        rotation (:func:`rotation_angle`). They matter only when C22 or S22 is nonzero.

    Returns
    -------
    (..., 6) state after ``dt``.
    """
    x = np.asarray(x, float)
    shape = x.shape[:-1]
    flat = x.reshape(-1, 6).T  # (6, n) component-major for speed

    def per_point(c):
        if isinstance(c, (float, int)):  # a scalar passes as it is (propagate_components takes scalars)
            return float(c)
        return np.broadcast_to(np.asarray(c, float), shape).reshape(-1)

    r, v = propagate_components(flat[:3], flat[3:], dt, mu, R, per_point(J2), per_point(J3), substeps,
                                C22=per_point(C22), S22=per_point(S22), t=t, omega=omega, W0=W0)
    return np.concatenate([r, v]).T.reshape(x.shape)


def _has_tesseral(C22, S22) -> bool:
    if isinstance(C22, float) and isinstance(S22, float):
        return C22 != 0.0 or S22 != 0.0
    if isinstance(C22, np.ndarray) and isinstance(S22, np.ndarray):
        return bool(C22.any()) or bool(S22.any())
    return bool(np.any(np.asarray(C22) != 0.0) or np.any(np.asarray(S22) != 0.0))


def propagate_components(r, v, dt, mu, R, J2, J3, substeps=1, *, C22=0.0, S22=0.0, t=0.0, omega=0.0, W0=0.0):
    """Hot-path propagator on component-major arrays.

    Parameters
    ----------
    r, v : (3, n) km and km/s, inertial, contiguous rows
    J2, J3, C22, S22 : (n,) or scalars, unnormalised
    substeps : int, equal RKN8 steps of dt/substeps each
    t : s, absolute time at the start;  omega : rad/s;  W0 : rad (see :func:`rotation_angle`)

    Returns
    -------
    r, v : (3, n) after dt.

    Uses the fused Numba kernels of :mod:`liaison._kernels` when available (set
    ``LIAISON_NUMBA=0`` to force NumPy), else :func:`propagate_components_numpy`. With
    C22 = S22 = 0 everywhere the field is symmetric about the spin axis, and the zonal
    kernel runs (t, omega and W0 cannot change the result); otherwise the rotating one.
    """
    tesseral = _has_tesseral(C22, S22)
    if _kernels.AVAILABLE:
        n = r.shape[1]

        def col(c):
            if isinstance(c, float):
                return np.full(n, c)
            if isinstance(c, np.ndarray) and c.dtype == np.float64 and c.shape == (n,) and c.flags.c_contiguous:
                return c
            return np.ascontiguousarray(np.broadcast_to(np.asarray(c, float), (n,)))

        r, v = np.ascontiguousarray(r, dtype=float), np.ascontiguousarray(v, dtype=float)
        if tesseral:
            return _kernels.rkn8_rotating(r, v, float(t), float(dt), float(mu), float(R), col(J2), col(J3), col(C22),
                                          col(S22), float(omega), float(W0), int(substeps), RKN_A, RKN_C, RKN_B,
                                          RKN_BBAR)
        return _kernels.rkn8(r, v, float(dt), float(mu), float(R), col(J2), col(J3), int(substeps), RKN_A, RKN_C,
                             RKN_B, RKN_BBAR)
    return propagate_components_numpy(r, v, dt, mu, R, J2, J3, substeps, C22=C22, S22=S22, t=t, omega=omega, W0=W0)


def propagate_back(r, v, dts, ends, mu, R, J2, J3, substeps=1, *, C22, S22, omega=0.0, W0=0.0):
    """Step by step backwards: for k = K - 1 down to 0, :func:`propagate_components` of (r, v)
    over -dts[k] from absolute time ends[k] (the end of step k), in one compiled call when the
    kernels are there (the same kernel calls in the same order, so the same bits), else
    that loop of :func:`propagate_components` calls, the reference.

    r, v : (3, n) contiguous;  dts, ends : (K,) s;  J2, J3, C22, S22 : (n,) contiguous float64.
    Returns r, v (3, n) at the start of step 0."""
    dts, ends = np.ascontiguousarray(dts, dtype=float), np.ascontiguousarray(ends, dtype=float)
    if not _kernels.AVAILABLE:
        for k in range(dts.size - 1, -1, -1):
            r, v = propagate_components(r, v, -dts[k], mu, R, J2, J3, substeps, C22=C22, S22=S22, t=ends[k],
                                        omega=omega, W0=W0)
        return r, v
    r, v = np.ascontiguousarray(r, dtype=float), np.ascontiguousarray(v, dtype=float)
    return _steps_back(r, v, dts, ends, float(mu), float(R), J2, J3, C22, S22, float(omega), float(W0),
                       _has_tesseral(C22, S22), int(substeps), RKN_A, RKN_C, RKN_B, RKN_BBAR)


def _kernel_step(r, v, t, dt, mu, R, J2, J3, C22, S22, omega, W0, tesseral, substeps, A2, C, B, BBAR):
    """The kernel call of one :func:`propagate_components` step from absolute time t over dt
    (compiled and inlined into the step loops below): the rotating kernel when ``tesseral``."""
    if tesseral:
        return _kernels.rkn8_rotating(r, v, t, dt, mu, R, J2, J3, C22, S22, omega, W0, substeps, A2, C, B, BBAR)
    return _kernels.rkn8(r, v, dt, mu, R, J2, J3, substeps, A2, C, B, BBAR)


def _steps_back(r, v, dts, ends, mu, R, J2, J3, C22, S22, omega, W0, tesseral, substeps, A2, C, B, BBAR):
    """The loop of :func:`propagate_back` (compiled): the kernel calls of :func:`propagate_components`."""
    for k in range(dts.size - 1, -1, -1):
        r, v = _kernel_step(r, v, ends[k], -dts[k], mu, R, J2, J3, C22, S22, omega, W0, tesseral, substeps, A2, C, B,
                            BBAR)
    return r, v


if _kernels.AVAILABLE:
    _kernel_step = _kernels.numba.njit(cache=True, error_model="numpy", inline="always")(_kernel_step)
    _steps_back = _kernels.numba.njit(cache=True, error_model="numpy")(_steps_back)


def propagate_components_numpy(r, v, dt, mu, R, J2, J3, substeps=1, *, C22=0.0, S22=0.0, t=0.0, omega=0.0, W0=0.0):
    """The NumPy reference of :func:`propagate_components` (same arguments)."""
    with_j3 = np.any(np.asarray(J3) != 0.0)
    tesseral = _has_tesseral(C22, S22)
    h = dt / substeps
    n = r.shape[1]
    acc = np.empty((N_STAGES, 3, n))
    flat = acc.reshape(N_STAGES, 3 * n)  # a view: stage combinations are one BLAS gemv
    a_h2, bbar_h2, b_h = (h * h) * RKN_A, (h * h) * RKN_BBAR, h * RKN_B
    for i in range(substeps):
        for s in range(N_STAGES):
            if s == 0:
                rs = r
            else:
                rs = (a_h2[s, :s] @ flat[:s]).reshape(3, n)
                rs += r
                rs += (h * RKN_C[s]) * v
            if tesseral:
                acc[s] = inertial_acceleration(rs.T, t + (i + RKN_C[s]) * h, mu, R, J2, J3, C22, S22, omega, W0).T
            else:
                acc[s] = _acceleration_xyz(rs[0], rs[1], rs[2], mu, R, J2, J3, with_j3)
        r = r + h * v + (bbar_h2 @ flat).reshape(3, n)
        v = v + (b_h @ flat).reshape(3, n)
    return r, v


def propagate_rk4(x, dt, mu, R, J2=0.0, J3=0.0, substeps=10):
    """Classical RK4 with fixed substeps: the FilterPy-reference propagator, for comparison.

    Shapes as :func:`propagate`.
    """
    x = np.asarray(x, float)
    h = dt / substeps

    def f(y):
        return np.concatenate([y[..., 3:], acceleration(y[..., :3], mu, R, J2, J3)], axis=-1)

    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


CHUNK = 256  # steps per compiled propagate_recorded call where a caller polls a stop request between calls


def propagate_recorded(r, v, dt, steps, mu, R, J2, J3, substeps=1, *, C22, S22, omega=0.0, W0=0.0, noise=None,
                       first=0):
    """``steps`` calls of :func:`propagate_components` over dt, step k from absolute time (first + k) dt,
    each step's end recorded (and, with ``noise``, noise[k] added to it before the next step
    starts there): in one compiled call when the kernels are there (the same kernel calls in
    the same order, so the same bits), else that loop of calls, the reference.

    r, v : (3, n) km, km/s;  J2, J3, C22, S22 : (n,) float64;  noise : (steps, 6, n) or None.
    Returns (steps, 6, n): rows 0-2 the positions, 3-5 the velocities after each step."""
    J2, J3, C22, S22 = (np.ascontiguousarray(np.broadcast_to(np.asarray(c, float), r.shape[1:])) for c in (J2, J3, C22,
                                                                                                          S22))
    r, v = np.ascontiguousarray(r, dtype=float), np.ascontiguousarray(v, dtype=float)
    with_noise = noise is not None
    noise = np.ascontiguousarray(noise, dtype=float) if with_noise else np.zeros((0, 6, r.shape[1]))
    if not _kernels.AVAILABLE:
        out = np.empty((steps, 6, r.shape[1]))
        for k in range(steps):
            r, v = propagate_components(r, v, dt, mu, R, J2, J3, substeps, C22=C22, S22=S22, t=(first + k) * dt,
                                        omega=omega, W0=W0)
            out[k, :3], out[k, 3:] = r, v
            if with_noise:
                out[k] += noise[k]
                r, v = np.ascontiguousarray(out[k, :3]), np.ascontiguousarray(out[k, 3:])
        return out
    return _steps_recorded(r, v, float(dt), int(steps), int(first), float(mu), float(R), J2, J3, C22, S22, float(omega),
                           float(W0), _has_tesseral(C22, S22), int(substeps), with_noise, noise, RKN_A, RKN_C, RKN_B,
                           RKN_BBAR)


def _steps_recorded(r, v, dt, steps, first, mu, R, J2, J3, C22, S22, omega, W0, tesseral, substeps, with_noise, noise,
                    A2, C, B, BBAR):
    """The loop of :func:`propagate_recorded` (compiled): the kernel calls of :func:`propagate_components`."""
    n = r.shape[1]
    out = np.empty((steps, 6, n))
    for k in range(steps):
        r, v = _kernel_step(r, v, (first + k) * dt, dt, mu, R, J2, J3, C22, S22, omega, W0, tesseral, substeps, A2, C,
                            B, BBAR)
        for c in range(3):
            for p in range(n):
                out[k, c, p] = r[c, p]
                out[k, 3 + c, p] = v[c, p]
        if with_noise:
            for c in range(6):
                for p in range(n):
                    out[k, c, p] += noise[k, c, p]
            r = np.ascontiguousarray(out[k, :3])
            v = np.ascontiguousarray(out[k, 3:])
    return out


if _kernels.AVAILABLE:
    _steps_recorded = _kernels.numba.njit(cache=True, error_model="numpy")(_steps_recorded)
