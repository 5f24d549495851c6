"""Tests of liaison.ukf and liaison.measurements.

Exact tier: weights; the UKF on a linear-Gaussian model equals the closed-form Kalman
filter (alpha = 1 and the paper's alpha = 0.01); ``predict_bank`` (with its spacecraft-1
dedupe) equals the generic ``predict``; a bank equals a loop of single filters; FilterPy's
``UnscentedKalmanFilter`` as an independent oracle; ``cholesky_guarded``.
Guard tier: the paper's alpha = 0.01 on a shortened vesta-j2j3 run, no NaN, no repairs.
"""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from liaison import ukf
from liaison.dynamics import process_noise, propagate
from liaison.measurements import measurement_noise, range_rangerate
from liaison.catalog import get_preset, paper_method
from liaison.scenario import Scenario
from liaison.simulate import initial_true_state, simulate, trial_rng


def _random_spd(rng, n, scales):
    """(n, n) SPD with std devs ``scales`` and random correlations (well conditioned)."""
    A = rng.standard_normal((n, n))
    C = A @ A.T + n * np.eye(n)
    d = 1.0 / np.sqrt(np.diag(C))
    return np.outer(scales, scales) * (C * np.outer(d, d))


def _max_rel_state(x, x_ref, P_ref):
    """max_i |x_i - x_ref_i| / sigma_i (scale-free across km and km/s)."""
    return np.max(np.abs(x - x_ref) / np.sqrt(np.diagonal(P_ref, axis1=-2, axis2=-1)))


def _max_rel_cov(P, P_ref):
    """max_ij |P_ij - P_ref_ij| / (sigma_i sigma_j)."""
    s = np.sqrt(np.diagonal(P_ref, axis1=-2, axis2=-1))
    return np.max(np.abs(P - P_ref) / (s[..., :, None] * s[..., None, :]))


# --- weights ---------------------------------------------------------------------

def test_weights_paper_values():
    w = ukf.Weights(12, 0.01, 2.0, 0.0)
    assert w.lam == pytest.approx(0.01**2 * 12 - 12, rel=1e-15)
    assert w.wm0 == pytest.approx(-9999.0, rel=1e-12)
    assert w.wc0 == pytest.approx(-9999.0 + 1 - 1e-4 + 2.0, rel=1e-12)
    assert w.w == pytest.approx(1 / (2 * 12 * 1e-4), rel=1e-12)
    assert w.spread**2 == pytest.approx(12 * 1e-4, rel=1e-12)
    assert w.extra == pytest.approx(2.0 - 1e-4)
    for alpha, kappa in [(0.01, 0.0), (0.5, 1.0), (1.0, 0.0)]:
        w = ukf.Weights(12, alpha, 2.0, kappa)
        assert w.wm0 + 24 * w.w == pytest.approx(1.0, abs=1e-9)  # mean weights sum to 1


# --- linear-Gaussian model vs the closed-form Kalman filter ----------------------

def _linear_model(rng, dt=1.0):
    """L = 4 constant-velocity in 2-D, m = 2 linear measurement with cross terms."""
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    qb = np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    Q = np.kron(qb, np.diag([0.3, 0.2]))
    H = np.array([[1.0, 0.2, 0.0, 0.0], [0.1, -0.3, 1.0, 0.5]])
    Rm = np.array([[0.5, 0.1], [0.1, 0.2]])
    return F, Q, H, Rm


def _redrawn(pred, weights):
    """A Prediction whose sigma points are redrawn from (x_pred, P_pred), Q included."""
    chi, repairs = ukf.sigma_points(pred.x, pred.P, weights)
    return ukf.Prediction(chi0=chi[:, 0], D=chi[:, 1:] - chi[:, :1], x=pred.x, P=pred.P, repairs=repairs)


