"""dynamics.propagate_recorded (the truth's and the bound's steps in one compiled call) against
the loop of propagate_components calls it replaces: the same bits, zonal and rotating, with
and without the process noise added after each step, and started mid-run (``first``)."""

import numpy as np
import pytest

from liaison import _kernels
from liaison.dynamics import propagate_components, propagate_recorded

pytestmark = pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba not installed")

MU, R, DT = 17.8, 265.0, 60.0


def _loop(r, v, steps, J2, J3, C22, S22, noise, first, omega, W0):
    out = np.empty((steps, 6, r.shape[1]))
    for k in range(steps):
        r, v = propagate_components(r, v, DT, MU, R, J2, J3, 2, C22=C22, S22=S22, t=(first + k) * DT, omega=omega,
                                    W0=W0)
        out[k, :3], out[k, 3:] = r, v
        if noise is not None:
            out[k] += noise[k]
            r, v = np.ascontiguousarray(out[k, :3]), np.ascontiguousarray(out[k, 3:])
    return out


@pytest.mark.parametrize("tesseral", [False, True])
@pytest.mark.parametrize("with_noise", [False, True])
def test_recorded_steps_are_the_loop_to_the_bit(tesseral, with_noise):
    rng = np.random.default_rng(7)
    n, steps, first = 5, 40, 13
    r = np.ascontiguousarray(rng.normal(size=(3, n)) * 30 + np.array([[400.0], [0.0], [50.0]]))
    v = np.ascontiguousarray(rng.normal(size=(3, n)) * 0.01 + np.array([[0.0], [0.2], [0.01]]))
    J2, J3 = np.full(n, 0.03), np.full(n, -0.002)
    C22, S22 = (np.full(n, 3e-3), np.full(n, 5e-4)) if tesseral else (np.zeros(n), np.zeros(n))
    noise = rng.normal(size=(steps, 6, n)) * 1e-4 if with_noise else None
    got = propagate_recorded(r, v, DT, steps, MU, R, J2, J3, 2, C22=C22, S22=S22, omega=3e-4, W0=0.2, noise=noise,
                             first=first)
    assert np.array_equal(got, _loop(r, v, steps, J2, J3, C22, S22, noise, first, 3e-4, 0.2))
