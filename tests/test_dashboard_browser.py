"""The dashboard in a real browser (issue 4).

Starts the real service (``python -m app.cli serve``, one worker) and drives Debian's
Chromium with Playwright for Python:

* the new-job form shows the API's validation message beside the field at fault;
* a job submitted from the form streams live updates (SSE step and progress events
  extend the plots in place), then shows every figure once done;
* the job page reconnects by itself after a server restart and finishes the job;
* the compare and body pages render all their plots;
* PNG and CSV downloads work;
* any console error, uncaught page error or request leaving localhost fails the test.

Screenshots go to ``artifacts/screenshots/``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dashboard_utils import (browser_fixtures, plot_report, require_browser, shot,  # noqa: E402
                             wait_page_following_job)

pytestmark = [pytest.mark.browser, pytest.mark.timeout(400)]

playwright_sync = require_browser()

# Figures the finished job page must show (ids of the plot elements).
DONE_FIGURES = [
    "rmse-pos", "rmse-vel", "rmse-J",
    "consistency-sc1-position", "consistency-sc2-position", "consistency-sc1-velocity", "consistency-sc2-velocity",
    "consistency-J", "J-final", "nees", "nis", "refine-hist", "psi-example", "orbits-3d", "trial-pos-err",
]


service, browser, page = browser_fixtures("dashboard", timeout_ms=30_000, accept_downloads=True)


def open_form(page, service):
    page.goto(service.base + "/")
    page.wait_for_function("document.querySelector('#f-steps') && document.querySelector('#f-steps').value !== ''")


def fill_small_job(page, *, steps: int, count: int, trials: int, seed: int = 3):
    page.fill("#f-steps", str(steps))
    page.fill("#f-mmae-grids-J2-count", str(count))
    page.fill("#f-trials", str(trials))
    page.fill("#f-seed", str(seed))


def assert_plots_ok(report, min_count):
    assert len(report) >= min_count, report
    for p in report:
        assert p["traces"] > 0 and p["points"] > 0, f"empty plot {p}"
        assert p["title"], f"plot without a title {p}"
        assert p["legend"], f"plot without a legend {p}"
        if not p["scene"]:
            assert p["xtitle"] and p["ytitle"], f"plot without axis labels {p}"
        assert p["width"] >= 300 and p["height"] >= 250, f"plot too small to read {p}"


def test_validation_error_beside_the_field(page, service):
    open_form(page, service)
    assert page.input_value("#f-preset") == "vesta-j2"
    page.fill("#f-orbits-0-e", "1.5")
    page.guard.allowed.append("status of 422")  # the browser logs the refused POST itself
    page.click("#submit-job")
    page.wait_for_function("document.querySelector('#err-orbits-0-e')?.textContent.length > 0")
    page.guard.allowed.clear()
    msg = page.text_content("#err-orbits-0-e")
    assert "less than 1" in msg, msg
    assert "invalid" in page.get_attribute("#f-orbits-0-e", "class")
    # the summary names the field in words; no other field is marked
    assert "Spacecraft 1 orbit" in page.text_content("#err-form")
    assert page.locator(".err:not(:empty)").count() == 1
    assert page.url.rstrip("/") == service.base  # not submitted
    shot(page, "home-validation-error", full_page=False)


def test_mismatch_preset_keeps_its_rotating_truth(page, service):
    """The form shows vesta-mismatch's C22/S22 truth and spin, and the job it submits keeps them."""
    open_form(page, service)
    page.select_option("#f-preset", "vesta-mismatch")
    page.wait_for_function("document.querySelector('#f-truth-coefficients-C22')?.checked === true")
    assert page.is_checked("#f-truth-coefficients-S22") and page.is_checked("#f-truth-coefficients-J3")
    assert page.input_value("#f-body-C22") == "0.003" and page.input_value("#f-body-S22") == "0.0005"
    assert float(page.input_value("#f-body-omega")) == pytest.approx(3.267105e-4, rel=1e-6)
    assert page.input_value("#f-truth-measurement_noise-range_variance") == ""  # null: the filter's R
    assert page.input_value("#f-truth-range_bias") == "0" and page.input_value("#f-truth-gm_offset") == "0"
    fill_small_job(page, steps=4, count=4, trials=1)
    page.fill("#f-truth-measurement_noise-range_variance", "4e-5")  # the range-rate one left blank: the filter's
    page.fill("#f-truth-range_bias", "0.01")
    page.click("#submit-job")
    page.wait_for_url("**/jobs/*")
    job_id = page.url.rstrip("/").split("/")[-1]
    scen = service.get(f"/api/jobs/{job_id}/scenario")
    assert scen["truth"]["coefficients"] == ["J2", "J3", "C22", "S22"]
    assert scen["truth"]["measurement_noise"] == {"range_variance": 4e-5,
                                                  "range_rate_variance": scen["measurement_noise"]["range_rate_variance"]}
    assert (scen["truth"]["range_bias"], scen["truth"]["gm_offset"]) == (0.01, 0.0)
    assert (scen["body"]["C22"], scen["body"]["S22"]) == (0.003, 0.0005) and scen["body"]["omega"] > 0
    assert scen["name"] == "vesta-mismatch" and scen["steps"] == 4


