"""The augmented filter as a Gaussian sum, where a pass makes the range too curved for one
Gaussian (``handover.passes`` "split"; docs/method.md, "Split passes" and "Keeping the modes").

Before a measurement whose range is far from linear over a component, the component is
split along its most uncertain relative-position direction (:func:`split_components`);
each component is an augmented filter of its own (:mod:`liaison.estimator.gaussian`); the
measurements weigh them (:func:`step`); close components are merged and light ones pruned.
The estimate is the mixture's mean and covariance. Units: km, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liaison import mmae, ukf
from liaison.errors import DivergenceError
from liaison.estimator import _small, gaussian
from liaison.estimator.gaussian import as_handed, cartesian, squared_distance
from liaison.estimator.settings import FilterConfig
from liaison.scenario import SplitPasses


@dataclass
class Mixture:
    """The augmented filter as a Gaussian sum (``handover.passes`` "split").

    components : ``handed`` tuples (a, P, AugmentedConfig, coordinates), each an augmented
    UKF of its own;  log_w : (C,) their normalised log-weights. The weights follow each
    component's innovation likelihood, as the bank's do (:func:`liaison.mmae.bayes_update`),
    and the estimate is the mixture's mean and covariance (docs/method.md, "Split passes")."""

    components: list
    log_w: np.ndarray

    @classmethod
    def of(cls, handed) -> "Mixture":
        return handed if isinstance(handed, Mixture) else cls([handed], np.zeros(1))

    def pruned(self, split: SplitPasses) -> "Mixture":
        """Components of weight below ``split.prune_weight`` dropped, at most ``split.max_components``
        kept, renormalised."""
        order = np.argsort(-self.log_w)[:split.max_components]
        keep = [i for i in order if self.log_w[i] >= np.log(split.prune_weight)] or [int(order[0])]
        log_w = self.log_w[keep]
        return Mixture([self.components[i] for i in keep], log_w - np.logaddexp.reduce(log_w))

    def merged(self, split: SplitPasses) -> "Mixture":
        """Components within ``split.merge_distance2`` of a heavier one (in its covariance, same
        coordinates) merged into it, moment-preserving."""
        if len(self.components) == 1:
            return self
        groups = self._groups(split.merge_distance2)
        if len(groups) == len(self.components):
            return self
        components, log_w = [], []
        for g in groups:
            lw = self.log_w[g]
            total = np.logaddexp.reduce(lw)
            first = self.components[g[0]]
            if len(g) > 1:
                a, P = mixture_moments(np.exp(lw - total), [self.components[i][:2] for i in g])
                first = (a, P, first[2], first[3])
            components.append(first)
            log_w.append(total)
        return Mixture(components, np.array(log_w))

    def _groups(self, limit) -> list:
        """The merge's groups of component indices: the components taken heaviest first, each
        joins the first group (its first component the reference, same coordinates) within
        ``limit`` of it, :func:`squared_distance` (a - a_r)^T P_r^-1 (a - a_r), else starts one."""
        comps = self.components
        A, Ps = np.array([c[0] for c in comps]), np.array([c[1] for c in comps])
        coordinates = [c[3] for c in comps]
        groups = []
        for i in np.argsort(-self.log_w):
            same = [g for g in groups if coordinates[g[0]] == coordinates[i]]
            j = _first_within(A[i], A, Ps, [g[0] for g in same], limit) if same else None
            if j is None:
                groups.append([i])
            else:
                same[j].append(i)
        return groups

    def moments(self, config: FilterConfig):
        """The mixture's Cartesian mean (12 + nJ,) and covariance (12 + nJ, 12 + nJ)."""
        if len(self.components) == 1:
            return cartesian(self.components[0], config)
        return mixture_moments(np.exp(self.log_w), [cartesian(c, config) for c in self.components])


DOT_SLACK = 1e-12  # of sum |d_i x_i|: far above the gap between two summation orders of d . x (2 n eps of it)


