"""The explicit estimated set (``estimator.estimate``) and the priors of off-grid coefficients
(issue 12, point 3): defaults unchanged, every refusal naming its field, in the engine, the CLI
and the service."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from liaison.errors import format_validation_error
from liaison.catalog import PRESET_NAMES, get_preset
from liaison.scenario import Scenario

LIAISON = str(Path(sys.executable).parent / "liaison")


def _c22_payload(**estimator) -> dict:
    """vesta-mismatch's rotating truth with a J2-only grid, estimating J2, C22, S22."""
    d = get_preset("vesta-mismatch").model_dump(mode="json")
    d["mmae"]["grids"].pop("J3")
    d["estimator"].update(estimate=["J2", "C22", "S22"], smoother=False,
                          priors={"C22": {"mean": 0.0, "sigma": 5e-3}, "S22": {"mean": 0.0, "sigma": 5e-3}})
    d["estimator"].update(estimator)
    return d


def _errors(payload) -> str:
    with pytest.raises(ValidationError) as info:
        Scenario.model_validate(payload)
    return format_validation_error(info.value)


def test_the_default_estimated_set_is_the_grid():
    for name in PRESET_NAMES:
        s = get_preset(name)
        if name == "vesta-c22":
            continue
        assert s.estimator.estimate is None and s.estimator.priors == {}
        assert s.estimated == list(s.mmae.grids) and s.estimated_off_grid == [] and not s.filter_rotates
        assert set(s.true_coefficients()) == {"J2", "J3"}  # unchanged: the zonal truth values
    explicit = get_preset("vesta-j2j3").model_dump()
    explicit["estimator"]["estimate"] = ["J3", "J2"]  # any order: the state order is canonical
    assert Scenario.model_validate(explicit).estimated == ["J2", "J3"]


def test_off_grid_coefficients_follow_the_grid_in_the_state_order():
    s = Scenario.model_validate(_c22_payload(estimate=["S22", "C22", "J2"]))
    assert s.estimated == ["J2", "C22", "S22"] and s.estimated_off_grid == ["C22", "S22"] and s.filter_rotates
    assert s.prior_of("C22") == (0.0, 5e-3)
    assert s.true_coefficients() == {"J2": 0.031779, "J3": -3.31055e-3, "C22": 3e-3, "S22": 5e-4}
    assert s.filter_fixed_coefficients() == {"J3": -3.31055e-3}  # J3 known; C22, S22 estimated


@pytest.mark.parametrize("change, field, fragment", [
    ({"estimate": ["J2", "C33"]}, "estimator.estimate.1", "'J2', 'J3', 'C22' or 'S22'"),
    ({"estimate": ["C22", "S22"]}, "estimator.estimate", "J2 has a grid (mmae.grids.J2) but is not estimated"),
    ({"estimate": ["J2", "C22", "C22"]}, "estimator.estimate", "duplicate"),
    ({"priors": {"C22": {"mean": 0.0, "sigma": 5e-3}}}, "estimator.priors",
     "S22 is estimated but not on the grid: give its prior mean and sigma in estimator.priors.S22"),
    ({"priors": {"C22": {"mean": 0.0, "sigma": 5e-3}, "S22": {"mean": 0.0, "sigma": 5e-3},
                 "J2": {"mean": 0.03, "sigma": 1e-3}}}, "estimator.priors.J2", "J2 is on the grid"),
    ({"estimate": ["J2", "C22"]}, "estimator.priors.S22", "S22 has a prior but is not estimated"),
    ({"priors": {"C22": {"mean": 0.0, "sigma": 0.0}, "S22": {"mean": 0.0, "sigma": 5e-3}}},
     "estimator.priors.C22.sigma", "greater than 0"),
    ({"handover": "none"}, "estimator.handover", "cannot be 'none'"),
    ({"filter": "ekf"}, "estimator.filter", "needs filter 'ukf'"),
])
def test_refusals_name_the_field(change, field, fragment):
    msg = _errors(_c22_payload(**change))
    assert msg.startswith(field + ":") and fragment in msg, msg


def test_tesseral_estimation_needs_a_rotating_body():
    d = _c22_payload()
    d["body"]["omega"] = 0.0
    msg = _errors(d)
    assert msg.startswith("estimator.estimate:") and "needs a rotating body (body.omega != 0)" in msg


def test_a_prior_without_an_explicit_set_is_refused():
    d = get_preset("vesta-j2").model_dump()
    d["estimator"]["priors"] = {"C22": {"mean": 0.0, "sigma": 1e-3}}
    assert _errors(d).startswith("estimator.priors.C22: C22 has a prior but estimator.estimate is not set")


def test_a_tesseral_grid_points_to_the_augmented_state():
    d = get_preset("vesta-mismatch").model_dump()
    d["mmae"]["grids"]["C22"] = {"min": 1e-4, "max": 1e-2, "count": 5}
    msg = _errors(d)
    assert msg.startswith("mmae.grids:") and "cannot be on the grid" in msg and "estimator.priors.C22" in msg


def test_an_off_grid_zonal_coefficient_needs_no_rotation():
    d = get_preset("vesta-j2j3").model_dump()
    d["mmae"]["grids"].pop("J3")
    d["estimator"].update(estimate=["J2", "J3"], priors={"J3": {"mean": -3e-3, "sigma": 1e-3}}, smoother=False)
    s = Scenario.model_validate(d)
    assert s.estimated == ["J2", "J3"] and s.estimated_off_grid == ["J3"] and not s.filter_rotates


def test_cli_refuses_a_bad_estimated_set_without_a_traceback(tmp_path):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(_c22_payload(priors={})))
    proc = subprocess.run([LIAISON, "run", str(f), "--trials", "1"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "estimator.priors: C22 is estimated but not on the grid" in proc.stderr and "Traceback" not in proc.stderr


def test_service_refuses_a_bad_estimated_set_with_422(tmp_path):
    from fastapi.testclient import TestClient

    from app.core.config import get_settings
    from app.main import create_app
    from app.migrate import upgrade

    settings = get_settings(data_dir=tmp_path / "data", lease_s=5, poll_s=0.05, flush_s=0.05)
    upgrade(settings)
    with TestClient(create_app(settings), headers={"X-Requested-With": "tests"}) as c:
        r = c.post("/api/scenarios", json=_c22_payload(priors={}))
        assert r.status_code == 422, r.text
        detail = r.json()["detail"][0]
        assert detail["field"] == "scenario.estimator.priors" and "estimator.priors.C22" in detail["msg"]
        r = c.post("/api/jobs", json={"scenario": _c22_payload(handover="none"), "trials": 1})
        assert r.status_code == 422, r.text
        assert any(d["field"].endswith("estimator.handover") for d in r.json()["detail"])