# variant "redraw": update on sigma points redrawn from (x_pred, P_pred) (Wan & van der
# Merwe 2000 / FilterPy), Q = 0 in the Joseph form since Q is inside the new points.
# variant "paper": the paper's equations literally, gamma_i = h(chi_{k|k-1}^(i)) on the
# propagated points, which do not carry Q: S = H (P_pred - Q) H^T + R and
# T = (P_pred - Q) H^T. It equals the Kalman filter only when Q = 0; with the paper's Q
# (position variance ~4e-18 km^2 per step against R = 1e-5 km^2) the difference is ~1e-13.
@pytest.mark.parametrize("alpha", [1.0, 0.3, 0.01])
@pytest.mark.parametrize("variant,with_Q", [("paper", False), ("paper", True), ("redraw", True)])
def test_ukf_linear_model_equals_kalman_filter(alpha, variant, with_Q):
    rng = np.random.default_rng(20)
    F, Q, H, Rm = _linear_model(rng)
    if not with_Q:
        Q = np.zeros_like(Q)
    Q_missing = Q if variant == "paper" else np.zeros_like(Q)  # Q absent from the update's points
    weights = ukf.Weights(4, alpha, 2.0, 0.0)
    M = 3  # a bank of 3 independent filters on the same measurements
    x = rng.normal(0, [10, 10, 1, 1], (M, 4)) + np.array([100.0, -50.0, 3.0, 1.0])
    P = np.stack([_random_spd(rng, 4, [2.0, 3.0, 0.5, 0.4]) for _ in range(M)])
    xk, Pk = x.copy(), P.copy()
    x_true = np.array([100.0, -50.0, 3.0, 1.0])
    # 1e-10, except at alpha = 0.01: there the mean is chi_0 + W sum(D_i) with
    # W = 1/(2 L alpha^2) = 1250, which multiplies the ulp-level round-off of forming the
    # propagated points (eps |x| / sigma ~ 1e-14 here) -- an intrinsic floor of the
    # unscented transform at that alpha, not an error of the update algebra.
    # Measured worst over 8 steps: alpha 1: ~1e-13; 0.3: ~5e-13; 0.01: 2e-10 .. 5e-10.
    errs, tol = [], (1e-10 if alpha >= 0.1 else 3e-9)
    for _ in range(8):
        x_true = F @ x_true
        z = H @ x_true + rng.multivariate_normal(np.zeros(2), Rm)
        pred = ukf.predict(x, P, lambda chi: chi @ F.T, Q, weights)
        if variant == "redraw":
            pred = _redrawn(pred, weights)
        up = ukf.update(pred, z, Rm, Q_missing, weights, h=lambda s: s @ H.T)
        # closed form
        xk, Pk = xk @ F.T, F @ Pk @ F.T + Q
        errs.append(_max_rel_state(pred.x, xk, Pk))
        errs.append(_max_rel_cov(pred.P, Pk))
        Pm = Pk - Q_missing
        S = H @ Pm @ H.T + Rm
        K = Pm @ H.T @ np.linalg.inv(S)
        e = z - xk @ H.T
        xk = xk + np.einsum("mij,mj->mi", K, e)
        Pk = Pk - K @ S @ np.swapaxes(K, 1, 2)
        x, P = up.x, up.P
        errs.append(_max_rel_state(x, xk, Pk))
        errs.append(_max_rel_cov(P, Pk))
        errs.append(np.max(np.abs(up.S - S) / S))
        ll = [multivariate_normal(np.zeros(2), S[m]).logpdf(e[m]) for m in range(M)]
        errs.append(np.max(np.abs(up.loglik - ll)))
    worst = max(errs)
    assert worst < tol, f"max relative deviation from the Kalman filter {worst:.2e}"


def test_paper_update_omits_Q_from_measurement_sigma_points():
    """With the propagated (not redrawn) points, S = H (P_pred - Q) H^T + R exactly.

    This is the paper's equation set taken literally; the size of the omission for the
    presets is H Q H^T / R ~ 4e-13 (see the test above), so it is documented, not fixed.
    """
    rng = np.random.default_rng(22)
    F, Q, H, Rm = _linear_model(rng)
    W = ukf.Weights(4, 0.5, 2.0, 0.0)
    x = np.array([[1.0, 2.0, 0.1, 0.2]])
    P = _random_spd(rng, 4, [1.0, 1.0, 0.1, 0.1])[None]
    pred = ukf.predict(x, P, lambda chi: chi @ F.T, Q, W)
    up = ukf.update(pred, np.zeros(2), Rm, Q, W, h=lambda s: s @ H.T)
    S_kf = H @ pred.P[0] @ H.T + Rm
    np.testing.assert_allclose(up.S[0], S_kf - H @ Q @ H.T, rtol=1e-12)
    assert np.max(np.abs(up.S[0] - S_kf) / S_kf) > 1e-2
    s = get_preset("vesta-j2")
    Qs = process_noise(s.dt, s.process_noise.spectral_density)
    assert Qs[0, 0] / s.measurement_noise.range_variance < 1e-12


