"""Issue 26, "also seen": the job page says "workers starting" while the workers load the
engine, and a finished job's page never shows the "Live" section (real service, real worker
process, headless Chromium)."""

from __future__ import annotations


import pytest

from dashboard_utils import Guard, browser_fixture, require_browser
from service_utils import run_migrate, running_server, small_scenario, start_worker, stop, wait_for

pytestmark = [pytest.mark.browser]

playwright_sync = require_browser()

SLOW_WARM_UP = ("import time, app.executors as e\n"
                "_warm = e.LocalExecutor.warm_up\n"
                "e.LocalExecutor.warm_up = lambda self: (time.sleep(6), _warm(self))[1]")

LIVE_WATCH = """
window.__liveShown = false;
new MutationObserver(() => {
  const s = document.getElementById('live');
  if (s && !s.classList.contains('hidden')) window.__liveShown = true;
}).observe(document, {subtree: true, childList: true, attributes: true});
"""


browser = browser_fixture()


def test_workers_starting_then_a_finished_page_without_the_live_heading(tmp_path, browser):
    d = tmp_path / "data"
    run_migrate(d)
    with running_server(d, workers=0) as server, server.client() as c:
        job = c.post("/api/jobs", json={"scenario": small_scenario(trials=1)}).json()
        assert c.get("/api/health").json()["workers_starting"] == 0
        w = start_worker(d, code=SLOW_WARM_UP)
        ctx = browser.new_context()
        page = ctx.new_page()
        guard = Guard(page)
        try:
            wait_for(lambda: c.get("/api/health").json()["workers_starting"] == 1, timeout=30,
                     what="health to count the starting worker")
            page.goto(f"{server.url}/jobs/{job['id']}")
            note = page.locator("#workers-note")
            note.wait_for(state="visible", timeout=10_000)
            assert "Workers starting" in note.inner_text()
            wait_for(lambda: c.get(f"/api/jobs/{job['id']}").json()["status"] == "succeeded", timeout=120,
                     what="the job to finish once the worker is ready")
            assert c.get("/api/health").json()["workers_starting"] == 0

            page.add_init_script(LIVE_WATCH)
            page.goto(f"{server.url}/jobs/{job['id']}")
            page.locator("#done").wait_for(state="visible", timeout=60_000)
            assert page.evaluate("window.__liveShown") is False  # before: visible ~4 s before the results
        finally:
            ctx.close()
            assert stop(w) == 0
        guard.check()
    assert not list((d / ".workers").glob("*.json"))  # a stopped worker leaves no state behind
