"""Verdicts on campaigns: the consistency target, paired comparisons, and the clauses of the
pre-registered decision rules (docs/method.md, "The evaluation protocol"; issue 24, item 4).

:mod:`liaison.protocol` judges one trial and summarises one campaign; this module judges a
campaign against a target and two campaigns against each other. Everything here reads the
results JSON of :func:`liaison.metrics.aggregate` (``results["summary"]``,
``results["trials"]``), so the report (``scripts/report.py``, over its committed data), the service's compare
page (``GET /api/protocol/paired``) and a notebook get the same answers from the same code.

Consistency target
    ANEES/12 over the ``crlb5`` trials in :data:`CONSISTENCY_BAND` ([0.85, 1.15]), with at
    most :data:`CRLB5_FAILURE_FRACTION` (1 %) of the trials failing ``crlb5`` (issue 7,
    item 4). The band is a fixed design choice, not a confidence band: a consistent filter's
    ANEES/12 is 1 and, over 300 trials, moves by a few per cent.
Paired comparisons
    Two arms run on the same seed see the same trials (the same truth and noise draws,
    :func:`liaison.simulate.trial_rng`), so their per-trial verdicts are paired: the exact
    McNemar test (a two-sided binomial test on the discordant pairs, McNemar 1947; exact
    form as in Fagerland, Lydersen & Laake 2013), Holm's step-down correction over a family
    of such tests (Holm 1979), and a paired bootstrap interval of the ratio of two
    efficiencies (trials resampled together; percentile interval, Efron & Tibshirani 1993).
    Wilson intervals of single rates are :func:`liaison.protocol.wilson_interval`.
"""

from __future__ import annotations

import numpy as np

from liaison import metrics, protocol, selfcheck

CONSISTENCY_BAND = (0.85, 1.15)  # ANEES/12 of a consistent filter: 1 (issue 7, item 4)
CRLB5_FAILURE_FRACTION = 0.01  # at most 1 % of the trials may fail crlb5
DIVERGENT_NEES = 10.0  # a trial whose second-half mean NEES/12 exceeds this is divergent
SIGNIFICANCE = 0.05  # the decision rules' "lower at p < 0.05"
BOOTSTRAP_SAMPLES = 2000


# --- the consistency target -----------------------------------------------------------------

def in_band(value: float | None) -> bool:
    """ANEES/12 (None: no trial to average) in :data:`CONSISTENCY_BAND`, edges included."""
    lo, hi = CONSISTENCY_BAND
    return value is not None and lo <= value <= hi


def target_met(value: float | None, crlb5_failures: int, n: int) -> bool:
    """The consistency target: ANEES/12 over the crlb5 trials in the band, with at most 1 % of
    the ``n`` trials failing crlb5."""
    return in_band(value) and crlb5_failures <= CRLB5_FAILURE_FRACTION * n


def no_farther_from_one(value: float | None, reference: float | None) -> bool:
    """ANEES/12 in the band, or no farther from 1 (in |log|) than the reference's. With a
    missing value: true when only the reference's is missing."""
    if value is None or reference is None:
        return value is not None
    return bool(in_band(value) or abs(np.log(value)) <= abs(np.log(reference)))


def closer_to_one(value: float | None, reference: float | None) -> bool:
    """ANEES/12 strictly closer to 1 (in absolute difference) than the reference's."""
    return None not in (value, reference) and abs(value - 1) < abs(reference - 1)


def consistency(summary: dict) -> tuple[float | None, int]:
    """(ANEES/12 over the crlb5 trials, the number of crlb5 failures) of a results summary."""
    st = summary["statistics"]["crlb5"]
    return (st["anees_second_half_per_dof"] if st else None), len(summary["criteria"]["crlb5"]["outliers"])


def summary_target_met(summary: dict, n: int) -> bool:
    """:func:`target_met` on a results summary (the final answer's crlb5 set) of ``n`` trials."""
    return target_met(*consistency(summary), n)


# --- the onboard filter's consistency, from a pipeline's stages --------------------------------

def onboard_z(trial: dict) -> np.ndarray:
    """(nJ,) a trial record's onboard J error in bound sigmas (:func:`liaison.protocol.crlb_z`):
    the hand-over stage's J, or the bank's when the trial never handed over."""
    stage = trial["stages"].get("handover", trial["stages"]["bank"])
    return protocol.crlb_z(stage["J"], trial["J_true"], trial["crlb_sigma_J"])


def onboard_window_means(results: dict) -> dict[int, float]:
    """{trial index: its NEES over the second half of the steps, / 12} over the trials whose
    onboard J (:func:`onboard_z`) is within 5 bound sigmas (the window of
    :func:`liaison.metrics.second_half_anees`)."""
    out = {}
    for t in results["trials"]:
        if np.all(np.abs(onboard_z(t)) <= protocol.CRLB_SIGMAS):
            out[t["index"]] = metrics.second_half_mean_nees(t["nees"]) / float(protocol.NEES_DOF)
    return out