def _first_within(a, A, Ps, refs, limit):
    """The first position j in ``refs`` (component indices into A (C, n), Ps (C, n, n)) with
    squared_distance(a - A[r], Ps[r]) < limit, or None. The distances come from one stacked
    solve (the same LAPACK solve of each as np.linalg.solve of one; one by one when a
    covariance is singular, its distance then inf); each d . x is summed in one vectorised
    pass, and only where that sum lies within DOT_SLACK sum |d_i x_i| of the limit is the
    comparison made on squared_distance's own float(d @ x): two summation orders of a dot
    product differ by at most 2 n eps sum |d_i x_i|, so every comparison comes out as
    squared_distance's does."""
    d = a - A[refs]
    try:
        x = _small.solve_stacked(Ps[refs], d)
    except np.linalg.LinAlgError:
        for j, r in enumerate(refs):
            if squared_distance(a - A[r], Ps[r]) < limit:
                return j
        return None
    terms = d * x
    approx = terms.sum(axis=1)
    slack = DOT_SLACK * np.abs(terms).sum(axis=1) + 1e-290
    for j in np.flatnonzero(approx - slack < limit):  # the others are surely not within (NaN: not either)
        if approx[j] + slack[j] < limit or float(d[j] @ x[j]) < limit:
            return int(j)
    return None


def split_pass_ahead(x_f, P_f, z_next, config: FilterConfig) -> bool:
    """Whether the bank hands over before the next measurement because its range is too curved
    over the bank's fused Gaussian (x_f (12,), P_f (12, 12)) for one Gaussian
    (``handover.passes.bank_hands_over``): the augmented filter can be split there
    (:func:`split_components`), the bank cannot."""
    threshold = config.handover.split.threshold
    if not 0.0 > threshold and not _may_exceed(_relative_covariance(P_f)[1], float(z_next[0]),
                                               float(config.R[0, 0]), threshold):
        return False
    return curvature_ratio(x_f, P_f, float(z_next[0]), float(config.R[0, 0]))[0] > threshold


def split_components(mix: Mixture, range_km: float, config: FilterConfig):
    """Split each component whose coming range measurement is too curved for one Gaussian.

    Near a pass the range is quadratic across the line of sight: a relative position
    uncertain by sigma along u moves the range by about sigma^2 / (2 rho), and when that is
    many range noise sigmas the posterior has two modes, one each side (on vesta-j2 seed-1
    trial 292 the filter took the wrong side of a 28.6 km pass, with 5.7 km of relative
    uncertainty: NEES/12 from 4 to 1.4e3 in one step). A component whose ratio
    (:func:`curvature_ratio`) exceeds ``handover.passes.threshold`` is replaced by a Gaussian sum
    along that direction (:func:`split_weights`), so that each child's ratio is about the
    threshold; the measurements then weigh the children. range_km : the coming measured
    range. Returns the mixture, or its one component when nothing was split."""
    split = config.handover.split
    components, log_w = [], []
    count = len(mix.components)
    range_variance = float(config.R[0, 0])
    never_at_zero = not 0.0 > split.threshold  # a ratio of 0 (no spread along v) does not split
    for i in np.argsort(-mix.log_w):  # the heaviest first, while there is room
        c, lw = mix.components[i], mix.log_w[i]
        a, P = cartesian(c, config)
        P_rel, bound = _relative_covariance(P)
        if never_at_zero and not _may_exceed(bound, range_km, range_variance, split.threshold):
            components.append(c)  # what split_weights says of every ratio up to the bound's, or of 0
            log_w.append(lw)
            continue
        lam, U = _small.eigh(P_rel)  # np.linalg.eigh's bits
        if never_at_zero and not _ratio(lam[-1], range_km, range_variance) > split.threshold:
            components.append(c)  # what split_weights says of this ratio, or of 0, without v
            log_w.append(lw)
            continue
        ratio, v = _direction(a, P, lam, U, range_km, range_variance)
        parts = split_weights(ratio, split, split.max_components - count + 1)
        if parts is None:
            components.append(c)
            log_w.append(lw)
            continue
        count += parts[0].size - 1
        offsets, weights, spread = parts
        P_child = P - (1.0 - spread ** 2) * np.outer(v, v)
        for m, w in zip(offsets, weights):
            with np.errstate(over="ignore", invalid="ignore"):  # (a child off the bound orbits stays Cartesian)
                components.append(as_handed(a + m * v, P_child, c[2], config))
            log_w.append(lw + np.log(w))
    if len(components) == 1:
        return components[0]
    return Mixture(components, np.array(log_w))


