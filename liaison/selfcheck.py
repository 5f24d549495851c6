"""The estimator's own judgement of a trial: when not to trust its answer (issue 25).

Every verdict of :mod:`liaison.protocol` but ``nis`` reads the truth; a user with real data
has none. :func:`self_check` reads only what such a user has, the measurements' residuals
and the stages' own answers and tests, and returns a :class:`SelfCheck`: a ``verdict``
("ok", or a word for what is wrong), its ``reasons`` in words, the statistics it used, and
``sigma_J_checked``, an uncertainty that covers what went wrong.

The tests, in the order their word wins the verdict:

``diverged``
    The final answer is not finite, or the innovations of the steady window (the last
    ``window_fraction`` of the steps, as the protocol's) are larger than the filter
    predicts: their NIS sum above the chi-square (2 W dof) upper :data:`NIS_FALSE_ALARM`
    point (:func:`liaison.protocol.nis_verdict`'s test).
``fit-rejected``
    The ground smoother ran and none of its fits passed its chi-square test (the stage's
    own ``accepted``): the onboard answer stands, unconfirmed by the whole pass.
``stages-disagree``
    Two stages' answers (bank at hand-over, hand-over filter at the end, smoother) differ
    by more than :data:`STAGE_GAP_LIMIT` times the root sum square of their own sigmas, in
    some coefficient.
``reset``
    The pass check re-started the augmented filter at least :data:`RESET_LIMIT` times.
``repaired``
    More than :data:`REPAIR_LIMIT` covariance repairs or dropped hypotheses.

The thresholds are calibrated by Monte Carlo on the healthy trials (every coefficient
within 5 Cramer-Rao sigmas of the truth) of the tuning seed 1, 300 trials of each paper
preset, by ``scripts/calibrate_selfcheck.py``, which writes the figures to
``docs/data/selfcheck_calibration.json``; ``tests/test_selfcheck.py`` holds these constants
to that file. The check never reads ``J_true``, ``x_true`` or ``nees``: it takes the
fields it needs by name (:data:`EVIDENCE_FIELDS`) and nothing else.

``sigma_J_checked`` (item 2, "an honest answer when it fails"): ``sigma_J_final`` when the
verdict is ok; otherwise, per coefficient, the largest of ``sigma_J_final`` and
``sqrt(sigma_s^2 + (J_s - J_final)^2)`` over the stages s: wide enough that every stage's
1-sigma interval lies inside it. A plain, conservative rule, not a calibrated one: it is
measured on the flagged trials of held-out seeds (``scripts/calibrate_selfcheck.py``).
It never replaces ``sigma_J_final``.

The other branch of item 2 is the repair (``estimator.repair`` "wider-fit",
:mod:`liaison.estimator.repair`): the pipeline runs :func:`self_check` on its answer and, when
it is not ok, searches wider for the ground fit; an adopted repair replaces ``J_final`` and
``sigma_J_final``, and its record (:func:`repair_summary` for a campaign) says so. This
check is then still the check of the stages' own answers: its verdict does not change, and a
repaired trial is one the estimator stands by again (``TrialResult.trusted``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Mapping

import numpy as np

from liaison import distributions

NIS_DOF = 2  # range and range-rate
# Calibrated on seed 1 (scripts/calibrate_selfcheck.py, docs/data/selfcheck_calibration.json):
# each the strictest of its candidates with at most 0.5 % false alarms on every paper preset's
# healthy trials (300 each). With them, 0 of the 900 healthy trials are flagged (95 % Wilson
# interval 0-0.43 %).
NIS_FALSE_ALARM = 1e-3  # the steady-window NIS test's false-alarm probability (chi-square)
STAGE_GAP_LIMIT = 4.0  # |J_a - J_b| / sqrt(sigma_a^2 + sigma_b^2) above which two stages disagree
RESET_LIMIT = 2  # pass-check resets from which a trial is flagged (1 reset: 3 of 300 healthy vesta-j2 trials)
REPAIR_LIMIT = 0  # covariance repairs (and dropped hypotheses) above which a trial is flagged
WINDOW_FRACTION = 0.2  # default steady window: the last 20 % of the steps (the protocol's default)
STAGES = ("bank", "handover", "smoother")
EVIDENCE_FIELDS = ("J_names", "J_final", "sigma_J_final", "nis", "stages", "repairs")


@dataclass(frozen=True)
class Thresholds:
    """The self-check's settings (defaults: the calibrated module constants)."""

    nis_false_alarm: float = NIS_FALSE_ALARM
    stage_gap_limit: float = STAGE_GAP_LIMIT
    reset_limit: int = RESET_LIMIT
    repair_limit: int = REPAIR_LIMIT

    def to_json(self) -> dict:
        return {"nis_false_alarm": self.nis_false_alarm, "stage_gap_limit": self.stage_gap_limit,
                "reset_limit": self.reset_limit, "repair_limit": self.repair_limit}


