"""The home page's truth-field input (issue 29, item 2) in a real browser: the chosen field
(VESTA20H, or Kaula K with a degree) reaches the stored scenario of the queued job, the
server's refusal of a bad degree is shown beside the degree input, and "none" sends no field."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dashboard_utils import browser_fixtures, require_browser  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

playwright_sync = require_browser()


service, browser, page = browser_fixtures("homefield", timeout_ms=60_000)


def _open(page, service):
    page.goto(service.base + "/")
    page.wait_for_function("document.querySelector('#f-steps') && document.querySelector('#f-steps').value !== ''")
    page.fill("#f-steps", "6")
    page.fill("#f-mmae-grids-J2-count", "12")
    page.fill("#f-trials", "1")


def _submit_job(page) -> int:
    page.click("#submit-job")
    page.wait_for_function("location.pathname.startsWith('/jobs/') || "
                           "(document.getElementById('err-form') && document.getElementById('err-form').textContent)")
    assert re.search(r"/jobs/\d+$", page.url), page.text_content("#err-form")
    return int(page.url.rsplit("/", 1)[1])


def test_truth_field_reaches_the_stored_scenario(page, service):
    _open(page, service)
    assert page.input_value("#f-truth-field") == "none"
    assert page.is_disabled("#f-truth-field-degree")
    page.select_option("#f-truth-field", "VESTA20H")
    assert not page.is_disabled("#f-truth-field-degree")
    page.fill("#f-truth-field-degree", "6")
    job = _submit_job(page)
    scen = service.get(f"/api/jobs/{job}/scenario")
    assert scen["truth"]["field"] == {"degree": 6, "coefficients": "VESTA20H", "power_law": None}, scen["truth"]
    # and the job page says so
    page.wait_for_function("(document.getElementById('job-info') || {}).textContent?.includes('truth field')")
    assert "truth field to degree 6 (VESTA20H)" in page.text_content("#job-info")
    # the queued job's scenario is the form's: a Kaula field with its K and degree
    _open(page, service)
    page.select_option("#f-truth-field", "kaula")
    page.fill("#f-truth-field-degree", "10")
    page.fill("#f-truth-field-power_law-K", "0.002")
    job = _submit_job(page)
    field = service.get(f"/api/jobs/{job}/scenario")["truth"]["field"]
    assert field["degree"] == 10 and field["coefficients"] is None and field["power_law"]["K"] == 0.002, field
    page.wait_for_function("(document.getElementById('job-info') || {}).textContent?.includes('truth field')")
    assert "truth field to degree 10 (Kaula draws K = 0.002)" in page.text_content("#job-info")
    # none: no field in the stored scenario at all
    _open(page, service)
    page.select_option("#f-truth-field", "none")
    job = _submit_job(page)
    assert "field" not in service.get(f"/api/jobs/{job}/scenario")["truth"]


def test_bad_truth_field_refused_beside_its_input(page, service):
    _open(page, service)
    page.select_option("#f-truth-field", "kaula")
    page.fill("#f-truth-field-degree", "500")
    page.fill("#f-truth-field-power_law-K", "0.002")
    page.guard.allowed.append("status of 422")
    page.click("#submit-job")
    page.wait_for_function("document.getElementById('err-truth-field-degree').textContent.length > 0")
    assert "200" in page.text_content("#err-truth-field-degree")
    assert "invalid" in page.get_attribute("#f-truth-field-degree", "class")
    # VESTA20H beyond its degree 8 without a K: the server names the degree
    page.select_option("#f-truth-field", "VESTA20H")
    page.fill("#f-truth-field-degree", "12")
    page.fill("#f-truth-field-power_law-K", "")
    page.click("#submit-job")
    page.wait_for_function("document.getElementById('err-truth-field-degree').textContent.includes('table')")
    # a K of -1: refused beside K
    page.select_option("#f-truth-field", "kaula")
    page.fill("#f-truth-field-degree", "10")
    page.fill("#f-truth-field-power_law-K", "-1")
    page.click("#submit-job")
    page.wait_for_function("document.getElementById('err-truth-field-power_law-K').textContent.length > 0")
    page.guard.allowed.clear()