def curvature_ratio(a, P, range_km: float, range_variance: float):
    """How far the range is from linear over a component: lambda / (2 rho sigma_R), with lambda
    the largest eigenvalue (km^2) of the relative-position covariance, rho the measured range
    (km) and sigma_R the range noise (km). Returns (ratio, v): v (12 + nJ,) the state direction
    of one sigma along that eigenvector u of the relative position, v = P h / sqrt(h^T P h)
    with h^T a = u . (r1 - r2)."""
    lam, U = _relative_eigh(P)
    return _direction(a, P, lam, U, range_km, range_variance)


def _relative_eigh(P):
    """The eigenvalues (3,) and eigenvectors (3, 3) of the relative-position covariance in P."""
    return _small.eigh(_relative_covariance(P)[0])  # np.linalg.eigh's bits


def _relative_covariance(P):
    """The relative-position covariance P_rel (3, 3) = P11 + P22 - P12 - P21 in P (summed in
    that order), and a bound on its eigenvalues: its largest absolute row sum (Gershgorin),
    NaN when P_rel is not finite. Compiled when Numba is there (the same sums)."""
    if _relative_kernel is not None and isinstance(P, np.ndarray) and P.dtype == np.float64:
        return _relative_kernel(P)
    P_rel = P[0:3, 0:3] + P[6:9, 6:9] - P[0:3, 6:9] - P[6:9, 0:3]
    bound = float(np.abs(P_rel).sum(axis=1).max())
    return P_rel, bound if np.isfinite(P_rel).all() else float("nan")


_relative_kernel = (gaussian.augmented._augmented_kernels.relative_covariance
                    if gaussian.augmented._augmented_kernels.AVAILABLE else None)
BOUND_MARGIN = 1.0 + 1e-6  # far above LAPACK's eigenvalue round-off (some n eps of the norm) and the sums'


def _may_exceed(bound, range_km, range_variance, threshold) -> bool:
    """Whether a ratio (:func:`_ratio`) of P_rel's largest computed eigenvalue can exceed
    ``threshold``, given the eigenvalue bound of :func:`_relative_covariance`. The computed
    eigenvalues of the symmetric P_rel are those of P_rel + E with |E| some n eps |P_rel|
    (backward stable LAPACK), so none exceeds the bound times :data:`BOUND_MARGIN`, and the
    ratio is monotone in the eigenvalue: False means the eigen-decomposition would not split
    (it is then not computed). A NaN bound says True (the decomposition decides, as before)."""
    return not _ratio(bound * BOUND_MARGIN, range_km, range_variance) <= threshold


def _ratio(lam_max, range_km, range_variance) -> float:
    """:func:`curvature_ratio`'s ratio from the largest eigenvalue lam_max, when v has a spread."""
    return float(lam_max / (2.0 * max(range_km, 1e-9) * np.sqrt(range_variance)))


def _direction(a, P, lam, U, range_km, range_variance):
    """:func:`curvature_ratio` from the relative position's eigen-decomposition lam, U."""
    h = np.zeros(a.size)
    h[0:3], h[6:9] = U[:, -1], -U[:, -1]
    Ph = P @ h
    variance = float(h @ Ph)
    if not variance > 0:
        return 0.0, Ph
    return _ratio(lam[-1], range_km, range_variance), Ph / np.sqrt(variance)


def split_weights(ratio: float, split: SplitPasses = SplitPasses(), max_children: int | None = None):
    """A unit Gaussian as a sum of narrower ones on a line: offsets (M,), weights (M,), spread.

    Each child has sigma ``spread`` = sqrt(split.threshold / ratio), so that its curvature
    ratio (which goes as the variance) is about the threshold, kept within [split.min_spread,
    split.max_spread]. The offsets lie evenly over +-3 sqrt(1 - spread^2), at most 1.5 spread
    apart, with the weights of N(0, 1 - spread^2) there, normalised, and are scaled so the sum
    has mean 0 and variance 1 exactly. ``max_children``: at most that many, wider to keep the
    spacing. Returns None at or below the threshold, or when fewer than 3 children would fit."""
    if not ratio > split.threshold:
        return None
    spread = min(split.max_spread, max(split.min_spread, np.sqrt(split.threshold / ratio)))
    n = int(np.ceil(2.0 * np.sqrt(1.0 - spread ** 2) / spread))  # 2n + 1 children, 1.5 spread apart over +-3 width
    if max_children is not None and 2 * n + 1 > max_children:  # fewer, wider children: the same spacing rule
        n = (max_children - 1) // 2
        if n < 1:
            return None
        spread = max(spread, 2.0 / np.sqrt(4.0 + n * n))
    width = np.sqrt(1.0 - spread ** 2)
    offsets = np.linspace(-3.0 * width, 3.0 * width, 2 * n + 1)
    weights = np.exp(-0.5 * (offsets / width) ** 2)
    weights /= weights.sum()
    offsets *= width / np.sqrt(weights @ offsets ** 2)
    return offsets, weights, spread