def onboard_anees(results: dict) -> float | None:
    """The consistency target's ANEES/12 of a pipeline's onboard stages: the mean of
    :func:`onboard_window_means` (None when no trial is within 5 bound sigmas)."""
    means = onboard_window_means(results)
    return float(np.mean(list(means.values()))) if means else None


def divergent_trials(results: dict, threshold: float = DIVERGENT_NEES) -> list[int]:
    """Indices of the trials counted by :func:`onboard_anees` whose second-half mean NEES/12
    exceeds ``threshold``."""
    return [i for i, m in onboard_window_means(results).items() if m > threshold]


def trial_counts(results: dict, stage: str | None = None, drop=()) -> tuple[int, int, int]:
    """(converged, crlb5 failures, catastrophic) over a campaign's trials, leaving out the
    indices ``drop``. ``stage`` (e.g. "handover") judges that stage's J instead of J_final
    (the onboard verdict of a pipeline: the smoother runs after the filter and changes only
    J_final): converged = the nees verdict and every |z| <= 5, catastrophic = any |z| > 10
    (a missing bound is not catastrophic here; it fails crlb5)."""
    conv = fails = cat = 0
    for t in results["trials"]:
        if t["index"] in drop:
            continue
        J = t["J_final"] if stage is None else t["stages"][stage]["J"]
        z = np.abs(protocol.crlb_z(J, t["J_true"], t["crlb_sigma_J"]))
        within = bool(np.all(z <= protocol.CRLB_SIGMAS)) if stage else t["criteria"]["crlb5"]["pass"]
        conv += (t["criteria"]["nees"]["pass"] and within) if stage else t["criteria"]["converged"]["pass"]
        fails += not within
        cat += bool(np.any(z > protocol.CATASTROPHIC_Z))
    return conv, fails, cat


def no_worse_counts(onboard, onboard_ref, pipeline, pipeline_ref) -> tuple[bool, str]:
    """The batch-start rules' clause on :func:`trial_counts` tuples: the onboard stages converge
    on at least as many trials as the reference's with no more crlb5 failures and no more
    catastrophic trials, and the pipeline converges on at least as many with no more
    catastrophic ones. Returns (holds, the counts in words)."""
    (ca, fa, xa), (cb, fb, xb), (pa, _, ya), (pb, _, yb) = onboard, onboard_ref, pipeline, pipeline_ref
    return (ca >= cb and fa <= fb and xa <= xb and pa >= pb and ya <= yb,
            f"onboard converged {ca} against {cb}, crlb5 failures {fa} against {fb}, catastrophic {xa} against {xb}; "
            f"pipeline converged {pa} against {pb}, catastrophic {ya} against {yb}")


def heldout_rule(candidate: dict, reference: dict, consistency: bool = True) -> dict:
    """One preset's clause of the held-out decision rules (docs/method.md: "Batch start",
    "Pass check", "Split passes", "Keeping the modes"), on two pipelines' results JSON run on
    the same seed and trials.

    The counts (:func:`no_worse_counts`): the candidate's onboard stages (the hand-over
    stage's J) converge on at least as many trials as the reference's, with no more crlb5
    failures and no more catastrophic trials, and its pipeline converges on at least as many
    with no more catastrophic ones. With ``consistency`` (the warm start's rule and the ones
    after it), also the onboard ANEES/12 (:func:`onboard_anees`) in the band or no farther
    from 1 than the reference's (:func:`no_farther_from_one`).

    Returns ``passes``, ``counts_hold``, ``consistent``, ``words`` (the counts in words),
    ``anees`` and ``anees_reference``.
    """
    counts_hold, words = no_worse_counts(trial_counts(candidate, stage="handover"),
                                         trial_counts(reference, stage="handover"),
                                         trial_counts(candidate), trial_counts(reference))
    va, vb = onboard_anees(candidate), onboard_anees(reference)
    consistent = no_farther_from_one(va, vb)
    return {"passes": counts_hold and (consistent or not consistency), "counts_hold": counts_hold,
            "consistent": consistent, "words": words, "anees": va, "anees_reference": vb}


# --- paired comparisons ------------------------------------------------------------------------

def trial_verdicts(results: dict, criterion: str = protocol.HEADLINE) -> np.ndarray:
    """(n,) bool: each trial's verdict on ``criterion``, in the order of ``results["trials"]``."""
    return np.array([t["criteria"][criterion]["pass"] for t in results["trials"]], bool)


def mcnemar(a: np.ndarray, b: np.ndarray) -> dict:
    """Exact McNemar test on paired verdicts a, b : (n,) bool (two-sided binomial test of the
    discordant pairs against 1/2). Returns ``a_only`` (a passes, b fails), ``b_only`` and
    ``p`` (1 when no pair is discordant)."""
    from scipy.stats import binomtest  # imported late: scipy.stats adds ~1 s to importing the service

    n01, n10 = int(np.sum(~a & b)), int(np.sum(a & ~b))
    p = binomtest(n01, n01 + n10, 0.5).pvalue if n01 + n10 else 1.0
    return {"a_only": n10, "b_only": n01, "p": float(p)}