DEFAULT = Thresholds()


class Verdict(str, Enum):
    """The self-check's word on a trial; ``not_checked``: a result stored before it existed."""

    ok = "ok"
    diverged = "diverged"
    fit_rejected = "fit-rejected"
    stages_disagree = "stages-disagree"
    reset = "reset"
    repaired = "repaired"
    not_checked = "not checked"


@dataclass(frozen=True)
class SelfCheck:
    """A trial's self-check. ``sigma_J_checked`` : (nJ,), ``statistics``: the numbers used."""

    verdict: Verdict
    reasons: tuple[str, ...]
    sigma_J_checked: np.ndarray
    statistics: Mapping = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.verdict is Verdict.ok

    @property
    def flagged(self) -> bool:
        return self.verdict not in (Verdict.ok, Verdict.not_checked)

    def to_json(self) -> dict:
        return {"verdict": self.verdict.value, "reasons": list(self.reasons),
                "sigma_J_checked": [_finite(v) for v in self.sigma_J_checked],
                "statistics": {k: _finite(v) for k, v in self.statistics.items()}}

    @classmethod
    def from_json(cls, d: Mapping | None) -> "SelfCheck | None":
        if not d:
            return None
        return cls(Verdict(d["verdict"]), tuple(d.get("reasons", ())),
                   np.array([np.nan if v is None else v for v in d.get("sigma_J_checked", [])], float),
                   dict(d.get("statistics", {})))


