"""Issue 3, point 9: 50 jobs submitted at once all complete; 50 SSE clients stay connected."""

from __future__ import annotations

import importlib.util
import json

import pytest

from service_utils import ROOT

pytestmark = pytest.mark.slow
LIVE_TRIALS = 40  # vesta-j2 trials of the watched job: about 8 s on 2 workers, so it is still running


def _load_script():
    spec = importlib.util.spec_from_file_location("load_test", ROOT / "scripts" / "load_test.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fifty_jobs_and_fifty_sse_clients():
    report = _load_script().run(jobs=50, clients=50, workers=2, trials=LIVE_TRIALS)
    print(json.dumps(report, indent=2))
    sub, sse = report["submit"], report["sse"]
    assert sub["succeeded"] == 50 and sub["results_ok"] == 50
    assert sse["connected"] == 50 and sse["got_final_status"] == 50
    assert sse["job_status_when_all_connected"] in ("queued", "running")  # connected while the job ran
    assert sse["step_events_min"] > 0 and sse["trial_events_min"] == LIVE_TRIALS
    # every client sees every step: none are pruned when a trial ends (issue 9, defect 10)
    assert sse["step_events_min"] == sse["step_events_max"] == LIVE_TRIALS * 100
    # Health stays responsive under the load. The 250 ms p95 target is a benchmark figure
    # (scripts/load_test.py prints it; measured 0.15-0.23 s submitting, 0.04-0.07 s streaming on
    # 2 cores): speed is measured by benchmarks, not timed tests, so on a shared machine the test
    # holds only the gross bound that a stalled event loop would break.
    assert sub["health_latency_p95_s"] < 2.0 and sse["health_latency_p95_s"] < 2.0, report
