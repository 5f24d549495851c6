"""Record the pinned answers of the estimator (issue "The estimator as a pipeline of stages").

Run once, at the commit named in ``PINNED_AT``, before any of the estimator's files move:

    python tests/pins/record.py            # writes tests/pins/answers.json

Each case is a scenario as the code of that commit writes it (``model_dump(mode="json")``,
every field explicit: the old shape, which later code must upgrade on load), a seed and a
trial index, with the trial's answers: J and sigma_J at every step and at the end, each
stage's own answer, the fused NEES at every step, the steps of the hand-over and the
refinements, and every protocol verdict. ``tests/test_pinned_answers.py`` re-runs each case
and holds the answers to these.

The cases cover every preset on the default pipeline, ``paper_method`` and
``previous_default`` of the paper's presets, the report's tried and refused options (each
still reproducible), and the trials whose paths are rare: the split passes, the kept modes,
the bank's hand-over before a pass and its revert, a dropped non-finite child.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

import numpy as np  # noqa: E402

from liaison.montecarlo import run_trial  # noqa: E402
from liaison.catalog import get_preset, paper_method, previous_default  # noqa: E402
from liaison.scenario import Scenario


def edited(base: Scenario, **changes) -> Scenario:
    """``base`` with dotted fields changed (as scripts/reproduce.py's ``edited``)."""
    d = base.model_dump()
    for path, value in changes.items():
        node = d
        *parents, leaf = path.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = value
    return Scenario.model_validate(d)


def short(name: str, steps: int = 10, count: int = 12) -> Scenario:
    """The service tests' short runs: vesta-j2 with 10 steps and 12 J2 values."""
    d = get_preset(name).model_dump(mode="json")
    d["steps"] = steps
    d["mmae"]["grids"]["J2"]["count"] = count
    return Scenario.model_validate(d)


H = "estimator.handover."
STUDY_BASE = {"ukf.update_iterations": 0, H + "coordinates": "cartesian", "estimator.smoother_test_alpha": 0.0,
              H + "restart": "none", H + "pass_check": False, H + "pass_check_warm_start": False,
              H + "bank_check": False, H + "split_passes": False, H + "split_bank_passes": False,
              H + "split_keep_modes": False}
ELEMENTS = {"ukf.update_iterations": 2, H + "coordinates": "elements"}


def cases() -> list[tuple[str, Scenario, int, int]]:
    """(label, scenario, seed, trial index) of every pinned trial."""
    out = []
    for name in ("ceres-j2", "vesta-j2", "vesta-j2j3", "vesta-mismatch", "vesta-c22"):
        out.append((f"default/{name}", get_preset(name), 1, 0))
    for name in ("ceres-j2", "vesta-j2", "vesta-j2j3"):
        out.append((f"paper_method/{name}", paper_method(get_preset(name)), 1, 0))
        out.append((f"previous_default/{name}", previous_default(get_preset(name)), 1, 0))
    vj2 = get_preset("vesta-j2")
    # the rare paths of the default: split passes, kept modes, the bank's early hand-over
    out.append(("default/vesta-j2/split", vj2, 1, 292))
    out.append(("default/vesta-j2/modes", vj2, 2, 138))
    out.append(("default/vesta-j2j3/mixture", get_preset("vesta-j2j3"), 1, 116))
    out.append(("default/short/lookahead-revert", short("vesta-j2"), 2, 1))
    out.append(("default/short/nonfinite-child", short("vesta-j2"), 1017, 1))
    # the report's tried and refused options, on vesta-j2 (each must stay reproducible)
    base = edited(vj2, **{"estimator.smoother": False})
    study = edited(base, **STUDY_BASE)
    tried = {
        "study-base": {},
        "ekf": {"estimator.filter": "ekf"},
        "parts4": {H + "update_parts": 4},
        "gauss-hermite": {H + "linearisation": "gauss-hermite"},
        "nis-gate": {H + "nis_gate": 9.0},
        "restart-t0": {**ELEMENTS, H + "restart": "t0"},
        "batch-any-arc": {**ELEMENTS, H + "restart": "batch", H + "batch_min_periods": 0.0, H + "pass_check": True},
        "warm+bank-check": {**ELEMENTS, H + "restart": "batch", H + "batch_min_periods": 1.0, H + "pass_check": True,
                            H + "pass_check_warm_start": True, H + "bank_check": True},
        "split-only": {**ELEMENTS, H + "restart": "batch", H + "batch_min_periods": 1.0, H + "pass_check": True,
                       H + "split_passes": True},
        "split+bank": {**ELEMENTS, H + "restart": "batch", H + "batch_min_periods": 1.0, H + "pass_check": True,
                       H + "split_passes": True, H + "split_bank_passes": True},
        "smoother-untested": {"estimator.smoother": True},
    }
    for label, changes in tried.items():
        out.append((f"tried/vesta-j2/{label}", edited(study, **changes), 1, 3))
    check = {**ELEMENTS, H + "restart": "batch", H + "batch_min_periods": 1.0, H + "pass_check": True}
    out.append(("tried/vesta-j2/check-reset", edited(study, **check), 1, 292))
    j2j3_study = edited(edited(get_preset("vesta-j2j3"), **{"estimator.smoother": False}), **STUDY_BASE)
    out.append(("tried/vesta-j2j3/bank-check", edited(j2j3_study, **check, **{H + "pass_check_warm_start": True,
                                                                            H + "bank_check": True}), 1, 293))
    prev = previous_default(vj2)
    out.append(("tried/vesta-j2/stop-hold20", edited(prev, **{"mmae.stop_rule": {"hold_steps": 20}}), 1, 0))
    out.append(("tried/vesta-j2/stop-shrink2", edited(prev, **{"mmae.stop_rule": {"min_shrink": 2.0}}), 1, 0))
    out.append(("tried/vesta-j2/paper-rule", edited(study, **{"mmae.refinement": "paper"}), 1, 0))
    out.append(("tried/vesta-j2j3/grid10", edited(get_preset("vesta-j2j3"), **{"mmae.grids.J2.count": 10,
                                                                              "mmae.grids.J3.count": 10}), 1, 0))
    return out


def _floats(a) -> list:
    """A JSON list of floats with NaN and inf as strings (JSON has neither)."""
    a = np.asarray(a, float)
    return [v if np.isfinite(v) else str(v) for v in a.ravel().tolist()] if a.ndim <= 1 else [_floats(r) for r in a]


def answers(tr) -> dict:
    """What the pin holds of one trial."""
    return {
        "J_names": list(tr.J_names),
        "J_final": _floats(tr.J_final), "sigma_J_final": _floats(tr.sigma_J_final),
        "J": _floats(tr.J_est), "sigma_J": _floats(tr.sigma_J), "nees": _floats(tr.nees),
        "crlb_sigma_J": _floats(tr.crlb_sigma_J),
        "handover_step": int(tr.handover_step), "refine_steps": [int(k) for k in tr.refine_steps],
        "stages": tr.stages_json(),
        "criteria": {name: bool(v.passed) for name, v in tr.criteria.items()},
    }


def main() -> int:
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=HERE).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "liaison"], capture_output=True, text=True, cwd=HERE).stdout
    if dirty.strip():
        print("liaison/ has uncommitted changes: record the pin from a clean commit", file=sys.stderr)
        return 2
    records = []
    for label, scenario, seed, index in cases():
        tr = run_trial(scenario, index, seed)
        records.append({"label": label, "seed": seed, "trial": index,
                        "scenario": scenario.model_dump(mode="json"), "answers": answers(tr)})
        print(f"{label}: seed {seed} trial {index}, hand-over {tr.handover_step}, "
              f"converged {tr.converged}", file=sys.stderr)
    out = {"pinned_at": commit, "cases": records}
    (HERE / "answers.json").write_text(json.dumps(out, separators=(",", ":")) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
