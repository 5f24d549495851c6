"""The study page in a real browser: cells fill in live, heatmaps and line plots with bands,
a click on a cell opens its campaign, a bad study shows the message naming the field."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dashboard_utils import browser_fixtures, plot_report, require_browser, shot  # noqa: E402
from service_utils import small_scenario  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

playwright_sync = require_browser()

FIGURES = ["plot-study-convergence", "plot-study-efficiency", "plot-study-crlb", "plot-study-rmse"]


# one Chromium for the module (it was one per test), a new context per test
service, browser, page = browser_fixtures("study-browser", timeout_ms=60_000, accept_downloads=True)


def body(axes, name="browser"):
    return {"name": name, "base": small_scenario(steps=8, count=12), "axes": axes, "trials": 2, "seed": 4}


def test_heatmaps_fill_in_live_and_a_click_opens_the_campaign(page, service):
    st = service.request("POST", "/api/studies", body([{"path": "measurement_noise.range_variance", "values": [1e-6, 1e-5]},
                                                        {"path": "orbits.1.i", "values": [60, 90, 120]}]))
    page.goto(service.base + st["dashboard_url"])
    page.wait_for_function("document.querySelector('#cells-done') && "
                           "document.querySelector('#cells-done').textContent.startsWith('6 of 6')", timeout=120_000)
    page.wait_for_function("""() => { const gd = document.getElementById('plot-study-crlb');
        return gd && gd.data && gd.data[0].z.flat().every(v => v !== null); }""")
    report = {r["id"]: r for r in plot_report(page)}
    for fid in FIGURES:
        assert report[fid]["traces"] == 1, report
    z = page.evaluate("document.getElementById('plot-study-convergence').data[0].z")
    assert len(z) == 2 and len(z[0]) == 3 and all(0 <= v <= 1 for row in z for v in row)
    shot(page, "study-heatmaps")
    with page.expect_download() as dl:
        page.click("#plot-study-crlb >> xpath=.. >> button:text('CSV')")
    assert dl.value.suggested_filename.endswith(".csv")
    job_of_cell_4 = service.get(f"/api/studies/{st['id']}")["cells"][4]["job_id"]  # row 1, column 1
    page.evaluate("""() => { const gd = document.getElementById('plot-study-convergence');
        gd.emit('plotly_click', {points: [{x: gd.data[0].x[1], y: gd.data[0].y[1], pointIndex: [1, 1]}]}); }""")
    page.wait_for_url(f"**/jobs/{job_of_cell_4}")


def test_one_axis_line_plots_with_bands_and_a_bad_study(page, service):
    st = service.request("POST", "/api/studies", body([{"path": "orbits.1.i", "values": [60, 90, 120]}], "line"))
    page.goto(service.base + st["dashboard_url"])
    page.wait_for_function("document.querySelector('#cells-done')?.textContent.startsWith('3 of 3')", timeout=120_000)
    page.wait_for_function("""() => { const gd = document.getElementById('plot-study-convergence');
        return gd && gd.data && gd.data.length === 3 && gd.data[2].y.every(v => v !== null); }""")
    bands = page.evaluate("document.getElementById('plot-study-convergence').data.map(t => t.y)")
    assert all(lo <= y <= hi for lo, y, hi in zip(bands[1], bands[2], bands[0]))
    shot(page, "study-lines")
    page.goto(service.base + "/studies")
    page.wait_for_selector(f"tr[data-study-id='{st['id']}']")
    bad = body([{"path": "orbits.1.i", "values": [60, 200]}])
    page.fill("#study-json", __import__("json").dumps(bad))
    page.guard.allowed.append("422")
    page.click("#submit-study")
    page.wait_for_function("document.querySelector('#study-error') && !document.querySelector('#study-error').classList.contains('hidden')")
    msg = page.text_content("#study-error")
    assert "cells.1.orbits.1.i" in msg and "cell 1 (orbits.1.i = 200)" in msg, msg


def test_bounds_only_map(page, service):
    st = service.request("POST", "/api/studies", {**body([{"path": "orbits.1.i", "values": [60, 90]},
                                                          {"path": "duration_periods", "values": [1, 2]}], "bounds"),
                                                  "mode": "bounds"})
    page.goto(service.base + st["dashboard_url"])
    page.wait_for_function("document.querySelector('#cells-done')?.textContent.startsWith('4 of 4')", timeout=120_000)
    page.wait_for_function("""() => { const gd = document.getElementById('plot-study-crlb-rel');
        return gd && gd.data && gd.data[0].z.flat().every(v => v !== null); }""")
    ids = sorted(r["id"] for r in plot_report(page))
    assert ids == ["plot-study-crlb", "plot-study-crlb-rel"]