def test_linear_check_detects_a_wrong_weight():
    """The comparison above can fail: a 10% wrong sigma-point spread is caught."""
    rng = np.random.default_rng(21)
    F, Q, H, Rm = _linear_model(rng)
    good = ukf.Weights(4, 0.5, 2.0, 0.0)

    class Wrong(ukf.Weights):
        @property
        def w(self):
            return 1.1 * super().w

    x = np.array([[1.0, 2.0, 0.1, 0.2]])
    P = _random_spd(rng, 4, [1.0, 1.0, 0.1, 0.1])[None]
    ref = ukf.predict(x, P, lambda chi: chi @ F.T, Q, good)
    bad = ukf.predict(x, P, lambda chi: chi @ F.T, Q, Wrong(4, 0.5, 2.0, 0.0))
    assert _max_rel_cov(bad.P, ref.P) > 1e-2


# --- two-spacecraft bank ---------------------------------------------------------

VESTA = get_preset("vesta-j2j3")
MU, RB = VESTA.body.mu, VESTA.body.radius


def _bank(rng, M):
    """M hypotheses: states near the paper's orbits, full correlated P, distinct J2/J3."""
    x0 = initial_true_state(VESTA, [30.0, 200.0])
    x = x0 + rng.normal(0, 1, (M, 12)) * np.tile([0.3] * 3 + [5e-5] * 3, 2)
    scales = np.tile([0.35] * 3 + [8.7e-5] * 3, 2)
    P = np.stack([_random_spd(rng, 12, scales) for _ in range(M)])
    J2 = rng.uniform(0.01, 0.05, M)
    J3 = rng.uniform(-5e-3, -1e-4, M)
    return x, P, J2, J3


def _f_two_spacecraft(dt, J2, J3):
    """Generic ``predict`` transition: RKN8 on each spacecraft of (M, n, 12) sigma points."""
    def f(chi):
        M, n, _ = chi.shape
        pair = chi.reshape(M, n, 2, 6)
        return propagate(pair, dt, MU, RB, J2[:, None, None], J3[:, None, None]).reshape(M, n, 12)
    return f


def test_predict_bank_equals_generic_predict():
    """Exact dedupe: predict_bank propagates 13 spacecraft-1 states instead of 25."""
    rng = np.random.default_rng(30)
    M, dt = 3, VESTA.dt
    x, P, J2, J3 = _bank(rng, M)
    Q = process_noise(dt, VESTA.process_noise.spectral_density)
    W = ukf.Weights(12, 0.01, 2.0, 0.0)
    bank = ukf.predict_bank(x, P, dt, J2, J3, MU, RB, Q, W)
    gen = ukf.predict(x, P, _f_two_spacecraft(dt, J2, J3), Q, W)
    np.testing.assert_allclose(bank.chi0, gen.chi0, rtol=1e-14, atol=0)
    scale = np.abs(gen.D).max(axis=1, keepdims=True)  # per-hypothesis, per-state deviation scale
    assert np.max(np.abs(bank.D - gen.D) / scale) < 1e-12
    assert _max_rel_state(bank.x, gen.x, gen.P) < 1e-12
    assert _max_rel_cov(bank.P, gen.P) < 1e-12
    assert bank.repairs == gen.repairs == 0
    # the structure the dedupe relies on: columns 6..11 leave spacecraft 1 at the mean
    chi, _ = ukf.sigma_points(x, P, W)
    np.testing.assert_array_equal(chi[:, 7:13, 0:6], chi[:, :1, 0:6].repeat(6, axis=1))
    np.testing.assert_array_equal(chi[:, 19:25, 0:6], chi[:, :1, 0:6].repeat(6, axis=1))


