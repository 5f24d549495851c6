"""The compiled RKN8 kernel against the NumPy reference path."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from liaison import _kernels, dynamics


@pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("substeps", [1, 3])
def test_kernel_equals_numpy_reference(substeps):
    rng = np.random.default_rng(4)
    n = 64
    r = rng.normal(size=(3, n)) * 20 + np.array([[300.0], [0.0], [50.0]])
    v = rng.normal(size=(3, n)) * 0.01 + np.array([[0.0], [0.28], [0.0]])
    J2, J3 = rng.uniform(0.001, 0.1, n), rng.uniform(-0.01, -1e-4, n)
    a = dynamics.propagate_components(r, v, 231.8, 17.2883, 261.385, J2, J3, substeps)
    b = dynamics.propagate_components_numpy(r, v, 231.8, 17.2883, 261.385, J2, J3, substeps)
    assert np.max(np.abs(a[0] - b[0])) < 1e-11  # km, round-off of a different summation order
    assert np.max(np.abs(a[1] - b[1])) < 1e-14  # km/s


def test_numpy_fallback_when_disabled():
    code = ("import numpy as np; from liaison import _kernels, dynamics; assert not _kernels.AVAILABLE;"
            "x = dynamics.propagate(np.array([300.0, 0, 0, 0, 0.24, 0.1]), 100.0, 17.2883, 261.385, 0.03, -0.003);"
            "print(np.all(np.isfinite(x)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"LIAISON_NUMBA": "0", "PATH": ""}).stdout
    assert out.strip() == "True"


@pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("substeps", [1, 3])
def test_rotating_kernel_equals_numpy_reference(substeps):
    """The rotating C22/S22 kernel against the NumPy reference (which rotates with
    liaison.dynamics.inertial_acceleration), at a start time away from zero."""
    rng = np.random.default_rng(5)
    n = 300  # more than one cache block
    r = rng.normal(size=(3, n)) * 20 + np.array([[300.0], [0.0], [50.0]])
    v = rng.normal(size=(3, n)) * 0.01 + np.array([[0.0], [0.28], [0.0]])
    J2, J3 = rng.uniform(0.001, 0.1, n), rng.uniform(-0.01, -1e-4, n)
    C22, S22 = rng.uniform(-0.01, 0.01, n), rng.uniform(-0.01, 0.01, n)
    kw = dict(C22=C22, S22=S22, t=1234.5, omega=3.27e-4, W0=0.7)
    a = dynamics.propagate_components(r, v, 231.8, 17.2883, 261.385, J2, J3, substeps, **kw)
    b = dynamics.propagate_components_numpy(r, v, 231.8, 17.2883, 261.385, J2, J3, substeps, **kw)
    assert np.max(np.abs(a[0] - b[0])) < 1e-11
    assert np.max(np.abs(a[1] - b[1])) < 1e-14
    # and the rotation is not a no-op: another W0 moves the points by far more than round-off
    c = dynamics.propagate_components(r, v, 231.8, 17.2883, 261.385, J2, J3, substeps, **{**kw, "W0": 0.0})
    assert np.max(np.abs(c[0] - a[0])) > 1e-6


def test_generated_stages_module_is_up_to_date():
    """liaison/_rkn8_stages.py is what scripts/generate_rkn8_stages.py writes (edit the script, not it)."""
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("generate_rkn8_stages", root / "scripts" / "generate_rkn8_stages.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    assert gen.main(["--check"]) == 0
    # both kernels, every stage written out in the loop over pairs of points and for an odd last point
    assert gen.source().count("# stage ") == 4 * dynamics.N_STAGES


@pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba not installed")
def test_kernel_is_the_same_arithmetic_as_its_python_source():
    """The compiled zonal kernel gives to the bit what its Python source gives run by the
    interpreter (the same IEEE operations in the same order: Numba adds no contraction or
    reassociation), on a point count that is not a multiple of the vector width. (Not the
    rotating kernel: NumPy's and LLVM's cos and sin may differ in the last place.)"""
    rng = np.random.default_rng(6)
    n = 7
    r = rng.normal(size=(3, n)) * 20 + np.array([[300.0], [0.0], [50.0]])
    v = rng.normal(size=(3, n)) * 0.01 + np.array([[0.0], [0.28], [0.0]])
    J2, J3 = rng.uniform(0.001, 0.1, n), rng.uniform(-0.01, -1e-4, n)
    args = (r, v, 231.8, 17.2883, 261.385, J2, J3, 2, dynamics.RKN_A, dynamics.RKN_C, dynamics.RKN_B, dynamics.RKN_BBAR)
    compiled, interpreted = _kernels.rkn8(*args), _kernels.rkn8.py_func(*args)
    assert np.array_equal(compiled[0], interpreted[0]) and np.array_equal(compiled[1], interpreted[1])


@pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba not installed")
def test_points_taken_in_pairs_give_what_each_point_gives_alone():
    """The compiled kernels take points q and q + n // 2 together (their statements
    interleaved, scripts/generate_rkn8_stages.py): each point's result is, to the bit, what
    the kernel gives for that point alone (n = 1 runs the single-point loop)."""
    rng = np.random.default_rng(7)
    n = 9
    r = rng.normal(size=(3, n)) * 20 + np.array([[300.0], [0.0], [50.0]])
    v = rng.normal(size=(3, n)) * 0.01 + np.array([[0.0], [0.28], [0.0]])
    J2, J3 = rng.uniform(0.001, 0.1, n), rng.uniform(-0.01, -1e-4, n)
    C22, S22 = rng.uniform(1e-3, 5e-3, n), rng.uniform(-2e-3, 2e-3, n)
    tab = (dynamics.RKN_A, dynamics.RKN_C, dynamics.RKN_B, dynamics.RKN_BBAR)
    zonal = _kernels.rkn8(r, v, 231.8, 17.2883, 261.385, J2, J3, 2, *tab)
    turning = _kernels.rkn8_rotating(r, v, 50.0, 231.8, 17.2883, 261.385, J2, J3, C22, S22, 3.3e-4, 0.2, 2, *tab)
    for p in range(n):
        one = slice(p, p + 1)
        alone = _kernels.rkn8(r[:, one].copy(), v[:, one].copy(), 231.8, 17.2883, 261.385, J2[one].copy(),
                              J3[one].copy(), 2, *tab)
        assert np.array_equal(zonal[0][:, one], alone[0]) and np.array_equal(zonal[1][:, one], alone[1])
        alone = _kernels.rkn8_rotating(r[:, one].copy(), v[:, one].copy(), 50.0, 231.8, 17.2883, 261.385,
                                       J2[one].copy(), J3[one].copy(), C22[one].copy(), S22[one].copy(), 3.3e-4, 0.2,
                                       2, *tab)
        assert np.array_equal(turning[0][:, one], alone[0]) and np.array_equal(turning[1][:, one], alone[1])
