"""The job page shows the evaluation protocol (issue 7) in a real browser: every
criterion with its interval, the efficiency per pipeline stage, the ANEES figure, and the
switch that redraws the statistics over all trials or the crlb5 trials."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dashboard_utils import browser_fixture, Guard, Service, plot_report, require_browser, shot  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

playwright_sync = require_browser()

browser = browser_fixture()


def test_job_page_shows_the_protocol_and_switches_sets(tmp_path, browser):
    svc = Service(tmp_path / "data").start()
    try:
        job = svc.request("POST", "/api/jobs", {"preset": "vesta-j2", "trials": 4, "seed": 5})
        done = svc.wait_job(job["id"], timeout=180)
        assert done["status"] == "succeeded", done
        results = svc.get(f"/api/jobs/{job['id']}/results")
        ctx = browser.new_context(viewport={"width": 1366, "height": 768})
        try:
            page = ctx.new_page()
            page.set_default_timeout(30_000)
            guard = Guard(page)
            page.goto(f"{svc.base}/jobs/{job['id']}")
            page.wait_for_selector("#criteria-table tbody tr")
            rows = page.locator("#criteria-table tbody tr")
            assert rows.count() == 6
            for name in ("rule", "paper_3sigma", "nees", "nis", "crlb5", "converged"):
                assert page.locator("#criteria-table").inner_text().count(name) >= 1
            conv = results["summary"]["criteria"]["converged"]
            assert f"{100 * conv['rate']:.1f} %" in rows.nth(5).inner_text()
            eff = page.locator("#efficiency-table").inner_text()
            assert "augmented filter stage" in eff and "bank (at the hand-over)" in eff and "batch smoother (ground)" in eff
            page.wait_for_function("document.querySelector('#plot-anees') && document.querySelector('#plot-anees').data")
            anees = next(r for r in plot_report(page) if r["id"] == "plot-anees")
            assert anees["traces"] == 4 and anees["xtitle"] and anees["ytitle"]
            hint = page.locator("#done p.hint").first.inner_text()
            n_conv = results["summary"]["statistics"]["converged"]["n"]
            assert f"{n_conv} of 4 trials" in hint
            before = page.evaluate("document.querySelector('#plot-rmse-pos').data[0].y.slice(-1)[0]")
            page.select_option("#stats-set", "all")
            page.wait_for_function("document.querySelector('#done p.hint')?.textContent.includes('all trials')")
            page.wait_for_function("document.querySelector('#plot-rmse-pos') && document.querySelector('#plot-rmse-pos').data")
            after = page.evaluate("document.querySelector('#plot-rmse-pos').data[0].y.slice(-1)[0]")
            expected = results["metrics"]["sets"]["all"]["rmse_pos"][0][-1]
            assert after == pytest.approx(expected, rel=1e-12)
            if n_conv < 4:
                assert after != before
            shot(page, "job-protocol")
        finally:
            ctx.close()
        guard.check()
    finally:
        svc.stop()