def holm(pvalues: list[float]) -> list[float]:
    """Holm-Bonferroni adjusted p-values (Holm 1979, step-down), in the input order."""
    order = np.argsort(pvalues)
    m = len(pvalues)
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        adj[i] = running
    return adj.tolist()


def crlb_z_matrix(results: dict) -> np.ndarray:
    """(n, nJ) every trial's final J error in bound sigmas (NaN where the bound is missing)."""
    return np.array([[np.nan if v is None else v for v in t["crlb_z"]] for t in results["trials"]], float)


def efficiency_ratio_ci(za: np.ndarray, zb: np.ndarray, seed: int = 0,
                        n_boot: int = BOOTSTRAP_SAMPLES) -> list[tuple[float, float, float]]:
    """Per coefficient: RMS(z_b) / RMS(z_a) over the trials where both are finite, with a
    paired bootstrap 95 % percentile interval (trials resampled together).

    za, zb : (n, nJ) paired trial-matched errors (:func:`crlb_z_matrix`), same trial order
    Returns [(ratio, low, high)] per coefficient; below 1 means b is closer to the bound.
    """
    rng = np.random.default_rng(seed)
    ok = np.all(np.isfinite(za) & np.isfinite(zb), axis=1)
    za, zb = za[ok], zb[ok]
    n = len(za)
    out = []
    for c in range(za.shape[1]):
        ratio = np.sqrt(np.mean(zb[:, c] ** 2) / np.mean(za[:, c] ** 2))
        idx = rng.integers(0, n, size=(n_boot, n))
        boot = np.sqrt(np.mean(zb[idx, c] ** 2, axis=1) / np.mean(za[idx, c] ** 2, axis=1))
        out.append((float(ratio), float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975))))
    return out


def pairing(a: dict, b: dict) -> tuple[bool, str]:
    """Are two campaigns' trials paired? They are when both ran on the same seed, over the same
    trial indices, and every trial has the same truth in both (its initial true anomalies and
    true J): then trial i of one and trial i of the other saw the same draws. Returns
    (paired, the reason in words when not)."""
    if a.get("seed") != b.get("seed"):
        return False, f"different seeds ({a.get('seed')} and {b.get('seed')}): the trials are not the same"
    ia, ib = [t["index"] for t in a["trials"]], [t["index"] for t in b["trials"]]
    if ia != ib:
        return False, f"different trials ({len(ia)} and {len(ib)} trials, not the same indices)"
    for ta, tb in zip(a["trials"], b["trials"]):
        if ta.get("nu0_deg") != tb.get("nu0_deg") or ta["J_true"] != tb["J_true"]:
            return False, (f"same seed, but trial {ta['index']} has a different truth in each (different bodies, "
                           "orbits or measurement settings)")
    return True, ""


def paired_verdict(a: dict, b: dict, criterion: str = protocol.HEADLINE) -> dict:
    """Two campaigns' results JSON compared trial by trial on ``criterion``.

    Returns ``paired``, ``reason`` (why not, when not), the seeds and trial counts, and when
    paired: ``both``, ``neither``, ``a_only``, ``b_only`` (trials passing in both, neither,
    only a, only b), the exact McNemar ``p`` and the rates of a and b.
    """
    paired, reason = pairing(a, b)
    out = {"criterion": criterion, "paired": paired, "reason": reason, "seed_a": a.get("seed"),
           "seed_b": b.get("seed"), "n_a": len(a["trials"]), "n_b": len(b["trials"])}
    if not paired:
        return out
    va, vb = trial_verdicts(a, criterion), trial_verdicts(b, criterion)
    out.update(mcnemar(va, vb), both=int(np.sum(va & vb)), neither=int(np.sum(~va & ~vb)),
               rate_a=float(va.mean()) if va.size else None, rate_b=float(vb.mean()) if vb.size else None)
    return out


def thresholds() -> dict:
    """The protocol's and the target's fixed numbers, for a client to show (never to re-derive)."""
    return {"criteria": list(protocol.CRITERIA), "headline": protocol.HEADLINE,
            "crlb_sigmas": protocol.CRLB_SIGMAS, "catastrophic_z": protocol.CATASTROPHIC_Z,
            "nees_dof": protocol.NEES_DOF, "nees_window_threshold": protocol.NEES_WINDOW_THRESHOLD,
            "nis_dof": protocol.NIS_DOF, "nis_false_alarm": protocol.NIS_FALSE_ALARM,
            "interval_probability": protocol.INTERVAL_PROBABILITY,
            "consistency_band": list(CONSISTENCY_BAND), "crlb5_failure_fraction": CRLB5_FAILURE_FRACTION,
            "divergent_nees": DIVERGENT_NEES, "significance": SIGNIFICANCE,
            "self_check": selfcheck.DEFAULT.to_json()}
