"""The split passes (``estimator.handover.split_passes``): the augmented filter as a Gaussian
sum near close passes (docs/method.md, "Split passes")."""

import numpy as np
import pytest

from conftest import small_scenario
from liaison import ukf
from liaison.estimator import FilterConfig, checks, gaussian, mixture
from liaison.estimator.mixture import Mixture, split_weights
from liaison.scenario import SplitPasses
from liaison.montecarlo import run_trial
from liaison.catalog import get_preset
from liaison.scenario import Scenario

DEFAULT = SplitPasses()  # the split's settings of the default pipeline


@pytest.mark.parametrize("ratio", [10.5, 40.0, 250.0, 1e4])
def test_split_weights_keep_a_unit_gaussian_s_mean_and_variance(ratio):
    offsets, weights, spread = split_weights(ratio)
    assert spread == pytest.approx(min(DEFAULT.max_spread, max(DEFAULT.min_spread,
                                                                       np.sqrt(DEFAULT.threshold / ratio))))
    assert np.max(np.abs(offsets)) < 3.0  # every child within 3 sigma of the parent's mean
    assert np.all(weights > 0) and weights.sum() == pytest.approx(1.0, abs=1e-14)
    assert weights @ offsets == pytest.approx(0.0, abs=1e-14)
    assert spread ** 2 + weights @ offsets ** 2 == pytest.approx(1.0, abs=1e-14)
    assert np.allclose(weights, weights[::-1]) and offsets.size % 2 == 1
    if 1 / DEFAULT.max_spread ** 2 <= ratio / DEFAULT.threshold <= 1 / DEFAULT.min_spread ** 2:
        assert ratio * spread ** 2 == pytest.approx(DEFAULT.threshold)


def test_no_split_below_the_threshold():
    assert split_weights(DEFAULT.threshold) is None and split_weights(0.0) is None


def _cartesian_config() -> FilterConfig:
    s = small_scenario()
    d = s.model_dump()
    d["estimator"]["handover"].update(coordinates="cartesian", split_passes=True)
    return FilterConfig.from_scenario(Scenario.model_validate(d))


def _component(config: FilterConfig, rel_sigma_km: float, seed: int = 0):
    """A Cartesian augmented Gaussian (13,) whose relative position is uncertain by about
    ``rel_sigma_km`` along one direction, correlated with everything else."""
    rng = np.random.default_rng(seed)
    a = np.concatenate([[400.0, 0, 0, 0, 0.01, 0], [395.0, 5.0, 0, 0, -0.01, 0.001], [0.03]])
    B = rng.normal(size=(13, 13)) * 1e-3
    P = B @ B.T + np.diag([1e-4] * 12 + [1e-10])
    u = np.zeros(13)
    u[0:3], u[6:9] = [0.0, 0.6, 0.8], [0.0, -0.6, -0.8]
    P += (rel_sigma_km / 2) ** 2 * np.outer(u, u) / 2  # (u.(r1 - r2))^2 gets rel_sigma^2
    aug = gaussian.aug_config(config, config.handover)
    return (a, P, aug, "cartesian")


