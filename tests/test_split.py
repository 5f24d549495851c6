"""The split passes (``estimator.handover.split_passes``): the augmented filter as a Gaussian
sum near close passes (docs/method.md, "Split passes")."""

import numpy as np
import pytest

from conftest import small_scenario
from liaison import estimate
from liaison.estimate import FilterConfig, Mixture, split_weights
from liaison.montecarlo import run_trial
from liaison.scenario import Scenario, get_preset


@pytest.mark.parametrize("ratio", [10.5, 40.0, 250.0, 1e4])
def test_split_weights_keep_a_unit_gaussian_s_mean_and_variance(ratio):
    offsets, weights, spread = split_weights(ratio)
    assert spread == pytest.approx(min(estimate.SPLIT_MAX_SPREAD, max(estimate.SPLIT_MIN_SPREAD,
                                                                       np.sqrt(estimate.SPLIT_THRESHOLD / ratio))))
    assert np.max(np.abs(offsets)) < 3.0  # every child within 3 sigma of the parent's mean
    assert np.all(weights > 0) and weights.sum() == pytest.approx(1.0, abs=1e-14)
    assert weights @ offsets == pytest.approx(0.0, abs=1e-14)
    assert spread ** 2 + weights @ offsets ** 2 == pytest.approx(1.0, abs=1e-14)
    assert np.allclose(weights, weights[::-1]) and offsets.size % 2 == 1
    if 1 / estimate.SPLIT_MAX_SPREAD ** 2 <= ratio / estimate.SPLIT_THRESHOLD <= 1 / estimate.SPLIT_MIN_SPREAD ** 2:
        assert ratio * spread ** 2 == pytest.approx(estimate.SPLIT_THRESHOLD)


def test_no_split_below_the_threshold():
    assert split_weights(estimate.SPLIT_THRESHOLD) is None and split_weights(0.0) is None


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
    aug = estimate._aug_config(config, config.handover)
    return (a, P, aug, "cartesian")


def test_a_split_keeps_the_component_s_mean_and_covariance():
    """The children of a split sum to their parent's Gaussian in its first two moments,
    and each child's curvature ratio is at the threshold."""
    config = _cartesian_config()
    parent = _component(config, rel_sigma_km=5.0)
    range_km = 20.0
    ratio, _ = estimate._curvature_ratio(parent[0], parent[1], range_km, float(config.R[0, 0]))
    assert ratio > estimate.SPLIT_THRESHOLD / estimate.SPLIT_MIN_SPREAD ** 2 * 0.1
    mix = estimate._split_components(Mixture.of(parent), range_km, config)
    assert isinstance(mix, Mixture) and len(mix.components) == split_weights(ratio)[0].size
    assert np.exp(mix.log_w).sum() == pytest.approx(1.0)
    a, P = mix.moments(config)
    np.testing.assert_allclose(a, parent[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(P, parent[1], rtol=0, atol=1e-12 * np.abs(parent[1]).max())
    for child in mix.components:
        r, _ = estimate._curvature_ratio(child[0], child[1], range_km, float(config.R[0, 0]))
        assert r <= max(estimate.SPLIT_THRESHOLD, ratio * estimate.SPLIT_MIN_SPREAD ** 2) * (1 + 1e-6)
        assert np.all(np.linalg.eigvalsh(child[1]) > 0)


def test_a_component_far_from_a_pass_is_not_split():
    config = _cartesian_config()
    parent = _component(config, rel_sigma_km=0.5)
    assert estimate._split_components(Mixture.of(parent), 400.0, config) is parent


def test_merging_keeps_the_mixture_s_moments_and_pruning_renormalises():
    config = _cartesian_config()
    a, P, aug, coordinates = _component(config, rel_sigma_km=1.0)
    one_sigma = np.linalg.cholesky(P) @ np.full(13, 1 / np.sqrt(13))  # squared distance 1 in P
    near = (a + 0.3 * one_sigma, P, aug, coordinates)
    far = (a + 50.0 * one_sigma, P, aug, coordinates)
    mix = Mixture([(a, P, aug, coordinates), near, far], np.log([0.5, 0.3, 0.2]))
    merged = mix.merged()
    assert len(merged.components) == 2
    for got, want in zip(merged.moments(config), mix.moments(config)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    tiny = Mixture(mix.components, np.log([1.0 - 2e-7, 1e-7, 1e-7])).pruned()
    assert len(tiny.components) == 1 and tiny.log_w[0] == 0.0


def _with(preset: str, **handover) -> Scenario:
    d = get_preset(preset).model_dump()
    d["estimator"]["handover"].update(handover)
    return Scenario.model_validate(d)


def test_split_passes_keep_a_filter_consistent_through_an_ambiguous_pass():
    """vesta-j2, seed 1, trial 292: after a 28.6 km pass with 5.7 km of relative-position
    uncertainty the one-Gaussian filter takes the wrong side (second-half NEES/12 about 1e7);
    the split filter carries both sides until the next pass decides, and stays consistent."""
    assert get_preset("vesta-j2").estimator.handover.split_passes is False  # tried, not the default
    plain = run_trial(get_preset("vesta-j2"), 292, seed=1)
    split = run_trial(_with("vesta-j2", split_passes=True), 292, seed=1)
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
    split = run_trial(_with("vesta-j2j3", split_passes=True), 116, seed=1)
    early = run_trial(_with("vesta-j2j3", split_passes=True, split_bank_passes=True), 116, seed=1)
    half = split.nees.size // 2
    assert np.mean(split.nees[half:]) / 12 > 1e3
    assert early.handover_step < split.handover_step
    assert np.mean(early.nees[half:]) / 12 < 3 and np.all(np.abs(early.crlb_z) < 5)


def test_the_bank_s_look_ahead_uses_the_next_range():
    """``_split_pass_ahead``: the same fused Gaussian is handed over before a measurement at a
    short range and not before one at a long range (the ratio goes as 1 / range)."""
    config = _cartesian_config()
    a, P, _, _ = _component(config, rel_sigma_km=2.0)
    ratio_at_1km, _ = estimate._curvature_ratio(a, P, 1.0, float(config.R[0, 0]))
    far = 2.0 * ratio_at_1km / estimate.SPLIT_THRESHOLD  # km: where the ratio is half the threshold
    assert estimate._split_pass_ahead(a[:12], P[:12, :12], np.array([1.0, 0.0]), config)
    assert not estimate._split_pass_ahead(a[:12], P[:12, :12], np.array([far, 0.0]), config)


def test_split_passes_change_nothing_where_no_component_needs_a_split(monkeypatch):
    """With the threshold out of reach the option only measures each component's curvature:
    the run equals the run without it, bit for bit."""
    s = small_scenario(steps=30, count=20)
    d = s.model_dump()
    d["estimator"]["handover"]["split_passes"] = True
    plain = run_trial(s, 0, seed=2)
    measured = []
    real = estimate._curvature_ratio
    monkeypatch.setattr(estimate, "_curvature_ratio", lambda *a: measured.append(1) or real(*a))
    monkeypatch.setattr(estimate, "SPLIT_THRESHOLD", np.inf)
    split = run_trial(Scenario.model_validate(d), 0, seed=2)
    assert plain.handover_step > 0 and len(measured) == s.steps - plain.handover_step
    for key, v in plain.to_arrays().items():
        assert np.array_equal(v, split.to_arrays()[key], equal_nan=v.dtype.kind == "f"), key
