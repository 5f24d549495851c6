"""Design studies in the engine: expansion, validation with locations, budget, bounds, Dataset, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import small_scenario
from liaison.montecarlo import run_trial
from liaison.study import (StudyError, bounds_record, cell_bounds, check_study_budget, expand, load_study,
                           study_dataset)

LIAISON = str(Path(sys.executable).parent / "liaison")


def spec(axes, base="vesta-j2", **kw):
    return load_study({"base": base, "axes": axes, **kw})


def test_cells_are_the_cartesian_product_in_c_order():
    s = spec([{"path": "measurement_noise.range_variance", "start": 1e-7, "stop": 1e-3, "count": 5, "spacing": "log"},
              {"path": "orbits.1.i", "start": 45, "stop": 135, "count": 7}], trials=4, seed=2)
    cells = expand(s)
    assert len(cells) == 35 and cells[8].ijk == (1, 1)
    assert cells[8].values == pytest.approx((1e-6, 60.0))
    sc = cells[8].scenario
    assert sc.measurement_noise.range_variance == pytest.approx(1e-6) and sc.orbits[1].i == 60.0
    assert sc.trials == 4 and sc.seed == 2 and sc.orbits[0].i == 45.0  # the rest is the base's


def test_whole_number_fields_get_whole_numbers():
    cells = expand(spec([{"path": "mmae.grids.J2.count", "start": 20, "stop": 40, "count": 3}]))
    assert [c.scenario.mmae.grids["J2"].count for c in cells] == [20, 30, 40]
    with pytest.raises(StudyError) as e:
        expand(spec([{"path": "mmae.grids.J2.count", "start": 20, "stop": 21, "count": 5}]))
    assert e.value.loc == ("axes", 0, "count")


@pytest.mark.parametrize("axes, loc, words", [
    ([{"path": "orbits.1.i", "values": [90, 200]}], ("cells", 1, "orbits", 1, "i"), "cell 1 (orbits.1.i = 200)"),
    ([{"path": "orbits.1.a", "values": [400, 200]}], ("cells", 1, "orbits", 1), "below the surface"),
    ([{"path": "orbits.1", "values": [1]}], ("axes", 0, "path"), "group of fields"),
    ([{"path": "mmae.grids.J3.count", "values": [1]}], ("axes", 0, "path"), "no field"),
    ([{"path": "trials", "values": [1]}], ("axes", 0, "path"), "common random numbers"),
    ([{"path": "orbits.1.i", "values": [1]}, {"path": "orbits.1.i", "values": [2]}], ("axes", 1, "path"), "twice"),
    ([{"path": "orbits.1.i", "values": [60, 90, 60]}], ("axes", 0, "values"), "repeats a value"),
])
def test_a_bad_cell_or_axis_is_named(axes, loc, words):
    with pytest.raises(StudyError) as e:
        expand(spec(axes))
    assert e.value.loc == loc and words in e.value.msg


def test_a_bad_base_is_named():
    with pytest.raises(StudyError) as e:
        expand(spec([{"path": "orbits.1.i", "values": [1]}], base="nope"))
    assert e.value.loc == ("base",) and "unknown preset" in e.value.msg


def test_the_whole_study_counts_against_the_budget():
    s = spec([{"path": "orbits.1.i", "start": 10, "stop": 170, "count": 50}], trials=100)
    cells = expand(s)
    one = check_study_budget(spec([{"path": "orbits.1.i", "values": [10]}], trials=100),
                             expand(spec([{"path": "orbits.1.i", "values": [10]}], trials=100)))
    with pytest.raises(StudyError) as e:
        check_study_budget(s, cells, work=10 * one["work"])  # each cell fits; fifty do not
    assert e.value.loc == ("trials",) and "50 cells" in e.value.msg


def test_bounds_are_the_trials_own_bounds_and_do_not_depend_on_other_cells():
    base = small_scenario(steps=10, count=12).model_dump(mode="json")
    s = spec([{"path": "orbits.1.i", "values": [60, 90]}], base=base, trials=2, seed=5, mode="bounds")
    cells = expand(s)
    sigma = cell_bounds(cells[1].scenario, 2, 5)
    trial = run_trial(cells[1].scenario, 1, seed=5)
    np.testing.assert_allclose(sigma[1], trial.crlb_sigma_J, rtol=1e-12)
    wider = expand(spec([{"path": "orbits.1.i", "values": [30, 90, 120]}], base=base, trials=2, seed=5))
    np.testing.assert_array_equal(cell_bounds(wider[1].scenario, 2, 5), sigma)  # the same cell, the same numbers
    ds = study_dataset(s, cells, {c.index: bounds_record(c.scenario, cell_bounds(c.scenario, 2, 5)) for c in cells})
    assert ds.crlb_sigma_J2.dims == ("orbits_1_i",) and ds.orbits_1_i.attrs["units"] == "degree"
    assert float(ds.crlb_sigma_J2.sel(orbits_1_i=90)) == pytest.approx(np.median(sigma[:, 0]))


def test_cli_study(tmp_path):
    base = small_scenario(steps=8, count=12).model_dump(mode="json")
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"base": base, "axes": [{"path": "orbits.1.i", "values": [60, 90]}], "trials": 2,
                             "seed": 1}))
    out = tmp_path / "s.nc"
    proc = subprocess.run([LIAISON, "study", str(f), "--bounds-only", "--out", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "[1/2] cell 0 (orbits.1.i=60)" in proc.stderr and "cells per minute" in proc.stdout
    import xarray as xr

    with xr.open_dataset(out, engine="scipy") as ds:
        assert ds.attrs["study_mode"] == "bounds" and ds.crlb_sigma_J2.attrs["units"] == "1"
    f.write_text(json.dumps({"base": base, "axes": [{"path": "orbits.1.i", "values": [60, 190]}]}))
    proc = subprocess.run([LIAISON, "study", str(f)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "cells.1.orbits.1.i: cell 1 (orbits.1.i = 190)" in proc.stderr