def test_a_split_keeps_the_component_s_mean_and_covariance():
    """The children of a split sum to their parent's Gaussian in its first two moments,
    and each child's curvature ratio is at the threshold."""
    config = _cartesian_config()
    parent = _component(config, rel_sigma_km=5.0)
    range_km = 20.0
    ratio, _ = mixture.curvature_ratio(parent[0], parent[1], range_km, float(config.R[0, 0]))
    assert ratio > DEFAULT.threshold / DEFAULT.min_spread ** 2 * 0.1
    mix = mixture.split_components(Mixture.of(parent), range_km, config)
    assert isinstance(mix, Mixture) and len(mix.components) == split_weights(ratio)[0].size
    assert np.exp(mix.log_w).sum() == pytest.approx(1.0)
    a, P = mix.moments(config)
    np.testing.assert_allclose(a, parent[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(P, parent[1], rtol=0, atol=1e-12 * np.abs(parent[1]).max())
    for child in mix.components:
        r, _ = mixture.curvature_ratio(child[0], child[1], range_km, float(config.R[0, 0]))
        assert r <= max(DEFAULT.threshold, ratio * DEFAULT.min_spread ** 2) * (1 + 1e-6)
        assert np.all(np.linalg.eigvalsh(child[1]) > 0)


def test_a_component_far_from_a_pass_is_not_split():
    config = _cartesian_config()
    parent = _component(config, rel_sigma_km=0.5)
    assert mixture.split_components(Mixture.of(parent), 400.0, config) is parent


def test_merging_keeps_the_mixture_s_moments_and_pruning_renormalises():
    config = _cartesian_config()
    a, P, aug, coordinates = _component(config, rel_sigma_km=1.0)
    one_sigma = np.linalg.cholesky(P) @ np.full(13, 1 / np.sqrt(13))  # squared distance 1 in P
    near = (a + 0.3 * one_sigma, P, aug, coordinates)
    far = (a + 50.0 * one_sigma, P, aug, coordinates)
    mix = Mixture([(a, P, aug, coordinates), near, far], np.log([0.5, 0.3, 0.2]))
    merged = mix.merged(DEFAULT)
    assert len(merged.components) == 2
    for got, want in zip(merged.moments(config), mix.moments(config)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    tiny = Mixture(mix.components, np.log([1.0 - 2e-7, 1e-7, 1e-7])).pruned(DEFAULT)
    assert len(tiny.components) == 1 and tiny.log_w[0] == 0.0


def _with(preset: str, **handover) -> Scenario:
    d = get_preset(preset).model_dump()
    d["estimator"]["handover"].update(handover)
    return Scenario.model_validate(d)


def test_split_passes_keep_a_filter_consistent_through_an_ambiguous_pass():
    """vesta-j2, seed 1, trial 292: after a 28.6 km pass with 5.7 km of relative-position
    uncertainty the one-Gaussian filter takes the wrong side (second-half NEES/12 about 1e7);
    the split filter carries both sides until the next pass decides, and stays consistent."""
    plain = run_trial(_with("vesta-j2", split_passes=False, split_bank_passes=False, split_keep_modes=False), 292, seed=1)
    split = run_trial(_with("vesta-j2", split_passes=True, split_bank_passes=False, split_keep_modes=False), 292, seed=1)
    half = plain.nees.size // 2
    assert np.mean(plain.nees[half:]) / 12 > 1e3
    assert np.mean(split.nees[half:]) / 12 < 3 and np.max(split.nees) / 12 < 50
    onboard = split.stages_json()["handover"]
    assert abs(onboard["crlb_z"][0]) < 5 and abs(split.crlb_z[0]) < 5


def test_the_bank_hands_over_before_a_pass_it_cannot_take_as_one_gaussian():
    """vesta-j2j3, seed 1, trial 116: the bank takes a close pass as one Gaussian and the
    hand-over's batch fit lands in the wrong minimum (second-half NEES/12 about 7e5, with the
    split passes too); with ``split_bank_passes`` the bank hands over just before that pass,
    the augmented filter splits there, and the trial ends consistent."""
    split = run_trial(_with("vesta-j2j3", split_passes=True, split_bank_passes=False, split_keep_modes=False), 116, seed=1)
    early = run_trial(_with("vesta-j2j3", split_passes=True, split_bank_passes=True, split_keep_modes=False), 116,
                      seed=1)
    half = split.nees.size // 2
    assert np.mean(split.nees[half:]) / 12 > 1e3
    assert early.handover_step < split.handover_step
    assert np.mean(early.nees[half:]) / 12 < 3 and np.all(np.abs(early.crlb_z) < 5)


def test_the_bank_s_look_ahead_uses_the_next_range():
    """``_split_pass_ahead``: the same fused Gaussian is handed over before a measurement at a
    short range and not before one at a long range (the ratio goes as 1 / range)."""
    config = _cartesian_config()
    a, P, _, _ = _component(config, rel_sigma_km=2.0)
    ratio_at_1km, _ = mixture.curvature_ratio(a, P, 1.0, float(config.R[0, 0]))
    far = 2.0 * ratio_at_1km / DEFAULT.threshold  # km: where the ratio is half the threshold
    assert mixture.split_pass_ahead(a[:12], P[:12, :12], np.array([1.0, 0.0]), config)
    assert not mixture.split_pass_ahead(a[:12], P[:12, :12], np.array([far, 0.0]), config)


def test_split_passes_change_nothing_where_no_component_needs_a_split(monkeypatch):
    """With the threshold out of reach the option only measures each component's curvature:
    the run equals the run without it, bit for bit (and so does keeping the modes, which acts
    only on a mixture)."""
    d = small_scenario(steps=30, count=20).model_dump()
    d["estimator"]["handover"]["passes"] = {"kind": "single"}
    s = Scenario.model_validate(d)
    d["estimator"]["handover"]["passes"] = {"kind": "split", "threshold": 1e300, "bank_hands_over": False,
                                            "weights": "innovation-fit"}
    plain = run_trial(s, 0, seed=2)
    measured = []
    real = mixture._relative_covariance  # each component's curvature, measured once per step
    monkeypatch.setattr(mixture, "_relative_covariance", lambda *a: measured.append(1) or real(*a))
    split = run_trial(Scenario.model_validate(d), 0, seed=2)
    assert plain.handover_step > 0 and len(measured) == s.steps - plain.handover_step
    for key, v in plain.to_arrays().items():
        assert np.array_equal(v, split.to_arrays()[key], equal_nan=v.dtype.kind == "f"), key


def test_the_mode_keeping_weights_are_the_likelihood_without_its_volume_term():
    """``mixture.fit_loglik`` (``split_keep_modes``) is log N(e; 0, S) less its -0.5 log det S and
    constant: two components whose innovations fit equally well keep equal weights, where
    the Gaussian likelihood gives the one with the smaller predicted covariance more."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(5, 2, 2))
    S = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(2)
    e = rng.normal(size=(5, 2))
    full = ukf.gaussian_loglik(e, S)
    assert np.allclose(mixture.fit_loglik(e, S) - full, 0.5 * np.linalg.slogdet(S)[1] + np.log(2 * np.pi),
                       rtol=0, atol=1e-12)
    S_pair = np.array([np.eye(2), 4.0 * np.eye(2)])
    e_pair = np.array([[1.0, 0.0], [2.0, 0.0]])  # the same squared Mahalanobis distance, 1
    fit = mixture.fit_loglik(e_pair, S_pair)
    assert fit[0] == fit[1]
    gauss = ukf.gaussian_loglik(e_pair, S_pair)
    assert gauss[0] - gauss[1] == pytest.approx(np.log(4.0))  # the sharper one gains a factor 4


def test_keeping_the_modes_keeps_the_truth_s_side_until_a_pass_decides():
    """vesta-j2, seed 2, trial 138: with the Gaussian likelihood the mixture's weight drifts,
    over the far measurements after the step-28 pass, to the mirror-side components with the
    smaller predicted covariance, and the truth's side is gone before the next pass (second-half
    NEES/12 about 6e3); with ``split_keep_modes`` it is kept and the trial ends consistent."""
    drifted = run_trial(_with("vesta-j2", split_passes=True, split_bank_passes=True, split_keep_modes=False),
                        138, seed=2)
    kept = run_trial(_with("vesta-j2", split_passes=True, split_bank_passes=True, split_keep_modes=True),
                     138, seed=2)
    half = kept.nees.size // 2
    assert np.mean(drifted.nees[half:]) / 12 > 1e3
    assert np.mean(kept.nees[half:]) / 12 < 3 and np.max(kept.nees) / 12 < 10
    assert abs(kept.stages_json()["handover"]["crlb_z"][0]) < 5 and abs(kept.crlb_z[0]) < 5


def test_a_mixture_of_several_components_is_not_re_started_from_a_fit(monkeypatch):
    """vesta-j2j3, seed 1, trial 116: with the split passes and the bank's hand-over the pass
    check tests the mixture's moments even while it holds both sides of a pass. With
    ``split_keep_modes`` the check runs only while the filter is one component (here, after the
    hand-over it never is again: the modes are kept to the end), and the trial ends consistent."""
    real = checks.pass_check

    def sizes_checked(keep: bool):
        checked = []
        monkeypatch.setattr(checks, "pass_check", lambda series, k, handed, *a: checked.append(
            len(Mixture.of(handed).components)) or real(series, k, handed, *a))
        trial = run_trial(_with("vesta-j2j3", split_passes=True, split_bank_passes=True, split_keep_modes=keep),
                          116, seed=1)
        return checked, trial

    checked_any, _ = sizes_checked(False)
    checked_kept, kept = sizes_checked(True)
    assert max(checked_any) > 1 and all(n == 1 for n in checked_kept)
    half = kept.nees.size // 2
    assert np.mean(kept.nees[half:]) / 12 < 3 and np.all(np.abs(kept.crlb_z) < 5)


def test_a_hand_over_before_a_pass_that_diverges_at_once_gives_the_pass_back_to_the_bank():
    """The service tests' short vesta-j2 run (10 steps, 12 grid values), seed 2, trial 1: the
    bank would hand over before a pass at step 1, with J still spread over the whole grid
    (sigma_J about 200 % of J), and that Gaussian over J makes the augmented filter's state
    non-finite at step 2. The bank takes step 2 instead, from its own state, and the trial
    then runs exactly as it does without the early hand-over."""
    d = small_scenario(steps=10, count=12).model_dump()
    d["estimator"]["handover"].update(split_passes=True, split_bank_passes=False, split_keep_modes=True)
    without = run_trial(Scenario.model_validate(d), 1, seed=2)
    d["estimator"]["handover"]["split_bank_passes"] = True
    early = run_trial(Scenario.model_validate(d), 1, seed=2)
    assert early.stages_json()["bank"]["lookahead_reverted"] == 1
    assert early.handover_step == without.handover_step > 1
    for key in ("nees", "x_est", "P_diag", "J_est", "sigma_J", "nis", "J_final"):
        assert np.array_equal(getattr(early, key), getattr(without, key), equal_nan=True), key


def test_a_child_with_a_non_finite_prediction_is_dropped():
    """The load test's short vesta-j2 run (10 steps, 12 grid values), seed 1017, trial 1: the
    bank hands over before a pass at step 2 and the pass splits the filter into 19 children;
    one of them keeps a finite state but predicts a non-finite measurement. It is dropped, as
    a child that leaves the bound orbits is, so the mixture's NIS stays finite (a NaN NIS
    made the service's aggregation refuse the job)."""
    d = small_scenario(steps=10, count=12).model_dump()
    d["estimator"]["handover"].update(split_passes=True, split_bank_passes=True, split_keep_modes=True)
    trial = run_trial(Scenario.model_validate(d), 1, seed=1017)
    assert trial.handover_step == 2 and trial.repairs > 0
    assert np.all(np.isfinite(trial.nis)) and np.all(np.isfinite(trial.nees))