# The live phase, recorded by the page itself: Plotly.extendTraces and Plotly.react are wrapped (as
# Plotly is defined, before the page's scripts use it) so that every extension or redraw of the live
# Psi plot logs, once done, its points, the live title, the plot element, the J plot's points and
# what the checks read; one of the J2 plot logs the same (the page extends Psi, then J: on an idle
# machine a whole trial can arrive in one batch, and a log written only after the Psi extension
# never saw J). The redraws count because the page, when its plots are behind the stream, starts
# the newest trial's plots with the points that trial has sent (frontend/static/job.js): on an idle
# machine every live update can be such a start, with no extension at all.
# A loaded machine can leave the page's timers starved while it works through the stream (measured:
# 8 ticks of a 50 ms timer in 19 s) and its end comes before any poll; the log is written in the
# page's own work, so the checks read what the page showed, whenever they read it.
LIVE_RECORDER = """(() => {
  window.__liveLog = [];
  let plotly;
  const record = (target) => {  // after an extension of the live Psi or J2 plot: both plots' state
    if (!target || (target.id !== 'plot-live-psi' && target.id !== 'plot-live-J2')) return;
    const gd = document.getElementById('plot-live-psi');
    if (!gd || !gd.data) return;
    gd.__liveId = gd.__liveId || Math.random();
    const j = document.getElementById('plot-live-J2');
    window.__liveLog.push({n: gd.data[0].x.length, title: document.getElementById('live-title')?.textContent,
      element: gd.__liveId, j_points: j?.data?.[2]?.x?.length || 0, j_true_name: j?.data?.[3]?.name,
      threshold: gd.data[2]?.y?.[0], chips: document.querySelectorAll('#chips .chip').length,
      step_title: document.getElementById('step-title')?.textContent});
  };
  Object.defineProperty(window, 'Plotly', {configurable: true, get: () => plotly, set: (p) => {
    for (const name of ['extendTraces', 'react']) {
      const call = p[name];
      p[name] = function (gd, ...rest) {
        const out = call.call(this, gd, ...rest);
        Promise.resolve(out).then(() => record(typeof gd === 'string' ? document.getElementById(gd) : gd));
        return out;
      };
    }
    plotly = p;
  }});
})();"""


def live_growth(log: list[dict]) -> dict:
    """The first reading with >= 3 Psi points, and the first reading after it where the trace has
    grown, or a new trial's trace has started in the same element, with points in the J plot."""
    first = next((r for r in log if r["n"] >= 3), None)
    assert first is not None, f"the live Psi plot never had 3 points: {log[:5]}"
    later = log[log.index(first) + 1:]
    grown = next((r for r in later if (r["n"] > first["n"] or (r["title"] != first["title"] and r["n"] > 0))
                  and r["j_points"] > 0), None)
    assert grown is not None, f"the live Psi trace never grew after {first}: {later[:5]}"
    return {**grown, "n1": first["n"], "same_element": grown["element"] == first["element"]}