def _finite(v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    v = float(v)
    return v if np.isfinite(v) else None


@dataclass(frozen=True)
class Evidence:
    """What a user with real data has of an estimate: nothing of the truth."""

    J_names: tuple[str, ...]
    J_final: np.ndarray  # (nJ,)
    sigma_J_final: np.ndarray  # (nJ,)
    nis: np.ndarray  # (K,) NIS of steps 1..K (NaN: no update)
    stages: Mapping  # name -> {"J", "sigma_J", "step", diagnostics...}
    repairs: int

    @classmethod
    def of(cls, result) -> "Evidence":
        """From a :class:`liaison.estimator.EstimateResult` or :class:`liaison.montecarlo.TrialResult`:
        only :data:`EVIDENCE_FIELDS` are read."""
        return cls(tuple(result.J_names), np.asarray(result.J_final, float), np.asarray(result.sigma_J_final, float),
                   np.asarray(result.nis, float), dict(result.stages), int(result.repairs))


# --- the statistics ------------------------------------------------------------------------

def nis_window(nis, window_fraction: float = WINDOW_FRACTION) -> np.ndarray:
    """The finite NIS values of the steady window (the last ceil(fraction K) steps). nis : (K,)."""
    nis = np.asarray(nis, float)
    width = max(1, int(np.ceil(window_fraction * nis.size)))
    w = nis[nis.size - width:]
    return w[np.isfinite(w)]


def nis_ratio(nis, window_fraction: float = WINDOW_FRACTION, false_alarm: float = NIS_FALSE_ALARM) -> float:
    """The steady window's NIS sum over its chi-square (2 W dof) upper ``false_alarm`` point
    (above 1: the test fails; inf: no innovation in the window)."""
    w = nis_window(nis, window_fraction)
    if w.size == 0:
        return np.inf
    return float(w.sum() / distributions.chi2_isf(false_alarm, NIS_DOF * w.size))


def stage_answers(stages: Mapping) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{stage: (J, sigma_J)} of the stages that gave a finite answer, in :data:`STAGES` order."""
    out = {}
    for name in STAGES:
        st = stages.get(name)
        if st is None:
            continue
        J, s = np.asarray(st["J"], float), np.asarray(st["sigma_J"], float)
        if np.all(np.isfinite(J)) and np.all(np.isfinite(s)):
            out[name] = (J, s)
    return out


def stage_gaps(stages: Mapping) -> dict[str, float]:
    """{"a-b": max over coefficients of |J_a - J_b| / sqrt(sigma_a^2 + sigma_b^2)} per pair of stages."""
    answers, out = stage_answers(stages), {}
    names = list(answers)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            (Ja, sa), (Jb, sb) = answers[a], answers[b]
            with np.errstate(divide="ignore", invalid="ignore"):
                gap = np.abs(Ja - Jb) / np.sqrt(sa * sa + sb * sb)
            out[f"{a}-{b}"] = float(np.max(np.where(np.isfinite(gap), gap, np.inf)))
    return out


def checked_sigma(ev: Evidence, stages=STAGES) -> np.ndarray:
    """(nJ,) the largest of sigma_J_final and sqrt(sigma_s^2 + (J_s - J_final)^2) over the
    ``stages`` s (default: every stage; ``("handover", "smoother")``: the two that use every
    measurement, a narrower variant measured beside it, not used)."""
    out = np.array(ev.sigma_J_final, float)
    for name, (J, s) in stage_answers(ev.stages).items():
        if name in stages:
            out = np.fmax(out, np.sqrt(s * s + (J - ev.J_final) ** 2))
    return out


# --- the check -----------------------------------------------------------------------------

def self_check(result, window_fraction: float = WINDOW_FRACTION, thresholds: Thresholds = DEFAULT) -> SelfCheck:
    """The self-check of an estimate (an ``EstimateResult``, a ``TrialResult`` or an
    :class:`Evidence`); ``window_fraction`` : the steady window (the scenario's
    ``convergence.window_fraction``). Reads no truth (see the module doc)."""
    ev = result if isinstance(result, Evidence) else Evidence.of(result)
    th = thresholds
    found: list[tuple[Verdict, str]] = []
    stats: dict = {}
    if not (np.all(np.isfinite(ev.J_final)) and np.all(np.isfinite(ev.sigma_J_final))):
        found.append((Verdict.diverged, "the final answer is not finite"))
    window = nis_window(ev.nis, window_fraction)
    ratio = nis_ratio(ev.nis, window_fraction, th.nis_false_alarm)
    stats["nis_ratio"] = ratio
    stats["nis_window_per_dof"] = float(np.mean(window)) / NIS_DOF if window.size else np.inf
    if not ratio <= 1.0:
        found.append((Verdict.diverged, f"steady-window NIS sum {ratio:.3g} times its chi-square limit "
                                        f"(false-alarm {th.nis_false_alarm:g}): innovations larger than predicted"))
    sm = ev.stages.get("smoother")
    if sm is not None and "accepted" in sm:
        stats["smoother_chi2"], stats["smoother_chi2_limit"] = sm.get("chi2", np.nan), sm.get("chi2_limit", np.nan)
        stats["smoother_accepted"] = bool(sm["accepted"])
        if not sm["accepted"]:
            found.append((Verdict.fit_rejected, f"the smoother's fit failed its chi-square test "
                                                f"({_num(sm.get('chi2'))} against a limit of {_num(sm.get('chi2_limit'))}, "
                                                f"{sm.get('starts', '?')} start(s)): the onboard answer stands unconfirmed"))
    gaps = stage_gaps(ev.stages)
    for pair, g in gaps.items():
        stats[f"gap_{pair}"] = g
    if gaps:
        pair = max(gaps, key=gaps.get)
        if gaps[pair] > th.stage_gap_limit:
            a, b = pair.split("-")
            found.append((Verdict.stages_disagree, f"the {a} and {b} answers differ by {gaps[pair]:.3g} times their "
                                                   f"combined sigma (limit {th.stage_gap_limit:g})"))
    resets = int(ev.stages.get("handover", {}).get("resets", 0) or 0)
    stats["resets"], stats["repairs"] = resets, ev.repairs
    if resets >= th.reset_limit:
        found.append((Verdict.reset, f"the pass check re-started the filter {resets} time(s) "
                                     f"(flagged from {th.reset_limit})"))
    if ev.repairs > th.repair_limit:
        found.append((Verdict.repaired, f"{ev.repairs} covariance repairs or dropped hypotheses "
                                        f"(more than {th.repair_limit})"))
    order = list(Verdict)
    verdict = min((v for v, _ in found), key=order.index, default=Verdict.ok)
    sigma = ev.sigma_J_final.copy() if verdict is Verdict.ok else checked_sigma(ev)
    return SelfCheck(verdict, tuple(r for _, r in found), sigma, stats)


def _num(v) -> str:
    return "?" if v is None else f"{float(v):.6g}"


def not_checked(nJ: int) -> SelfCheck:
    """The self-check of a result stored before it existed."""
    return SelfCheck(Verdict.not_checked, ("stored before the self-check existed",), np.full(nJ, np.nan), {})


def campaign_summary(checks, indices) -> dict:
    """``summary.self_check`` of a campaign: how many trials were checked and flagged, the
    flagged indices with their verdict and reasons, and the count of each verdict.

    checks : per trial, a :class:`SelfCheck` (``not checked`` for a result stored before it);
    indices : the trials' indices
    """
    counts = {v.value: 0 for v in Verdict}
    flagged = {}
    for i, c in zip(indices, checks):
        counts[c.verdict.value] += 1
        if c.flagged:
            flagged[str(int(i))] = {"verdict": c.verdict.value, "reasons": list(c.reasons)}
    n = len(indices)
    return {"n_checked": n - counts[Verdict.not_checked.value], "n_flagged": len(flagged),
            "flagged": [int(k) for k in flagged], "flagged_reasons": flagged,
            "verdicts": {k: v for k, v in counts.items() if v}}


def repair_summary(records, indices) -> dict | None:
    """``summary.repair`` of a campaign (``estimator.repair``, :mod:`liaison.estimator.repair`):
    how many flagged trials the repair tried, how many it adopted (their indices, and what
    each was repaired by), each outcome's count; None when no trial carries a repair record
    (the repair off, or results stored before it).

    records : per trial, its repair record (a dict) or None;  indices : the trials' indices"""
    if not any(records):
        return None
    tried = [(int(i), r) for i, r in zip(indices, records) if r and r.get("tried")]
    adopted = {str(i): r.get("repaired_by") for i, r in tried if r.get("adopted")}
    outcomes: dict = {}
    for _, r in tried:
        outcomes[r.get("outcome")] = outcomes.get(r.get("outcome"), 0) + 1
    setting = next(r.get("setting") for r in records if r)
    return {"setting": setting, "n_tried": len(tried), "n_adopted": len(adopted),
            "adopted": [int(k) for k in adopted], "repaired_by": adopted, "outcomes": outcomes,
            "n_flagged_after": len(tried) - len(adopted)}
