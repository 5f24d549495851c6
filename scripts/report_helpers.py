"""Helpers shared by the report scripts (reproduce.py and rotating_study.py): running
trials on a process pool, whether a cached arm is stale, and the number formats of
docs/reproduction.md."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor


def pool_map(fn, jobs, workers: int) -> list:
    """``[fn(j) for j in jobs]``, on ``workers`` processes when more than one."""
    if workers <= 1:
        return [fn(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, jobs, chunksize=1))


def pct(x: float, digits: int = 3) -> str:
    """A fraction as a percentage; 0 for a value below 1e-9 (a Wilson bound of 0 comes out,
    in floating point, as about 1e-19)."""
    return f"{100 * x:.{digits}g} %" if x > 1e-9 else "0 %"


def rate(c: dict) -> str:
    """A criterion's rate with its 95 % Wilson interval: ``{"rate", "ci_low", "ci_high"}``."""
    return f"{pct(c['rate'])} [{pct(c['ci_low'])}, {pct(c['ci_high'])}]"


def scenario_changes(stored: dict, current: dict, path: str = "") -> list[str]:
    """Dotted paths where a cached arm's scenario differs from the arm's scenario now.

    A field the cached scenario lacks (added to the model since) counts only when its
    value now differs from ``NEUTRAL``, the value that reproduces the earlier computation.
    """
    if isinstance(stored, dict) and isinstance(current, dict):
        out = []
        for key, value in current.items():
            sub = f"{path}.{key}" if path else key
            if key not in stored:
                if NEUTRAL.get(key, object()) != value:
                    out.append(f"{sub} is new")
            else:
                out += scenario_changes(stored[key], value, sub)
        return out
    return [] if stored == current else [f"{path}: {stored!r} -> {current!r}"]


# Fields added to the scenario after a cache was written, at the value that reproduces the
# earlier computation (each was added switched off; tests check the "off" path is unchanged).
# batch_min_periods matters only with restart "batch"; the batch-start arms run before it
# existed had no arc condition, and their caches were marked with 0.0 when it was added.
NEUTRAL = {"filter": "ukf", "update_parts": 1, "stop_rule": "none", "smoother": False,
           "linearisation": "cubature", "update_iterations": 0, "coordinates": "cartesian",
           "C22": 0.0, "S22": 0.0, "omega": 0.0, "W0": 0.0, "smoother_test_alpha": 0.0,
           "estimate": None, "priors": {}, "restart": "none", "pass_check": False,
           "batch_min_periods": 1.0, "pass_check_warm_start": False, "bank_check": False,
           "split_passes": False, "split_bank_passes": False,
           "split_keep_modes": False}