# long enough (30 x 40 000 hypothesis-steps, about 20 s on one worker) to be still running while the
# live checks read it, however fast the engine gets
TRIALS_LIVE = 30


def test_job_from_form_live_then_done(page, service):
    page.add_init_script(LIVE_RECORDER)
    open_form(page, service)
    # a few seconds per trial: long enough for step events to stream, short for CI
    fill_small_job(page, steps=200, count=200, trials=TRIALS_LIVE)
    page.click("#submit-job")
    page.wait_for_url("**/jobs/*")
    job_id = page.url.rstrip("/").split("/")[-1]
    job = service.get(f"/api/jobs/{job_id}")
    assert job["dashboard_url"] == f"/jobs/{job_id}"
    assert page.url == service.base + job["dashboard_url"]

    # live: SSE step events extend the Psi(t) and J plots in place (the page's own log, above)
    wait_page_following_job(page, "window.__liveLog?.some(r => r.n >= 3) ||"
                            " !!document.getElementById('convergence-table')",
                            service, job_id, live=False, what="3 live Psi points")
    shot(page, "job-live", full_page=False)

    # done: every figure of the paper
    wait_page_following_job(page, "!!document.getElementById('convergence-table')", service, job_id,
                            live=False, what="the convergence table")
    page.wait_for_function("document.getElementById('plot-orbits-3d').data !== undefined", timeout=120_000)
    # the static figures come from the server (liaison.figures), each in its own request
    page.wait_for_function("(ids) => ids.every(id => { const g = document.getElementById('plot-' + id);"
                           " return g && g.data; })", arg=DONE_FIGURES, timeout=120_000)
    live = live_growth(page.evaluate("window.__liveLog"))
    assert live["same_element"], f"plot was replaced: {live}"
    assert live["j_points"] > 0, live
    assert live["j_true_name"] == "true value", live
    assert live["threshold"] == 10, live  # threshold line
    assert live["chips"] == TRIALS_LIVE, live
    assert "Running trial" in live["step_title"], live
    report = plot_report(page)
    ids = {p["id"] for p in report}
    for fig in DONE_FIGURES:
        assert f"plot-{fig}" in ids, (fig, sorted(ids))
    assert_plots_ok(report, len(DONE_FIGURES))
    assert page.evaluate("document.getElementById('plot-rmse-pos').layout.yaxis.type") == "log"
    assert page.evaluate("document.getElementById('plot-rmse-vel').layout.yaxis.type") == "log"
    names = page.evaluate("document.getElementById('plot-consistency-sc1-position').data.map(t => t.name)")
    assert {"Monte Carlo trials", "estimated ±3σ", "empirical ±3σ"} <= set(names)
    rows = page.locator("#convergence-table tbody tr").count()
    assert rows == TRIALS_LIVE
    assert page.text_content("#outlier-summary")
    assert "succeeded" in page.text_content("#job-badge")
    shot(page, "job-done-top", full_page=False)
    shot(page, "job-done")

    # downloads: CSV built from the plotted data, PNG from Plotly
    card = page.locator('[data-figure="rmse-pos"]')
    with page.expect_download() as dl:
        card.locator(".fig-bar button", has_text="CSV").click()
    csv_path = dl.value.path()
    head = Path(csv_path).read_text().splitlines()
    assert head[0].startswith("trace,index,") and len(head) > 10
    with page.expect_download() as dl:
        card.locator(".fig-bar button", has_text="PNG").click()
    assert Path(dl.value.path()).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with page.expect_download() as dl:
        card.locator(".fig-bar button", has_text="JSON").click()
    assert b'"traces"' in Path(dl.value.path()).read_bytes()

    # the home list shows it with its convergence rate
    page.goto(service.base + "/")
    row = page.locator(f'tr[data-job-id="{job_id}"]')
    row.wait_for()
    assert "succeeded" in row.text_content() and "%" in row.text_content()
    shot(page, "home", full_page=False)


