"""MMAE: log-space Bayes weights, MMSE fusion, Psi and refinement."""

import numpy as np
import pytest

from liaison import mmae
from liaison.scenario import GridSpec


def test_bayes_update_equals_normalised_product_and_survives_underflow():
    rng = np.random.default_rng(1)
    w0 = rng.dirichlet(np.ones(7))
    loglik = rng.normal(size=7)
    direct = w0 * np.exp(loglik)
    direct /= direct.sum()
    assert np.allclose(np.exp(mmae.bayes_update(np.log(w0), loglik)), direct, rtol=1e-13)
    huge = np.array([-1e5, -1e5 - 1.0, -2e5])  # exp() of these underflows to 0
    w = np.exp(mmae.bayes_update(np.log(np.full(3, 1 / 3)), huge))
    assert np.all(np.isfinite(w)) and w.sum() == pytest.approx(1.0)
    assert w[0] / w[1] == pytest.approx(np.e)


def test_psi_bounds():
    assert mmae.psi(np.full(10, 0.1)) == pytest.approx(100.0)
    one_hot = np.zeros(10)
    one_hot[3] = 1
    assert mmae.psi(one_hot) == pytest.approx(10.0)  # 100/N, the floor
    w = np.random.default_rng(2).dirichlet(np.ones(50))
    assert 100 / 50 <= mmae.psi(w) <= 100


def test_fusion_formulas():
    rng = np.random.default_rng(3)
    n = 5
    w = rng.dirichlet(np.ones(n))
    x = rng.normal(size=(n, 12))
    A = rng.normal(size=(n, 12, 12))
    P = A @ np.swapaxes(A, 1, 2)
    J = rng.normal(size=(n, 2))
    xf, Pf, Jf, sJ = mmae.fuse(w, x, P, J)
    assert np.allclose(xf, sum(w[i] * x[i] for i in range(n)))
    expect = sum(w[i] * (P[i] + np.outer(x[i] - xf, x[i] - xf)) for i in range(n))
    assert np.allclose(Pf, expect)
    assert np.allclose(Jf, w @ J)
    assert np.allclose(sJ, np.sqrt(w @ (J - w @ J) ** 2))


def test_grid_product_order():
    g = mmae.Grid(names=("J2", "J3"), axes=(np.array([1.0, 2.0]), np.array([-3.0, -2.0, -1.0])))
    v = g.values
    assert v.shape == (6, 2) and g.size == 6
    assert v[:3].tolist() == [[1, -3], [1, -2], [1, -1]]  # last coefficient fastest


def test_paper_refinement_recentres_and_spans_three_sigma():
    grid = mmae.grid_from_specs({"J2": GridSpec(min=0.01, max=0.05, count=5, spacing="linear")})
    w = np.array([0.0, 0.25, 0.5, 0.25, 0.0])
    _, _, Jm, sJ = mmae.fuse(w, np.zeros((5, 12)), np.zeros((5, 12, 12)), grid.values)
    new = mmae.refine(grid, w, Jm, sJ, "paper")
    axis = new.axes[0]
    assert axis.size == 5
    assert axis.mean() == pytest.approx(Jm[0])
    assert axis[-1] - axis[0] == pytest.approx(6 * sJ[0])


def test_robust_refinement_never_narrower_than_the_old_cell():
    axis0 = np.linspace(0.01, 0.05, 5)  # spacing 0.01
    grid = mmae.Grid(names=("J2",), axes=(axis0,))
    w = np.array([0.0, 0.0, 1.0, 0.0, 0.0])  # collapsed: sigma_J = 0
    Jm, sJ = np.array([0.03]), np.array([0.0])
    paper = mmae.refine(grid, w, Jm, sJ, "paper").axes[0]
    robust = mmae.refine(grid, w, Jm, sJ, "robust").axes[0]
    assert np.ptp(paper) == 0.0  # the paper's rule collapses the grid to a point
    assert robust[0] == pytest.approx(0.02) and robust[-1] == pytest.approx(0.04)
    with pytest.raises(ValueError, match="unknown refinement"):
        mmae.refine(grid, w, Jm, sJ, "magic")


def test_local_spacing():
    axis = np.array([1.0, 2.0, 4.0, 8.0])
    assert [mmae.local_spacing(axis, i) for i in range(4)] == [1.0, 2.0, 4.0, 4.0]
    assert mmae.local_spacing(np.array([5.0]), 0) == 0.0


def test_conditional_states_recover_a_linear_state_map():
    rng = np.random.default_rng(5)
    J_old = mmae.Grid(names=("J2", "J3"), axes=(np.linspace(0.02, 0.04, 5), np.linspace(-0.005, -0.001, 4))).values
    G_true = rng.normal(size=(2, 12))
    x0 = rng.normal(size=12)
    x_old = x0 + (J_old - [0.03, -0.003]) @ G_true
    # as after a robust refinement: the new grid spans one old cell either side of the centre
    J_new = mmae.Grid(names=("J2", "J3"), axes=(np.linspace(0.025, 0.035, 3), np.linspace(-0.0037, -0.0023, 3))).values
    x_new, G = mmae.conditional_states(x_old, J_old, J_new, x0, np.array([0.03, -0.003]))
    assert np.allclose(G, G_true, rtol=1e-8, atol=1e-10)
    assert np.allclose(x_new, x0 + (J_new - [0.03, -0.003]) @ G_true)


def test_conditional_states_fall_back_to_the_fused_state():
    J_old = np.array([[0.01], [0.1]])  # no old hypothesis near the new grid
    x_old = np.array([np.zeros(12), np.ones(12)])
    J_new = np.linspace(0.03, 0.031, 4)[:, None]
    x_new, G = mmae.conditional_states(x_old, J_old, J_new, np.full(12, 7.0), np.array([0.0305]))
    assert np.all(x_new == 7.0) and np.all(G == 0)
