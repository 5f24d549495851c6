"""What a job will cost, and the budgets that refuse one too large (work, memory, storage).

The estimates come from measured constants (below) and err on the large side; a refusal is
a :class:`BudgetError` naming the field to change.
"""

from __future__ import annotations

from liaison.errors import ScenarioError
from liaison.scenario import Scenario

DEFAULT_BUDGET_HYPOTHESIS_STEPS = 500_000_000  # trials x hypotheses x steps (check_budget)
DEFAULT_BUDGET_WORK = 1_000_000_000  # trials x hypotheses x steps x propagator substeps (check_resources)
DEFAULT_BUDGET_MEMORY_BYTES = 4 * 2**30  # estimated peak memory of one trial, bytes
DEFAULT_BUDGET_STORED_BYTES = 2 * 2**30  # estimated bytes stored per job, bytes
# Measured (tracemalloc, vesta-j2, this engine): a trial's peak memory grows by about 8.3 kB per
# hypothesis and 1.75 kB per step, over a fixed ~16 MB; the constants below round these up.
MEMORY_PER_HYPOTHESIS_B = 9_000
MEMORY_PER_STEP_B = 2_000
MEMORY_BASE_B = 32 * 2**20
# Stored per trial and step: the .npz arrays (42 + 2 nJ float64 per step), the results
# JSON's per-trial error series (12 numbers as text) and the live step events.
STORED_PER_STEP_TEXT_B = 450
STORED_BASE_B = 2**20


class BudgetError(ScenarioError):
    """A job over the configured compute budget (``loc``: the field to change)."""

    def __init__(self, msg: str, loc: tuple = ("trials",)):
        super().__init__(loc, msg, type="budget_exceeded")
        self.args = (msg,)

    def __str__(self) -> str:
        return self.msg


def check_budget(scenario: Scenario, trials: int | None = None,
                 budget: int = DEFAULT_BUDGET_HYPOTHESIS_STEPS) -> int:
    """Raise :class:`BudgetError` if trials x hypotheses x steps exceeds ``budget``."""
    size = scenario.hypothesis_steps(trials)
    if size > budget:
        n = scenario.trials if trials is None else trials
        raise BudgetError(
            f"job too large: {n} trials x {scenario.hypothesis_count} hypotheses x {scenario.steps} steps "
            f"= {size:,} hypothesis-steps exceeds the budget of {budget:,}"
        )
    return size


def estimated_resources(scenario: Scenario, trials: int | None = None) -> dict[str, int]:
    """What a job will cost: ``work`` (trials x hypotheses x steps x substeps), the peak
    ``memory_bytes`` of one trial and the ``stored_bytes`` of the whole job (estimates,
    from the measured constants above; they err on the large side)."""
    n = scenario.trials if trials is None else trials
    K, N, nJ = scenario.steps, scenario.hypothesis_count, len(scenario.estimated)
    per_step_stored = 8 * (42 + 2 * nJ) + STORED_PER_STEP_TEXT_B
    return {
        "work": n * N * K * scenario.propagator_substeps,
        "memory_bytes": MEMORY_BASE_B + MEMORY_PER_HYPOTHESIS_B * N + MEMORY_PER_STEP_B * (K + 1),
        "stored_bytes": STORED_BASE_B + n * (K + 1) * per_step_stored,
    }


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB"


def check_resources(scenario: Scenario, trials: int | None = None, *, work: int = DEFAULT_BUDGET_WORK,
                    memory_bytes: int = DEFAULT_BUDGET_MEMORY_BYTES,
                    stored_bytes: int = DEFAULT_BUDGET_STORED_BYTES) -> dict[str, int]:
    """Raise :class:`BudgetError`, naming the field to change, if the job would need more
    memory per trial, more work or more storage than allowed; else the estimates."""
    est = estimated_resources(scenario, trials)
    n, N, K, sub = (scenario.trials if trials is None else trials), scenario.hypothesis_count, scenario.steps, \
        scenario.propagator_substeps
    if est["memory_bytes"] > memory_bytes:
        raise BudgetError(f"one trial would need about {_gib(est['memory_bytes'])} of memory for {N:,} hypotheses "
                          f"and {K:,} steps, over the limit of {_gib(memory_bytes)}; use a smaller grid",
                          loc=("mmae", "grids"))
    if est["work"] > work:
        raise BudgetError(f"job too large: {n:,} trials x {N:,} hypotheses x {K:,} steps x {sub} propagator substeps "
                          f"= {est['work']:,} hypothesis-substeps exceeds the budget of {work:,}", loc=("trials",))
    if est["stored_bytes"] > stored_bytes:
        raise BudgetError(f"the job would store about {_gib(est['stored_bytes'])} ({n:,} trials x {K + 1:,} steps), "
                          f"over the limit of {_gib(stored_bytes)}; use fewer steps or trials", loc=("steps",))
    return est