def test_page_opened_mid_trial_backfills_from_t0(page, service):
    """Issue 9, defect 10: a job page opened while a trial runs draws that trial from its first step."""
    import sqlite3

    job = service.request("POST", "/api/jobs", {"scenario": _small("vesta-j2", service, steps=800, count=400,
                                                                   bank_only=True),
                                                 "trials": 3, "seed": 5})
    db = f"file:{service.data_dir / 'liaison.sqlite'}?mode=ro"

    def steps_so_far():
        con = sqlite3.connect(db, uri=True, timeout=30)
        try:
            return con.execute("SELECT COUNT(*) FROM event WHERE job_id = ? AND type = 'step' AND trial_index = 0",
                               (job["id"],)).fetchone()[0]
        finally:
            con.close()

    seen, deadline = None, time.monotonic() + 120  # follows the job: fails only if it stalls for 120 s
    while steps_so_far() < 40:
        progress = service.job_progress(job["id"])
        assert progress[0] not in ("succeeded", "failed", "cancelled"), f"the job ended first: {progress}"
        if progress != seen:
            seen, deadline = progress, time.monotonic() + 120
        assert time.monotonic() < deadline, f"trial 0 never got going (last: {seen})"
        time.sleep(0.1)
    page.goto(service.base + job["dashboard_url"])
    wait_page_following_job(page, "(() => { const g = document.getElementById('plot-live-psi');"
                            " return g && g.data && g.data[0].x.length >= 40; })()", service, job["id"],
                            what="trial 0's first 40 steps")
    xs = page.evaluate("document.getElementById('plot-live-psi').data[0].x.slice(0, 3)")
    scenario = service.get(f"/api/jobs/{job['id']}/scenario")
    from liaison.scenario import Scenario

    dt_h = Scenario.model_validate(scenario).dt / 3600
    assert abs(xs[0] - dt_h) < 1e-9 * max(1.0, dt_h), (xs, dt_h)  # the first point is step 1, at t0 + dt
    service.request("POST", f"/api/jobs/{job['id']}/cancel")


def test_reconnects_after_server_restart(page, service):
    job = service.request("POST", "/api/jobs", {"scenario": _small("vesta-j2", service, steps=200, count=200,
                                                                   bank_only=True),
                                                 "trials": TRIALS_LIVE, "seed": 11})
    page.goto(service.base + job["dashboard_url"])
    # every wait follows the work (the job's progress, the page's state), with generous limits for
    # what only the browser does, so that a loaded machine cannot fail it
    wait_page_following_job(page, "(() => { const g = document.getElementById('plot-live-psi');"
                            " return g && g.data && g.data[0].x.length >= 2; })()", service, job["id"],
                            what="2 live Psi points")
    # the outage makes the browser log refused connections; those are expected now only
    page.guard.allowed += ["ERR_CONNECTION_REFUSED", "ERR_EMPTY_RESPONSE", "ERR_CONNECTION_RESET",
                           "ERR_INCOMPLETE_CHUNKED_ENCODING", "status of 503", "status of 502"]
    service.stop()
    # the restart is meaningful only if it cut the job short: the database says so
    status, done = service_db_job(service, job["id"])
    assert status not in ("succeeded", "failed", "cancelled") and done < TRIALS_LIVE, (status, done)
    page.wait_for_selector("#conn-banner:not(.hidden)", timeout=60_000)  # the page's own SSE error
    assert "reconnecting" in page.text_content("#conn-banner")
    shot(page, "job-reconnecting", full_page=False)
    service.start()
    # EventSource retries after at most 10 s (frontend/static/common.js); then the stream opens
    page.wait_for_selector("#conn-banner.hidden", state="attached", timeout=120_000)
    assert service.wait_job(job["id"])["status"] == "succeeded"  # the trials, however slow the machine
    # the page learns the end by its stream; then it fetches the results and draws them
    page.wait_for_function("document.getElementById('job-badge')?.textContent.includes('succeeded')",
                           timeout=120_000)
    page.wait_for_selector("#convergence-table", timeout=180_000)
    page.guard.allowed.clear()
    assert "succeeded" in page.text_content("#job-badge")
    shot(page, "job-after-restart", full_page=False)


