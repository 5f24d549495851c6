"""The compare page's paired verdict in a real browser (issue 24, item 4).

Two jobs on the same seed and trials get the exact McNemar test of GET /api/protocol/paired,
with its counts and p-value; a job on another body (same seed, other truths) is refused with
the reason; ticking one job says so and draws nothing. The job page's criteria read their
thresholds from GET /api/protocol and the job's scenario.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from liaison import protocol

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dashboard_utils import browser_fixture, Guard, Service, require_browser, shot  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.timeout(400)]

playwright_sync = require_browser()

browser = browser_fixture()


def _small(service, preset, **ukf):
    s = service.get(f"/api/presets/{preset}")
    s["steps"] = 30
    s["mmae"]["grids"]["J2"]["count"] = 20
    s["ukf"].update(ukf)
    return s


def test_compare_shows_a_paired_verdict_and_refuses_unpaired_jobs(tmp_path, browser):
    svc = Service(tmp_path / "data").start()
    try:
        ids = [svc.request("POST", "/api/jobs", {"scenario": sc, "trials": 4, "seed": 5})["id"]
               for sc in (_small(svc, "vesta-j2"), _small(svc, "vesta-j2", alpha=0.01), _small(svc, "ceres-j2"))]
        for i in ids:
            assert svc.wait_job(i, timeout=240)["status"] == "succeeded"
        expected = svc.get(f"/api/protocol/paired?a={ids[0]}&b={ids[1]}")
        assert expected["paired"]
        ctx = browser.new_context(viewport={"width": 1366, "height": 768})
        try:
            page = ctx.new_page()
            page.set_default_timeout(30_000)
            guard = Guard(page)
            page.goto(f"{svc.base}/compare?jobs={','.join(map(str, ids))}")
            page.wait_for_selector("#paired-table tbody tr[data-pair]")
            page.wait_for_function("document.querySelectorAll('#paired-table tbody tr').length == 2")
            same = page.locator(f"#paired-table tr[data-pair='{ids[0]}-{ids[1]}']")
            assert same.get_attribute("data-paired") == "true"
            text = same.inner_text()
            assert "5 (same)" in text and "yes" in text
            assert f"{expected['both']} · {expected['neither']}" in text
            assert f"{expected['a_only']} · {expected['b_only']}" in text
            discordant = expected["a_only"] + expected["b_only"]
            assert ("exact McNemar p" in text) if discordant else ("no evidence of a difference" in text)
            other = page.locator(f"#paired-table tr[data-pair='{ids[0]}-{ids[2]}']")
            assert other.get_attribute("data-paired") == "false"
            assert "Not paired" in other.inner_text() and "different truth" in other.inner_text()
            shot(page, "compare-paired")

            page.goto(f"{svc.base}/compare?jobs={ids[0]}")
            page.wait_for_selector("#page-error:not(.hidden)")
            assert "Pick at least two finished jobs" in page.inner_text("#page-error")
            assert page.locator("#compare-figs .js-plotly-plot").count() == 0
            assert page.locator("#compare-table").count() == 0

            page.goto(f"{svc.base}/jobs/{ids[0]}")
            page.wait_for_selector("#criteria-table tbody tr")
            words = page.inner_text("#criteria-table")
            assert f"NEES/{protocol.NEES_DOF} ≤ {protocol.NEES_WINDOW_THRESHOLD:g}" in words
            assert f"J within {protocol.CRLB_SIGMAS:g} trial-matched" in words and "(J within J2 1 %, RMS e/σ ≤ 3)" in words
            assert "95 % Wilson interval" in words and "over the last 20 %" in words
            assert "consistency target is [0.85, 1.15]" in page.inner_text("#anees-hint")
        finally:
            ctx.close()
        guard.check()
    finally:
        svc.stop()
