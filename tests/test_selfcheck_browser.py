"""The dashboard marks a trial its self-check flags (issue 25): the real service and worker,
headless Chromium, a finished job whose results the page receives with one trial ok, one
flagged and one stored before the self-check existed (the results response edited in flight,
so the page's rendering is tested whatever the real check says of these short trials)."""

from __future__ import annotations

import json

import pytest

from dashboard_utils import Guard, browser_fixture, require_browser
from service_utils import run_migrate, running_server, small_scenario, wait_for

pytestmark = [pytest.mark.browser]

playwright_sync = require_browser()


browser = browser_fixture()


def _edited(body: bytes) -> str:
    res = json.loads(body)
    t0, t1, t2 = sorted(res["trials"], key=lambda t: t["index"])
    t0["self_check"] = {"verdict": "ok", "reasons": [], "sigma_J_checked": t0["sigma_J_final"], "statistics": {}}
    t1["self_check"] = {"verdict": "fit-rejected", "reasons": ["the smoother's fit failed its chi-square test"],
                        "sigma_J_checked": [30 * s for s in t1["sigma_J_final"]], "statistics": {}}
    del t2["self_check"]  # a trial stored before the self-check existed
    return json.dumps(res)


def test_the_trial_table_marks_a_flagged_trial(tmp_path, browser):
    d = tmp_path / "data"
    run_migrate(d)
    with running_server(d, workers=1) as server, server.client() as c:
        job = c.post("/api/jobs", json={"scenario": small_scenario(trials=3)}).json()["id"]
        wait_for(lambda: c.get(f"/api/jobs/{job}").json()["status"] == "succeeded", timeout=180,
                 what="the job to finish")
        ctx = browser.new_context()
        page = ctx.new_page()
        guard = Guard(page)
        try:
            page.route(f"**/api/jobs/{job}/results",
                       lambda route: route.fulfill(response=(r := route.fetch()), body=_edited(r.body())))
            page.goto(f"{server.url}/jobs/{job}")
            page.wait_for_selector("#convergence-table", timeout=60_000)
            row = page.locator('#convergence-table tbody tr[data-trial="1"]')
            assert "flagged" in row.get_attribute("class")
            assert row.get_attribute("data-self-check") == "fit-rejected"
            assert "fit-rejected" in row.inner_text()
            assert page.locator('#convergence-table tbody tr[data-trial="2"]').get_attribute(
                "data-self-check") == "not checked"
            assert "flagged" not in (page.locator('#convergence-table tbody tr[data-trial="0"]')
                                     .get_attribute("class") or "")
            summary = page.locator("#self-check-summary").inner_text()
            assert "1 trial(s) flagged" in summary and "#1 (fit-rejected)" in summary
        finally:
            ctx.close()
        guard.check()
