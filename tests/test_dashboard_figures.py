"""The finished job page draws the figures liaison.figures built (issue 10 item 4): every
static figure card fetches /api/jobs/{id}/figures/{name} and plots exactly that, and the
statistics switch asks for the other set. Real service, Debian's Chromium via Playwright."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dashboard_utils import browser_fixture, Guard, Service, plot_report, require_browser, shot  # noqa: E402
from service_utils import small_scenario  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

playwright_sync = require_browser()

browser = browser_fixture()

SERVER_FIGURES = {  # element id -> liaison.figures name
    "rmse-pos": "rmse_position", "rmse-vel": "rmse_velocity", "rmse-J": "rmse_J",
    "consistency-sc1-position": "consistency_sc1_position", "consistency-sc2-velocity": "consistency_sc2_velocity",
    "consistency-J": "consistency_J", "J-final": "final_J", "nees": "nees", "nis": "nis", "anees": "anees",
    "refine-hist": "refinements", "psi-example": "psi",
}

TRACES = "(id) => document.getElementById('plot-' + id).data.map(t => [t.name, Array.from(t.y || []).slice(-3)])"


def _expected(svc, job_id, name, over):
    fig = svc.get(f"/api/jobs/{job_id}/figures/{name}?over={over}")
    return fig["layout"]["title"]["text"], [[t.get("name"), list(t.get("y") or [])[-3:]] for t in fig["data"]]


def test_finished_job_page_draws_the_python_figures(tmp_path, browser):
    svc = Service(tmp_path / "data").start()
    try:
        job = svc.request("POST", "/api/jobs", {"scenario": small_scenario(trials=3, steps=12, seed=7)})  # both verdicts
        assert svc.wait_job(job["id"], timeout=180)["status"] == "succeeded"
        ctx = browser.new_context(viewport={"width": 1366, "height": 768})
        try:
            page = ctx.new_page()
            page.set_default_timeout(30_000)
            guard = Guard(page)
            page.goto(f"{svc.base}/jobs/{job['id']}")
            ids = list(SERVER_FIGURES)
            page.wait_for_function("(ids) => ids.every(id => { const g = document.getElementById('plot-' + id);"
                                   " return g && g.data; })", arg=ids)
            cards = page.evaluate("Array.from(document.querySelectorAll('[data-server-figure]'))"
                                  ".map(c => [c.dataset.figure, c.dataset.serverFigure])")
            assert {k: v for k, v in cards if k in SERVER_FIGURES} == SERVER_FIGURES
            for el_id, name in SERVER_FIGURES.items():
                title, traces = _expected(svc, job["id"], name, "converged")
                assert page.evaluate(f"document.getElementById('plot-{el_id}').layout.title.text") == title
                assert page.evaluate(TRACES, el_id) == traces, el_id
            report = {r["id"]: r for r in plot_report(page)}
            assert report["plot-consistency-sc1-position"]["height"] >= 500  # the card's "tall" size
            assert report["plot-rmse-pos"]["xtitle"] == "time since t₀ (h)"

            page.select_option("#stats-set", "all")  # the switch asks the server for the other set
            page.wait_for_function("document.querySelector('#done p.hint')?.textContent.includes('all trials')")
            page.wait_for_function("document.getElementById('plot-nees') && document.getElementById('plot-nees').data")
            title, traces = _expected(svc, job["id"], "nees", "all")
            assert page.evaluate("document.getElementById('plot-nees').layout.title.text") == title
            assert "all trials" in title or " all " in title
            assert page.evaluate(TRACES, "nees") == traces
            shot(page, "job-python-figures")
        finally:
            ctx.close()
        guard.check()
    finally:
        svc.stop()