def service_db_job(service, job_id) -> tuple[str, int]:
    """(status, trials done) of a job read from the database itself (the server may be down)."""
    import sqlite3

    con = sqlite3.connect(f"file:{service.data_dir / 'liaison.sqlite'}?mode=ro", uri=True, timeout=30)
    try:
        status = con.execute("SELECT status FROM job WHERE id = ?", (job_id,)).fetchone()[0]
        done = con.execute("SELECT COUNT(*) FROM task WHERE job_id = ? AND kind = 'trial' AND status = 'succeeded'",
                           (job_id,)).fetchone()[0]
        return status, done
    finally:
        con.close()


def _small(preset, service, *, steps, count, bank_only=False):
    """A preset with ``steps`` steps and ``count`` hypotheses; ``bank_only`` runs the bank to the
    end (no hand-over, no smoother), so Psi streams at every step and a trial lasts long enough
    for the live checks (the default pipeline's trial is a fraction of a second)."""
    s = service.get(f"/api/presets/{preset}")
    s["steps"] = steps
    s["mmae"]["grids"]["J2"]["count"] = count
    if bank_only:
        s["estimator"].update(handover="none", smoother=False)
    return s


def test_compare_page(page, service):
    ids = []
    for preset in ("ceres-j2", "vesta-j2"):
        job = service.request("POST", "/api/jobs", {"scenario": _small(preset, service, steps=40, count=30),
                                                     "trials": 3, "seed": 5})
        ids.append(job["id"])
    for i in ids:
        assert service.wait_job(i)["status"] == "succeeded"
    page.goto(service.base + f"/compare?jobs={ids[0]},{ids[1]}")
    page.wait_for_selector("#compare-table")
    page.wait_for_function("document.querySelectorAll('.js-plotly-plot').length >= 6")
    report = plot_report(page)
    assert_plots_ok(report, 6)
    pos = page.evaluate("document.getElementById('plot-cmp-rmse-pos').data.map(t => t.name)")
    assert any("ceres" in n for n in pos) and any("vesta" in n for n in pos), pos
    assert page.locator("#compare-table tbody tr").count() == 2
    shot(page, "compare")


def test_body_page(page, service):
    page.goto(service.base + "/body")
    page.wait_for_function("document.querySelectorAll('.js-plotly-plot').length >= 4 &&"
                           " document.getElementById('plot-field-alpha-J2').data")
    report = plot_report(page)
    assert_plots_ok(report, 4)
    shot(page, "body-vesta")
    page.select_option("#b-body", "Ceres")
    page.wait_for_function("document.getElementById('plot-field-g').layout.title.text.includes('Ceres')")
    shot(page, "body-ceres", full_page=False)
    # a bad grid size: the API's message appears beside the input, in plain words
    assert "must be greater than or equal to 11" in _refused_field(page, "b-n", "5")
    assert not page.is_hidden("#page-error")


def _refused_field(page, input_id: str, value: str) -> str:
    """Submit the body form with ``value`` in ``input_id``; the API's 422 message shown beside it."""
    page.fill(f"#{input_id}", value)
    page.guard.allowed.append("status of 422")
    page.click("#field-form button[type=submit]")
    page.wait_for_function(f"document.getElementById('err-{input_id}').textContent.length > 0")
    page.guard.allowed.clear()
    return page.text_content(f"#err-{input_id}")


def _plotted_z(page, plot_id):
    """The z grid of a plot's first trace as a float array (NaN for the masked body)."""
    import numpy as np

    z = page.evaluate(f"Array.from(document.getElementById('{plot_id}').data[0].z, r => Array.from(r))")
    return np.array([[np.nan if v is None else v for v in row] for row in z], float)


