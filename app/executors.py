"""Where a trial's numbers are computed: in this process, or on a Dask cluster.

An executor only computes: ``run(scenario, index, seed, on_step, should_stop)`` returns
a ``TrialResult`` or raises (``Cancelled`` when ``should_stop()`` turned True). It never
touches the database; the worker around it owns the lease and writes the results.
A trial's numbers depend only on (scenario, seed, index), so both executors give
bit-identical arrays.
"""

from __future__ import annotations

import threading
from typing import Any, Callable, Protocol

OnStep = Callable[[dict], None]
ShouldStop = Callable[[], bool]


class Executor(Protocol):
    slots: int  # trials this executor can run at once

    def run(self, scenario, index: int, seed: int, on_step: OnStep | None, should_stop: ShouldStop | None): ...

    def close(self) -> None: ...


class LocalExecutor:
    """Runs ``liaison.montecarlo.run_trial`` in the calling thread (one slot)."""

    slots = 1

    def run(self, scenario, index, seed, on_step=None, should_stop=None):
        from liaison import montecarlo  # looked up per call, so a test may wrap run_trial

        return montecarlo.run_trial(scenario, index, seed=seed, on_step=on_step, should_stop=should_stop)

    def close(self) -> None:
        pass


def remote_trial(scenario_json: str, index: int, seed: int) -> dict[str, Any]:
    """Run on a Dask worker: JSON in, arrays out (no database, no files)."""
    from liaison import montecarlo
    from liaison.scenario import Scenario

    scenario = Scenario.model_validate_json(scenario_json)
    return montecarlo.run_trial(scenario, index, seed=seed).to_arrays()


class DaskExecutor:
    """Submits trials to a ``distributed`` scheduler; polls for cancellation.

    Remote trials do not stream live step events (the dashboard still gets per-trial
    progress); ``on_step`` is unused here.
    """

    POLL_S = 0.2  # seconds between cancellation checks while a future runs

    def __init__(self, address: str, slots: int | None = None):
        from distributed import Client

        self.client = Client(address, timeout="30s", set_as_default=False)
        threads = sum(self.client.nthreads().values()) or 1
        self.slots = slots or threads
        self._lock = threading.Lock()

    def run(self, scenario, index, seed, on_step=None, should_stop=None):
        from distributed import TimeoutError as DaskTimeout
        from liaison.montecarlo import Cancelled, TrialResult

        with self._lock:
            future = self.client.submit(remote_trial, scenario.model_dump_json(), int(index), int(seed), pure=False)
        try:
            while True:
                if should_stop is not None and should_stop():
                    future.cancel()
                    raise Cancelled(f"trial {index} cancelled")
                try:
                    arrays = future.result(timeout=self.POLL_S)
                    break
                except (DaskTimeout, TimeoutError):
                    continue
        finally:
            future.release()
        return TrialResult.from_arrays(arrays)

    def close(self) -> None:
        self.client.close()


def make_executor(settings) -> Executor:
    if settings.dask_scheduler:
        return DaskExecutor(settings.dask_scheduler, settings.dask_slots)
    return LocalExecutor()