# Tolerances: at alpha = 1 the bank and the loop agree to ~1e-14. At alpha = 0.01, BLAS
# combines the stage sums in a different order for a different number of columns (1 ulp
# of |r| ~ 400 km, 3e-14 km, in a propagated sigma point), and the mean multiplies those
# by W = 1 / (2 L alpha^2) = 417: measured ~1e-10 of sigma. That is the round-off floor
# of any UKF at that alpha, not a bank effect.
@pytest.mark.parametrize("alpha,tol", [(1.0, 1e-12), (0.01, 1e-8)])
def test_bank_equals_loop_of_single_filters(alpha, tol):
    rng = np.random.default_rng(31)
    M, dt = 4, VESTA.dt
    x, P, J2, J3 = _bank(rng, M)
    Q = process_noise(dt, VESTA.process_noise.spectral_density)
    Rm = measurement_noise(VESTA.measurement_noise.range_variance, VESTA.measurement_noise.range_rate_variance)
    W = ukf.Weights(12, alpha, 2.0, 0.0)
    z = range_rangerate(propagate(initial_true_state(VESTA, [30.0, 200.0]).reshape(2, 6), dt, MU, RB,
                                  VESTA.body.J2, VESTA.body.J3).reshape(12)) + np.array([1e-3, 1e-4])
    up = ukf.update(ukf.predict_bank(x, P, dt, J2, J3, MU, RB, Q, W), z, Rm, Q, W)
    for m in range(M):
        one = ukf.update(ukf.predict_bank(x[m:m + 1], P[m:m + 1], dt, J2[m:m + 1], J3[m:m + 1], MU, RB, Q, W),
                         z, Rm, Q, W)
        assert _max_rel_state(up.x[m], one.x[0], one.P[0]) < tol
        assert _max_rel_cov(up.P[m], one.P[0]) < tol
        np.testing.assert_allclose(up.S[m], one.S[0], rtol=tol)
        np.testing.assert_allclose(up.loglik[m], one.loglik[0], rtol=tol)
    # the hypotheses really differ (different J): the check is not trivially passing
    assert np.ptp(up.loglik) > 1e-3


# --- FilterPy oracle -------------------------------------------------------------

def _filterpy_run(alpha, redraw, n_steps=5):
    """FilterPy's UKF and ours on vesta-j2 (true J2), trial (0, 0), n_steps predict/update.

    redraw=False: FilterPy's building blocks with the paper's equations (measurement
    sigma points = the propagated ones); redraw=True: FilterPy's own ``predict``, which
    redraws sigma points from (x_pred, P_pred) -- compared with our update on redrawn
    points (Q already inside them, so Q = 0 in the Joseph form).
    Returns per-step (state err / sigma, cov err / sigma sigma, |dloglik|).
    """
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform

    s = get_preset("vesta-j2")
    b, dt = s.body, s.dt
    sim = simulate(s, trial_rng(0, 0))
    Q = process_noise(dt, s.process_noise.spectral_density)
    Rm = measurement_noise(s.measurement_noise.range_variance, s.measurement_noise.range_rate_variance)

    def fx(x, dt):
        return propagate(x.reshape(2, 6), dt, b.mu, b.radius, b.J2, 0.0).reshape(12)

    fp = UnscentedKalmanFilter(12, 2, dt, range_rangerate, fx, MerweScaledSigmaPoints(12, alpha, 2.0, 0.0))
    fp.x, fp.P, fp.Q, fp.R = sim.x0_est.copy(), sim.P0.copy(), Q, Rm
    W = ukf.Weights(12, alpha, 2.0, 0.0)
    x, P = sim.x0_est[None].copy(), sim.P0[None].copy()
    out = []
    for k in range(n_steps):
        if redraw:
            fp.predict()
        else:
            fp.compute_process_sigmas(dt)
            fp.x, fp.P = unscented_transform(fp.sigmas_f, fp.Wm, fp.Wc, fp.Q)
        fp.update(sim.z[k])
        pred = ukf.predict_bank(x, P, dt, np.array([b.J2]), np.array([0.0]), b.mu, b.radius, Q, W)
        Qu = Q
        if redraw:
            chi, _ = ukf.sigma_points(pred.x, pred.P, W)
            pred = ukf.Prediction(chi0=chi[:, 0], D=chi[:, 1:] - chi[:, :1], x=pred.x, P=pred.P, repairs=0)
            Qu = np.zeros_like(Q)
        up = ukf.update(pred, sim.z[k], Rm, Qu, W)
        x, P = up.x, up.P
        out.append((_max_rel_state(fp.x, x[0], P[0]), _max_rel_cov(fp.P, P[0]),
                    abs(fp.log_likelihood - up.loglik[0])))
    return np.array(out)


