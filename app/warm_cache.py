"""Compile the engine's Numba kernels into ``NUMBA_CACHE_DIR`` (the Docker image's build step).

``python -m app.warm_cache`` runs one short trial of each preset in :data:`WARM_PRESETS`
(the J2/J3 kernels and the rotating C22/S22 field's), so that a container started from
the image loads the compiled kernels from the cache in about a second instead of compiling
them for tens of seconds inside its first task. Numba keys the cache on the source files
and the CPU: on another CPU, or after an engine change, it compiles again by itself.
"""

from __future__ import annotations

import os
import sys
import time

WARM_PRESETS = ("vesta-j2", "vesta-c22")  # between them, every kernel a default pipeline compiles
WARM_STEPS = 40  # steps of each warm-up trial: past the bank's first refinement


def warm(presets: tuple[str, ...] = WARM_PRESETS, steps: int = WARM_STEPS) -> dict[str, float]:
    """{preset: seconds} of one ``steps``-step trial of each preset."""
    from liaison import montecarlo
    from liaison.catalog import get_preset
    from liaison.scenario import Scenario

    seconds = {}
    for name in presets:
        t0 = time.perf_counter()
        base = get_preset(name).model_dump(mode="json")
        scenario = Scenario.model_validate({**base, "steps": min(steps, base["steps"]), "trials": 1})
        montecarlo.run_trial(scenario, 0, seed=0)
        seconds[name] = time.perf_counter() - t0
    return seconds


def main(argv: list[str] | None = None) -> int:
    presets = tuple(argv if argv is not None else sys.argv[1:]) or WARM_PRESETS
    for name, s in warm(presets).items():
        print(f"warm_cache: {name} {s:.1f} s (NUMBA_CACHE_DIR={os.environ.get('NUMBA_CACHE_DIR', '')})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