def mixture_moments(w, moments):
    """:func:`liaison.mmae.mixture_moments` of a list of C (mean (n,), covariance (n, n)), symmetrised."""
    a, P = mmae.mixture_moments(w, np.array([m[0] for m in moments]), np.array([m[1] for m in moments]))
    return a, 0.5 * (P + P.T)

@dataclass(frozen=True)
class MixtureStep:
    """What one step of a mixture gives: the mixture after weighing, merging and pruning,
    its Cartesian moments a_c (n,), P_c (n, n), the NIS and innovation (2,) of its
    prior-weighted predicted measurement, whether its heaviest prior component was gated, and
    the repairs (components dropped as non-finite, plus their covariance repairs)."""

    mixture: Mixture
    a_c: np.ndarray
    P_c: np.ndarray
    nis: float
    innovation: np.ndarray
    gated: bool
    repairs: int


def step(mix: Mixture, k, t_start, dt, Q, z, config: FilterConfig) -> MixtureStep:
    """Every component advances (:func:`liaison.estimator.gaussian.advance`), the weights take
    each one's innovation likelihood (:func:`fit_loglik` with ``handover.passes.weights`` "innovation-fit",
    else the Gaussian one), and the mixture is merged and pruned. A component that leaves the
    bound orbits or loses its covariance is dropped, as the bank drops hypotheses; when every
    one is, :class:`DivergenceError` (its ``repairs``: how many were dropped)."""
    steps, log_w, dropped = [], [], 0
    with np.errstate(over="ignore", invalid="ignore"):  # a child far out may leave the bound orbits
        advanced = gaussian.advance_all(mix.components, k, t_start, dt, Q, z, config)
    for s, lw in zip(advanced, mix.log_w):
        if isinstance(s, Exception):  # np.linalg.LinAlgError, FloatingPointError (DivergenceError too)
            dropped += 1
        else:
            steps.append(s)
            log_w.append(lw)
    if not steps:
        err = DivergenceError(f"every component of the augmented filter diverged at step {k}")
        err.repairs = dropped
        raise err
    w_prior = np.exp(np.array(log_w) - np.logaddexp.reduce(log_w))
    repairs = dropped + sum(s[3] for s in steps)
    gated = bool(steps[int(np.argmax(w_prior))][2])
    posts = [s[1] for s in steps]
    e_i, S_i = np.array([p.innovation[0] for p in posts]), np.array([p.S[0] for p in posts])
    z_pred = np.array([p.z_pred[0] for p in posts])
    split = config.handover.split
    loglik = fit_loglik(e_i, S_i) if split.weights == "innovation-fit" else ukf.gaussian_loglik(e_i, S_i)
    loglik = np.where(np.isfinite(loglik), loglik, -np.inf) if np.any(np.isfinite(loglik)) else np.zeros(loglik.size)
    log_w = mmae.bayes_update(np.log(w_prior), loglik)
    nis, e = mmae.fused_innovation(w_prior, z_pred, S_i, np.asarray(z, float))
    merged = Mixture([s[0] for s in steps], log_w).merged(split).pruned(split)
    a_c, P_c = merged.moments(config)
    return MixtureStep(merged, a_c, P_c, nis, e, gated, repairs)


def fit_loglik(e, S):
    """The components' weights' log-likelihood with ``handover.passes.weights`` "innovation-fit": -0.5 e^T S^-1 e,
    e (C, 2), S (C, 2, 2) -> (C,). The Gaussian log-likelihood's 0.5 log det S is left out: far
    from a pass every component fits the data alike, and that term then moves the weight, step
    after step, to the components with the smallest predicted covariance (docs/method.md,
    "Keeping the modes")."""
    return -0.5 * np.einsum("ci,ci->c", e, np.linalg.solve(S, e[..., None])[..., 0])