# Measured max over 5 steps (state / sigma, cov / sigma^2, |d loglik|):
#   alpha 1.0 : 1.5e-11, 1.0e-11, 1.4e-11
#   alpha 0.1 : 1.6e-09, 7.3e-10, 1.7e-09
#   alpha 0.01: 3.4e-07, 9.6e-08, 3.4e-07   (FilterPy's Cholesky does not fail here)
# i.e. ~1e-11 / alpha^2: FilterPy sums raw weights Wm0 = 1 - 1/alpha^2 against
# |x| ~ 400 km, losing ~eps |x| / (alpha^2 sigma) digits; our deviation form does not.
# Tolerance 3e-10 / alpha^2 (3e-6 at the paper's alpha) leaves a ~10x margin.
@pytest.mark.parametrize("redraw", [False, True], ids=["paper-sigma-points", "filterpy-redraw"])
@pytest.mark.parametrize("alpha", [1.0, 0.1, 0.01])
def test_against_filterpy_ukf(alpha, redraw):
    errs = _filterpy_run(alpha, redraw)
    tol = 3e-10 / alpha**2
    assert errs[:, 0].max() < tol, f"state: {errs[:, 0].max():.2e}"
    assert errs[:, 1].max() < tol, f"covariance: {errs[:, 1].max():.2e}"
    assert errs[:, 2].max() < tol, f"log-likelihood: {errs[:, 2].max():.2e}"


# --- cholesky_guarded ------------------------------------------------------------

def test_cholesky_guarded_exact_for_pd():
    rng = np.random.default_rng(40)
    P = np.stack([_random_spd(rng, 12, np.tile([0.35] * 3 + [8.7e-5] * 3, 2)) for _ in range(5)])
    Lf, repairs = ukf.cholesky_guarded(P)
    assert repairs == 0
    np.testing.assert_array_equal(np.triu(Lf, 1), 0.0)
    assert _max_rel_cov(Lf @ np.swapaxes(Lf, 1, 2), P) < 1e-14
    np.testing.assert_allclose(Lf, np.linalg.cholesky(P), rtol=1e-12, atol=1e-15 * np.abs(Lf).max())


def test_cholesky_guarded_repairs_only_the_bad_matrix():
    rng = np.random.default_rng(41)
    scales = np.tile([0.35] * 3 + [8.7e-5] * 3, 2)
    P = np.stack([_random_spd(rng, 12, scales) for _ in range(4)])
    good = P.copy()
    # matrix 2: rank 11 (singular) pulled slightly indefinite, min eigenvalue -1e-10 in
    # correlation scale -- what round-off does to a collapsed covariance
    B = rng.standard_normal((12, 11))
    C = B @ B.T
    d = 1.0 / np.sqrt(np.diag(C))
    C = C * np.outer(d, d) - 1e-10 * np.eye(12)
    bad = np.outer(scales, scales) * C
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(C)
    P[2] = bad
    Lf, repairs = ukf.cholesky_guarded(P)
    assert repairs == 1
    assert np.all(np.isfinite(Lf))
    for m in (0, 1, 3):  # untouched matrices are factored exactly
        np.testing.assert_allclose(Lf[m], np.linalg.cholesky(good[m]), rtol=1e-12, atol=1e-15)
    prod = Lf[2] @ Lf[2].T
    assert np.linalg.eigvalsh(prod / np.outer(scales, scales)).min() > 0
    assert _max_rel_cov(prod, bad) < 1e-9  # moved by ~ the 1e-12 eigenvalue floor (+ the 1e-10)
    # a grossly indefinite matrix is also repaired to finite PSD factors
    worse = good[1].copy()
    s1 = np.sqrt(np.diag(worse))
    worse[0, 6] = worse[6, 0] = -worse[0, 6] + 2.0 * s1[0] * s1[6]  # |correlation| > 1
    Lw, rw = ukf.cholesky_guarded(worse[None])
    assert rw == 1 and np.all(np.isfinite(Lw))
    assert np.linalg.eigvalsh((Lw[0] @ Lw[0].T) / np.outer(s1, s1)).min() >= 0


