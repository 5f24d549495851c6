"""The body page's degree-N field in a real browser (issue 29, item 5).

Debian's Chromium (Playwright) against the real service: VESTA20H to degree 8 drawn
(Figure 1 of the whole field, the non-central part, one alpha map per degree up to the
chosen one and the rest, the spectrum), the plotted numbers equal to the API's, the values
table shown; a Kaula draw with its Kaula line; a bad degree refused beside its input.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dashboard_utils import browser_fixtures, plot_report, require_browser, shot  # noqa: E402

pytestmark = [pytest.mark.browser, pytest.mark.timeout(300)]

playwright_sync = require_browser()


service, browser, page = browser_fixtures("bodyfield", timeout_ms=60_000)


def _sh_plots(page):
    return [p for p in plot_report(page) if p["id"].startswith("plot-sh-")]


def _z(page, plot_id):
    z = page.evaluate(f"Array.from(document.getElementById('{plot_id}').data[0].z, r => Array.from(r))")
    return np.array([[np.nan if v is None else v for v in row] for row in z], float)


def test_degree8_vesta_field_drawn(page, service):
    page.goto(service.base + "/body")
    page.wait_for_function("document.getElementById('plot-field-alpha-J2') && document.getElementById('plot-field-alpha-J2').data")
    assert page.input_value("#sh-kind") == "VESTA20H" and page.input_value("#sh-degree") == "8"
    page.fill("#sh-n", "41")
    page.click("#sh-form button[type=submit]")
    page.wait_for_function("document.getElementById('plot-sh-spectrum') && document.getElementById('plot-sh-spectrum').data")
    ids = {p["id"] for p in _sh_plots(page)}
    assert ids == {"plot-sh-g", "plot-sh-nc", "plot-sh-spectrum", "plot-sh-alpha-2", "plot-sh-alpha-3",
                   "plot-sh-alpha-4", "plot-sh-alpha-rest"}, ids
    for p in _sh_plots(page):
        assert p["traces"] > 0 and p["points"] > 0 and p["title"] and p["svg"], p
        assert p["width"] >= 300 and p["height"] >= 250, p
    # the plotted numbers are the API's
    d = service.request("POST", "/api/bodies/field-sh", {"field": {"kind": "VESTA20H", "degree": 8}, "n": 41,
                                                         "exaggeration": 20, "split_degree": 4, "extent_radii": 3,
                                                         "angle_deg": 0, "plane": "xz"})
    for plot_id, key in (("plot-sh-g", "g_total"), ("plot-sh-nc", "g_noncentral")):
        want = np.array([[np.nan if v is None else v for v in row] for row in d[key]], float)
        np.testing.assert_array_equal(_z(page, plot_id), want)
    rest = np.array([[np.nan if v is None else v for v in row] for row in d["alpha"]["rest"]], float)
    np.testing.assert_array_equal(_z(page, "plot-sh-alpha-rest"), rest)
    assert page.evaluate("document.getElementById('plot-sh-alpha-rest').layout.title.text").endswith("degrees 5-8")
    spec = page.evaluate("document.getElementById('plot-sh-spectrum').data[0]")
    assert spec["x"] == list(range(2, 9)) and np.allclose(spec["y"], d["spectrum"]["rms"][1:], rtol=0)
    # the values table: the field, its degree and the largest shares
    values = page.text_content("#sh-values-table")
    assert "VESTA20H to degree 8" in values and "max α of degree 2" in values and "max α of degrees 5-8" in values
    shown = page.evaluate("Array.from(document.querySelectorAll('#sh-values-table tr'), r => r.lastChild.textContent)")
    assert len(shown) == 5 + 4 and float(shown[4]) == pytest.approx(d["max"]["g_noncentral_over_central"], rel=1e-3)
    shot(page, "body-degree8-vesta20h")


def test_kaula_draw_and_refusal(page, service):
    page.goto(service.base + "/body")
    page.wait_for_function("document.getElementById('sh-kind')")
    page.select_option("#sh-kind", "kaula")
    assert page.is_visible("#sh-K") and page.is_visible("#sh-seed") and page.is_hidden("#sh-table")
    page.fill("#sh-degree", "12")
    page.fill("#sh-K", "0.02")
    page.fill("#sh-seed", "7")
    page.fill("#sh-n", "31")
    page.click("#sh-form button[type=submit]")
    page.wait_for_function("document.getElementById('plot-sh-spectrum') && document.getElementById('plot-sh-spectrum').data.length == 2")
    kaula = page.evaluate("document.getElementById('plot-sh-spectrum').data[1]")
    assert kaula["name"].startswith("Kaula rule") and np.allclose(kaula["y"], [0.02 / n**2 for n in kaula["x"]])
    assert "Kaula draw K = 0.02, degree 12, seed 7" in page.text_content("#sh-values-table")
    # degree beyond the limit: refused beside the degree input, naming the field
    page.fill("#sh-degree", "201")
    page.guard.allowed.append("status of 422")
    page.click("#sh-form button[type=submit]")
    page.wait_for_function("document.getElementById('err-sh-degree').textContent.length > 0")
    assert "field.kaula.degree" in page.text_content("#err-sh-degree")
    assert "200" in page.text_content("#err-sh-degree")
    assert not page.is_hidden("#sh-error")
    shot(page, "body-degree-n-kaula", full_page=False)
