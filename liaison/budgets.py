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
# The aggregation holds every trial's arrays and the results JSON at once: measured (tracemalloc,
# a 4-trial vesta-j2 job of 50 and 200 steps, this engine) 8.0-8.8 kB per trial and step.
AGGREGATE_PER_TRIAL_STEP_B = 10_000
# The bound (liaison.crlb.fisher_information) keeps 1 + 2 (6 + nJ) trajectory pairs per trial and
# step: measured (tracemalloc, vesta-j2 and vesta-j2j3, 10-40 trials x 100-400 steps) 314 B per
# pair and step (4.7 kB a trial-step with one coefficient, 5.35 kB with two). Its trials run in
# batches of at most BOUND_BATCH_B bytes (liaison.study.cell_bounds), so its peak is one batch.
BOUND_PER_PAIR_STEP_B = 350
BOUND_BATCH_B = 256 * 2**20
SIGMA_POINTS = 25  # 2 x 12 + 1 states a hypothesis propagates: a bound trajectory is 1/25 of its work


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
    ``memory_bytes`` of one trial (its filters, then its trial-matched bound, which keeps
    ``bound_pairs`` trajectory pairs per step) and the ``stored_bytes`` of the whole job
    (estimates, from the measured constants above; they err on the large side)."""
    n = scenario.trials if trials is None else trials
    K, N, nJ = scenario.steps, scenario.hypothesis_count, len(scenario.estimated)
    per_step_stored = 8 * (42 + 2 * nJ) + STORED_PER_STEP_TEXT_B
    return {
        "work": n * N * K * scenario.propagator_substeps,
        "memory_bytes": MEMORY_BASE_B + MEMORY_PER_HYPOTHESIS_B * N + MEMORY_PER_STEP_B * (K + 1)
        + BOUND_PER_PAIR_STEP_B * bound_pairs(scenario) * K,
        "stored_bytes": STORED_BASE_B + n * (K + 1) * per_step_stored,
    }


def aggregate_memory_bytes(scenario: Scenario, trials: int | None = None) -> int:
    """Estimated peak memory of a job's aggregation, bytes (every trial in memory at once)."""
    n = scenario.trials if trials is None else trials
    return MEMORY_BASE_B + n * (scenario.steps + 1) * AGGREGATE_PER_TRIAL_STEP_B


def bound_pairs(scenario: Scenario) -> int:
    """Trajectory pairs (both spacecraft) the bound propagates per trial: 1 + 2 (6 + nJ)."""
    return 1 + 2 * (6 + len(scenario.estimated))


def bound_batch(scenario: Scenario) -> int:
    """Trials per batch of a bounds-only cell (>= 1), so one batch needs at most BOUND_BATCH_B."""
    per_trial = BOUND_PER_PAIR_STEP_B * bound_pairs(scenario) * scenario.steps
    return max(1, BOUND_BATCH_B // per_trial)


def estimated_bound_resources(scenario: Scenario, trials: int | None = None) -> dict[str, int]:
    """What a bounds-only cell costs: ``work`` in hypothesis-substeps (its trajectory-substeps
    / SIGMA_POINTS, so it compares with a campaign's), the peak ``memory_bytes`` of one batch
    of trials and the ``stored_bytes`` of its JSON (estimates, erring on the large side)."""
    n = scenario.trials if trials is None else trials
    K, pairs = scenario.steps, bound_pairs(scenario)
    return {
        "work": -(-n * K * scenario.propagator_substeps * 2 * pairs // SIGMA_POINTS),
        "memory_bytes": MEMORY_BASE_B + min(n, bound_batch(scenario)) * K * pairs * BOUND_PER_PAIR_STEP_B,
        "stored_bytes": 4096 + n * 30 * len(scenario.estimated),  # a small JSON: about 30 B a sigma
    }


def check_bound_resources(scenario: Scenario, trials: int | None = None, *, work: int = DEFAULT_BUDGET_WORK,
                          memory_bytes: int = DEFAULT_BUDGET_MEMORY_BYTES) -> dict[str, int]:
    """Raise :class:`BudgetError`, naming the field to change, if a bounds-only cell would need
    more memory (one batch; ``steps``) or more work (``trials``) than allowed; else the estimates."""
    est = estimated_bound_resources(scenario, trials)
    n, K = (scenario.trials if trials is None else trials), scenario.steps
    if est["memory_bytes"] > memory_bytes:
        raise BudgetError(f"the bound would need about {_gib(est['memory_bytes'])} of memory for {K:,} steps "
                          f"(about {BOUND_PER_PAIR_STEP_B * bound_pairs(scenario) * K / 2**20:.3g} MiB a trial), "
                          f"over the limit of {_gib(memory_bytes)}; use fewer steps", loc=("steps",))
    if est["work"] > work:
        raise BudgetError(f"bound too large: {n:,} trials x {K:,} steps x {scenario.propagator_substeps} substeps x "
                          f"{2 * bound_pairs(scenario)} trajectories = {est['work']:,} hypothesis-substeps, over the "
                          f"budget of {work:,}", loc=("trials",))
    return est


def _gib(b: float) -> str:
    return f"{b / 2**30:.3g} GiB"


def check_resources(scenario: Scenario, trials: int | None = None, *, work: int = DEFAULT_BUDGET_WORK,
                    memory_bytes: int = DEFAULT_BUDGET_MEMORY_BYTES,
                    stored_bytes: int = DEFAULT_BUDGET_STORED_BYTES) -> dict[str, int]:
    """Raise :class:`BudgetError`, naming the field to change, if the job would need more
    memory per trial, more work, more storage, or more memory to aggregate its trials than
    allowed; else the estimates (with ``aggregate_memory_bytes``).

    A trial's estimates cover all its phases: the simulation, the bank, the hand-over filter
    and its smoother (the memory constants were measured on the default pipeline, smoother on)
    and its trial-matched bound (:func:`estimated_resources`)."""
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
    est["aggregate_memory_bytes"] = aggregate_memory_bytes(scenario, trials)
    if est["aggregate_memory_bytes"] > memory_bytes:
        raise BudgetError(f"aggregating the job would need about {_gib(est['aggregate_memory_bytes'])} of memory "
                          f"({n:,} trials x {K + 1:,} steps in memory at once), over the limit of "
                          f"{_gib(memory_bytes)}; use fewer trials or steps", loc=("trials",))
    return est