def test_cholesky_guarded_scale_invariant():
    """Diagonals spanning 1e-12..1 factor fine (the correlation normalisation)."""
    rng = np.random.default_rng(42)
    scales = np.sqrt(np.logspace(-12, 0, 12))
    P = _random_spd(rng, 12, scales)[None]
    Lf, repairs = ukf.cholesky_guarded(P)
    assert repairs == 0
    assert _max_rel_cov(Lf @ np.swapaxes(Lf, 1, 2), P) < 1e-14
    Lf2, _ = ukf.cholesky_guarded(P * 1e-20)  # and a global rescaling scales the factor
    np.testing.assert_allclose(Lf2, Lf * 1e-10, rtol=1e-13)


def test_gaussian_loglik_matches_scipy():
    rng = np.random.default_rng(43)
    S = np.stack([_random_spd(rng, 2, [3e-3, 3e-4]) for _ in range(5)])
    e = rng.normal(0, [3e-3, 3e-4], (5, 2))
    want = [multivariate_normal(np.zeros(2), S[m]).logpdf(e[m]) for m in range(5)]
    np.testing.assert_allclose(ukf.gaussian_loglik(e, S), want, rtol=1e-12)
    np.testing.assert_allclose(ukf.gaussian_loglik(e, S, np.linalg.inv(S)), want, rtol=1e-12)


# --- measurement model -----------------------------------------------------------

def test_range_rangerate_hand_case():
    # r1 - r2 = (3, 4, 0) km -> rho = 5; v1 - v2 = (1, 0, 2) -> rhodot = 3 / 5
    x = np.array([4.0, 6.0, 1.0, 1.5, 0.0, 2.0, 1.0, 2.0, 1.0, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(range_rangerate(x), [5.0, 0.6], rtol=1e-15)
    # batched (..., 12) -> (..., 2), and symmetric under swapping the spacecraft
    xs = np.stack([x, np.concatenate([x[6:], x[:6]])]).reshape(1, 2, 12)
    out = range_rangerate(xs)
    assert out.shape == (1, 2, 2)
    np.testing.assert_allclose(out[0, 1], [5.0, 0.6], rtol=1e-15)
    np.testing.assert_array_equal(measurement_noise(1e-5, 1e-7), np.diag([1e-5, 1e-7]))


def test_rangerate_is_time_derivative_of_range():
    """rhodot = d rho/dt along straight-line relative motion, by central differences."""
    rng = np.random.default_rng(44)
    x = np.concatenate([rng.normal(0, 300, (20, 3)), rng.normal(0, 0.2, (20, 3)),
                        rng.normal(0, 300, (20, 3)), rng.normal(0, 0.2, (20, 3))], axis=-1)
    h = 1e-2  # s: truncation ~ h^2 |dv|^2 / rho^2 ~ 1e-11 relative, round-off ~ eps rho / h ~ 1e-11 km/s
    drift = np.concatenate([x[:, 3:6], np.zeros((20, 3)), x[:, 9:12], np.zeros((20, 3))], axis=-1)
    rho_p, rho_m = range_rangerate(x + h * drift)[:, 0], range_rangerate(x - h * drift)[:, 0]
    np.testing.assert_allclose(range_rangerate(x)[:, 1], (rho_p - rho_m) / (2 * h), rtol=1e-6, atol=1e-10)


# --- guard tier ------------------------------------------------------------------

# Measured (seed 0, trials 0..2): repairs 0, 0, 0; final NEES 4.8, 5.5, 28.3;
# ~0.5 s per trial. The shortened arc (0.8 T) is too short to converge J, that is not checked.
def test_paper_alpha_run_has_no_nan_and_no_repairs():
    from liaison.montecarlo import run_trial

    d = paper_method(get_preset("vesta-j2j3")).model_dump()
    d.update(steps=40, duration_periods=0.8)  # same dt as the full preset (4 T / 200)
    s = Scenario.model_validate(d)
    assert s.ukf.alpha == 0.01
    for i in range(3):
        r = run_trial(s, i)
        for name, v in r.to_arrays().items():
            if np.issubdtype(v.dtype, np.floating):
                assert np.all(np.isfinite(v)), f"trial {i}: non-finite values in {name}"
        assert r.repairs == 0, f"trial {i}: {r.repairs} covariance repairs"
        assert np.all(r.P_diag > 0)
