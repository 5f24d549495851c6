"""A command never overwrites its own input (issue 24, item 5): the CLI refuses, before any
work, an --out that names a file the command reads, with a message and exit status 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from liaison.cli import main
from liaison.cli_study import refuse_overwriting_input
from liaison.io import InputError

STUDY = Path(__file__).resolve().parent.parent / "docs" / "studies" / "vesta-j2j3-noise-inclination.json"


def _liaison(*args, cwd):
    return subprocess.run([sys.executable, "-m", "liaison.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("outputs, inputs, refused", [
    (["a.json"], [("scenario", "a.json")], True),
    (["./sub/../a.json"], [("scenario", "a.json")], True),
    (["b.json"], [("scenario", "a.json")], False),
    ([None], [("scenario", "a.json")], False),
    (["a.json"], [("initial", None)], False),
])
def test_refusal_by_path(tmp_path, monkeypatch, outputs, inputs, refused):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    if refused:
        with pytest.raises(InputError, match="overwrite the command's own input"):
            refuse_overwriting_input(outputs, inputs)
    else:
        refuse_overwriting_input(outputs, inputs)


def test_a_link_to_the_input_is_the_input(tmp_path):
    (tmp_path / "a.json").write_text("{}")
    os.link(tmp_path / "a.json", tmp_path / "b.json")
    with pytest.raises(InputError, match="--out .*b.json: that is the scenario file"):
        refuse_overwriting_input([str(tmp_path / "b.json")], [("scenario", str(tmp_path / "a.json"))])


def test_study_refuses_to_overwrite_its_study_file(tmp_path):
    study = tmp_path / "study.json"
    study.write_text(STUDY.read_text())
    r = _liaison("study", "study.json", "--out", "study.nc", "--out", "study.json", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--out study.json: that is the study file this command reads" in r.stderr
    assert study.read_text() == STUDY.read_text() and not (tmp_path / "study.nc").exists()  # nothing ran


def test_run_estimate_and_simulate_refuse_their_inputs(tmp_path, capsys):
    scenario = tmp_path / "my.json"
    assert main(["presets", "vesta-j2"]) == 0
    scenario.write_text(capsys.readouterr().out)
    before = scenario.read_text()
    assert main(["run", str(scenario), "--trials", "1", "--out", str(scenario)]) == 2
    assert "that is the scenario file" in capsys.readouterr().err and scenario.read_text() == before
    meas = tmp_path / "meas.csv"
    assert main(["simulate", "vesta-j2", "--out", str(meas)]) == 0
    capsys.readouterr()
    csv = meas.read_text()
    assert main(["estimate", "vesta-j2", "--measurements", str(meas), "--initial", str(tmp_path / "meas.truth.json"),
                 "--out", str(meas)]) == 2
    assert "that is the measurements file" in capsys.readouterr().err and meas.read_text() == csv
    assert main(["estimate", "vesta-j2", "--measurements", str(meas), "--initial", str(tmp_path / "meas.truth.json"),
                 "--out", str(tmp_path / "meas.truth.json")]) == 2
    assert "that is the initial file" in capsys.readouterr().err
    json.loads((tmp_path / "meas.truth.json").read_text())  # untouched
    # simulate writes FILE.truth.json beside FILE.csv: a scenario of that name is its input
    side_scenario = tmp_path / "x.truth.json"
    side_scenario.write_text(before)
    assert main(["simulate", str(side_scenario), "--out", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert f"writes {side_scenario} beside it: that is the scenario file" in err and side_scenario.read_text() == before