def test_body_page_rotating_field(page, service):
    """A triaxial body on the body page: the tesseral maps appear with C22, S22 from the
    bodies list (and the hint says where they come from), turning the body by 90 degrees
    turns the drawn equatorial map by 90 degrees on the grid, a C22 typed in changes the
    maps, a bad C22 is refused beside its input, and a zonal body has no tesseral maps."""
    import numpy as np

    page.goto(service.base + "/body")
    page.wait_for_function("document.getElementById('plot-field-alpha-J2')?.data")
    assert page.input_value("#b-C22") == "0" and page.query_selector("#plot-field-alpha-22") is None
    assert "Table 1" in page.text_content("#b-source")
    # the rotating preset's body: its illustrative C22, S22 and Dawn's spin
    page.select_option("#b-body", "vesta-mismatch")
    page.wait_for_function("document.getElementById('plot-field-alpha-22')?.data &&"
                           " document.getElementById('plot-field-g22')?.data")
    assert page.input_value("#b-C22") == "0.003" and page.input_value("#b-S22") == "0.0005"
    source = page.text_content("#b-source")
    assert "illustrative" in source and "not Dawn's" in source and "VESTA20H" in source
    assert "period 5.342 h" in page.text_content("#b-angle-info")
    assert_plots_ok(plot_report(page), 6)
    # the equator at W = 0 and at W = 90 degrees: M90[j, i] = M0[n-1-i, j]
    page.select_option("#b-plane", "xy")
    page.fill("#b-n", "41")
    page.click("#field-form button[type=submit]")
    page.wait_for_function("document.getElementById('plot-field-g').data[0].z.length === 41")
    g0, a0 = _plotted_z(page, "plot-field-g"), _plotted_z(page, "plot-field-alpha-22")
    shot(page, "body-vesta-c22-equator")
    page.fill("#b-angle_deg", "90")  # a range input: fill sets it and fires input and change
    page.wait_for_function("document.getElementById('plot-field-g').layout.title.text.includes('W = 90')")
    assert "t = 1.336 h after W₀" in page.text_content("#b-angle-info")
    g90, a90 = _plotted_z(page, "plot-field-g"), _plotted_z(page, "plot-field-alpha-22")
    np.testing.assert_allclose(g90, g0[::-1, :].T, rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose(a90, a0[::-1, :].T, rtol=1e-12, equal_nan=True)
    assert np.nanmax(np.abs(g90 - g0)) > 1e-3 * np.nanmax(g0)
    shot(page, "body-vesta-c22-turned")
    # a C22 of one's own: the body becomes custom and the tesseral share grows
    page.fill("#b-C22", "0.01")
    assert page.input_value("#b-body") == "" and "your own" in page.text_content("#b-source")
    page.click("#field-form button[type=submit]")
    page.wait_for_function("document.getElementById('plot-field-g').layout.title.text.includes('custom body')")
    assert np.nanmax(_plotted_z(page, "plot-field-alpha-22")) > 2 * np.nanmax(a90)
    card = page.locator('[data-figure="field-alpha-22"]')
    with page.expect_download() as dl:
        card.locator(".fig-bar button", has_text="CSV").click()
    rows = Path(dl.value.path()).read_text().splitlines()
    assert rows[0].startswith("trace,index,x (km),y (km),z") and len(rows) >= 1 + 41 * 41
    with page.expect_download() as dl:
        card.locator(".fig-bar button", has_text="PNG").click()
    assert Path(dl.value.path()).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a bad C22: the API's message beside the input
    assert "less than or equal to 1" in _refused_field(page, "b-C22", "2")
    # back to the paper's zonal Vesta: no tesseral maps
    page.select_option("#b-body", "vesta")
    page.wait_for_function("!document.getElementById('plot-field-alpha-22') &&"
                           " document.getElementById('plot-field-g').layout.title.text.includes('J₂ and J₃ exaggerated')")
    assert page.query_selector("#plot-field-g22") is None and page.input_value("#b-C22") == "0"
