"""Every command and snippet in README.md and docs/*.md runs as written (issue 24, item 5).

Each fenced block is claimed by one entry of :data:`COVERAGE`, and
:func:`test_every_block_is_claimed` fails on a block that none claims, so a new snippet
needs a test before it lands. How the blocks are covered:

* ``ci``: README's first block, the two install lines (``pip install .`` and serve the
  demo; ``pip install -e ".[test]"`` and run the tests). Not run here: installing the
  whole project is CI's job. ``.ci/run`` creates the venv with ``pip install -e
  ".[test]"`` and runs pytest; ``.ci/wheel_smoke.py`` builds the wheel, installs it in a
  fresh venv outside the checkout and drives a job through ``liaison serve``.
* ``bash``: each line as written, in order, in a temporary folder, with this
  interpreter's ``liaison`` first on PATH (the long-running ``liaison serve`` and
  ``liaison worker`` lines are started as written, checked to serve and to stay up, then
  stopped). A block that needs data runs after the block that makes them, as the doc says.
* ``pytest``: README's selections of the suite (``-m EXPR``); not run here (this is the suite):
  each line is the README's test command with a marker expression that pytest can compile and
  that names only the markers pyproject.toml registers.
* ``python``: the file's python blocks in order, in one namespace, in the same folder.
* ``notebook``: docs/notebook.md's blocks run in tests/test_notebook_example.py; here, the
  numbers its prose quotes are checked against what its blocks print.
* ``study-file``: a JSON study file; it must load and expand (:func:`liaison.study.load_study`).
* ``settings-fragment``: a piece of a scenario file; it must validate in its place and be what
  the doc says it is.
* ``text``: a description (a file format, a deployment layout), not something to run;
  ``yaml``: a configuration fragment, which must parse.

The tests that run full-size campaigns as the doc shows them (README: 20 and 100 trials of
vesta-j2; ``liaison bench``) are marked ``slow``.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import httpx
import pytest

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.S | re.M)

COVERAGE = {
    "README.md": ["ci", "python", "bash", "docker", "pytest"],
    "docs/decisions.md": [],
    "docs/engine-api.md": ["python"] * 6 + ["text", "python"],
    "docs/fault-study.md": [],
    "docs/method.md": [],
    "docs/notebook.md": ["notebook"] * 7,
    "docs/pipeline.md": ["text", "text", "settings-fragment"],
    "docs/reproduction.md": [],
    "docs/service.md": [],
    "docs/studies.md": ["study-file", "bash", "text", "yaml"],
}
LONG_RUNNING = ("liaison serve", "liaison worker")
SLOW_LINES = ("--trials 100", "liaison bench")  # full-size as the doc shows them


def blocks(rel: str) -> list[tuple[str, str]]:
    """(language, code) of every fenced block of ``rel``, in order."""
    return [(m.group(1), m.group(2)) for m in FENCE.finditer((ROOT / rel).read_text())]


def commands(code: str) -> list[str]:
    """The command lines of a bash block, comments stripped."""
    out = []
    for line in code.splitlines():
        cmd = line.split(" #")[0].strip() if not line.lstrip().startswith("#") else ""
        if cmd:
            out.append(cmd)
    return out


def _env() -> dict:
    return {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "LIAISON_LOG_LEVEL": "WARNING"}


def sh(cmd: str, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    r = subprocess.run(["bash", "-c", f"set -eo pipefail; {cmd}"], cwd=cwd, env=_env(), capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, f"`{cmd}` exited {r.returncode}:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    assert "Traceback" not in r.stderr, r.stderr
    return r


def exec_blocks(rel: str, cwd: Path, monkeypatch) -> dict:
    monkeypatch.chdir(cwd)
    ns: dict = {}
    for i, (lang, code) in enumerate(blocks(rel)):
        if lang == "python":
            exec(compile(code, f"{rel} block {i + 1}", "exec"), ns)
    return ns


def _worker_records(folder: Path) -> list[dict]:
    """The pid and state of each worker's record in ``folder`` (app/worker_state.py)."""
    out = []
    for f in folder.glob("*.json"):
        try:
            info = json.loads(f.read_text())
        except (OSError, ValueError):  # removed or replaced meanwhile
            continue
        out.append({"pid": info.get("pid"), "state": info.get("state")})
    return out


# --- the inventory ---------------------------------------------------------------------------

def test_every_block_is_claimed():
    docs = {"README.md", *(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))}
    assert docs == set(COVERAGE), "a doc was added or removed: say in COVERAGE how its blocks run"
    for rel, kinds in COVERAGE.items():
        langs = [lang for lang, _ in blocks(rel)]
        assert len(langs) == len(kinds), f"{rel}: {len(langs)} blocks, {len(kinds)} claimed; claim the new one"
        for lang, kind in zip(langs, kinds):
            expected = {"ci": "bash", "docker": "bash", "pytest": "bash", "notebook": "python", "study-file": "json", "settings-fragment": "json",
                        "text": ""}.get(kind, kind)
            assert lang == expected or (kind == "text" and lang == "text"), (rel, lang, kind)


def test_readme_starts_with_the_two_install_lines_ci_runs():
    (lang, code), = blocks("README.md")[:1]
    lines = commands(code)
    assert lines == ['python3 -m venv .venv && .venv/bin/pip install . && .venv/bin/liaison serve --demo',
                     'python3 -m venv .venv && .venv/bin/pip install -e ".[test]" && .venv/bin/python -m pytest']
    ci = (ROOT / ".ci" / "run").read_text()
    assert 'pip install' in ci and "pytest" in ci and "wheel_smoke.py" in ci
    smoke = (ROOT / ".ci" / "wheel_smoke.py").read_text()
    assert "serve" in smoke


def test_readme_selections_of_the_suite_are_valid_marker_expressions():
    from _pytest.mark.expression import Expression

    kinds = COVERAGE["README.md"]
    (lang, code), = [b for b, kind in zip(blocks("README.md"), kinds) if kind == "pytest"]
    registered = {m.split(":")[0].strip() for m in
                  tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]["markers"]}
    lines = commands(code)
    assert lines, "the block has no command"
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]["test"]
    for line in lines:
        m = re.fullmatch(r'\.venv/bin/python -m pytest -m "([^"]+)"( -n 2 --dist loadfile)?', line)
        assert m, f"not the README's test command with -m (and, to run in 2 processes, -n 2 --dist loadfile): {line!r}"
        if m.group(2):  # pytest-xdist's options: the test extra installs it
            assert any(re.match(r"pytest-xdist\b", req) for req in extra), "pytest-xdist is not in the test extra"
        names = set(re.findall(r"[A-Za-z_]\w*", m.group(1))) - {"and", "or", "not"}
        assert names <= registered, f"{line!r}: {names - registered} not registered in pyproject.toml"
        Expression.compile(m.group(1))  # raises on a malformed expression


def test_readme_compose_block_is_what_the_docker_e2e_runs():
    """README's Docker Compose block needs a Docker engine: .ci/docker_e2e.sh (which .ci/run
    calls) builds, brings the default and the dask profile up, checks ``ps`` and brings them down."""
    lines = commands(blocks("README.md")[3][1])
    assert [line.split()[1] for line in lines if line.startswith("docker-compose")][:2] == ["build", "up"]
    e2e = (ROOT / ".ci" / "docker_e2e.sh").read_text()
    assert "bash .ci/docker_e2e.sh" in (ROOT / ".ci" / "run").read_text()
    for word in ("docker-compose build", "ps", "--profile dask", "down"):
        assert word in e2e, word


# --- README ---------------------------------------------------------------------------------------

def _readme_cli_lines():
    return commands(blocks("README.md")[2][1])


def test_readme_commands_run_as_written(tmp_path):
    """Every line of README's command-line block but the slow and the long-running ones."""
    for cmd in _readme_cli_lines():
        if cmd.startswith(LONG_RUNNING) or any(s in cmd for s in SLOW_LINES):
            continue
        sh(cmd, tmp_path)
    assert json.loads((tmp_path / "my.json").read_text())["name"] == "vesta-j2"
    assert (tmp_path / "meas.csv").is_file() and (tmp_path / "meas.truth.json").is_file()


@pytest.mark.slow
def test_readme_slow_commands_run_as_written(tmp_path):
    sh("liaison presets vesta-j2 > my.json", tmp_path)
    for cmd in _readme_cli_lines():
        if any(s in cmd for s in SLOW_LINES):
            sh(cmd, tmp_path, timeout=1800)
    assert json.loads((tmp_path / "result.json").read_text())["summary"]["n_trials"] == 100


def test_readme_serve_and_worker_start_as_written(tmp_path):
    """``liaison serve`` (data in ./data) answers, and ``liaison worker --data-dir data`` runs
    against its database; both are then stopped. The lines run as written; the port is a free
    one given by ``$LIAISON_PORT`` (serve's default when set; 8000 otherwise, as README says),
    so that the test never needs 8000 free and runs beside other servers."""
    lines = [c for c in _readme_cli_lines() if c.startswith(LONG_RUNNING)]
    assert lines == ["liaison serve", "liaison worker --data-dir data"]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**_env(), "LIAISON_PORT": str(port)}
    procs = []
    try:
        serve = subprocess.Popen(shlex.split(lines[0]), cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE, text=True, start_new_session=True)
        procs.append(serve)
        deadline = time.monotonic() + 90
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert serve.poll() is None, serve.stderr.read()
            assert time.monotonic() < deadline, "liaison serve did not answer within 90 s"
            time.sleep(0.2)
        assert (tmp_path / "data" / "liaison.sqlite").is_file()
        worker = subprocess.Popen(shlex.split(lines[1]), cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)
        procs.append(worker)
        # the wait follows the work: the worker records itself ready (app/worker_state.py) once it
        # has found the schema in ./data's database and loaded the engine, then claims from it
        record = tmp_path / "data" / ".workers"
        deadline = time.monotonic() + 120
        while {"pid": worker.pid, "state": "ready"} not in _worker_records(record):
            assert worker.poll() is None, worker.stderr.read()
            assert time.monotonic() < deadline, "liaison worker did not get ready within 120 s"
            time.sleep(0.1)
        assert worker.poll() is None, worker.stderr.read()
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.mark.slow
def test_readme_python_runs_as_written(tmp_path, monkeypatch):
    """README's python block (20 trials of vesta-j2, as it shows), on the measurements its
    command-line block's ``liaison simulate`` line writes."""
    simulate, = [c for c in _readme_cli_lines() if c.startswith("liaison simulate")]
    sh(simulate, tmp_path)
    ns = exec_blocks("README.md", tmp_path, monkeypatch)
    assert ns["c"].summary["n_trials"] == 20 and (tmp_path / "vesta.nc").is_file()
    assert ns["fit"].J_names == ["J2"] and ns["t"].shape == (ns["z"].shape[0],)


# --- docs/engine-api.md -------------------------------------------------------------------------

def test_engine_api_snippets_run_as_written(tmp_path, monkeypatch):
    sh("liaison simulate vesta-j2 --out meas.csv", tmp_path)  # the series its fit line reads, as it says
    ns = exec_blocks("docs/engine-api.md", tmp_path, monkeypatch)
    assert ns["c"].summary["n_trials"] == 2 and ns["f"].J_names == ["J2"]
    assert ns["tr"].index == 1 and len(ns["mc"].trials) == 2 and ns["results"]["summary"]["n_trials"] == 2
    assert ns["ds"].sizes["orbits_1_i"] == 3
    text = blocks("docs/engine-api.md")[-2][1]  # the results JSON format: its top-level keys are the real ones
    for key in ('"engine_version"', '"summary"', '"metrics"', '"trials"'):
        assert key in text
    assert {"engine_version", "scenario", "seed", "summary", "metrics", "trials"} <= set(ns["results"])
    assert ns["v"]["paired"] and ns["v"]["both"] + ns["v"]["a_only"] + ns["v"]["b_only"] + ns["v"]["neither"] == 2


# --- docs/studies.md ------------------------------------------------------------------------------

def test_studies_file_loads_and_expands():
    from liaison.study import expand, load_study

    spec = load_study(json.loads(blocks("docs/studies.md")[0][1]))
    assert len(expand(spec)) == 5 * 7


def _small_study() -> dict:
    """A two-cell, two-trial study of a shortened vesta-j2: the CLI block's study.json here
    (the doc's own file is 700 trials; the doc says any study file will do)."""
    from liaison.catalog import get_preset

    base = get_preset("vesta-j2").model_dump(mode="json")
    base["steps"] = 12
    base["mmae"]["grids"]["J2"]["count"] = 16
    return {"name": "docs test", "base": base, "axes": [{"path": "orbits.1.i", "values": [60, 90]}],
            "trials": 2, "seed": 1}


def test_studies_commands_run_as_written(tmp_path):
    (tmp_path / "study.json").write_text(json.dumps(_small_study()))
    before = (tmp_path / "study.json").read_text()
    lines = commands(blocks("docs/studies.md")[1][1])
    assert len(lines) == 3
    for cmd in lines:
        sh(cmd, tmp_path)
    assert (tmp_path / "study.json").read_text() == before  # its input is never written over
    assert json.loads((tmp_path / "cells.json").read_text())["cells"]
    assert (tmp_path / "study.nc").is_file() and (tmp_path / "bounds.nc").is_file()


def test_studies_yaml_fragment_parses():
    yaml = pytest.importorskip("yaml")
    cfg = yaml.safe_load(blocks("docs/studies.md")[3][1])
    assert cfg["distributed"]["nanny"]["pre-spawn-environ"]["MALLOC_TRIM_THRESHOLD_"] == 134217728


# --- docs/notebook.md's prose ---------------------------------------------------------------------

def test_notebook_prose_quotes_what_its_blocks_print(tmp_path, monkeypatch):
    """The paragraph after the Dataset block quotes the mean NEES, the outlier and the
    consistency figure of its 3-trial campaign: they must be what the blocks compute."""
    import numpy as np

    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    for i, (_, code) in enumerate(blocks("docs/notebook.md")[:2]):
        exec(compile(code, f"notebook.md block {i + 1}", "exec"), ns)
    prose = (ROOT / "docs" / "notebook.md").read_text()
    ds, summary = ns["ds"], ns["campaign"].summary
    nees = ds["nees"].values
    mean = float(nees[:, 1:].mean())
    assert f"{mean:.1f} here, is {mean / 12:.1f} times" in prose
    first = nees[:, 1:7].mean(axis=1)
    assert f"NEES of the three trials is {first[0]:.0f}, {first[1]:.0f} and {first[2]:.0f}" in prose
    assert summary["outliers"] == [2] and "trial 2, the outlier" in prose
    reason = summary["outlier_reasons"]["2"]
    window = float(re.search(r"NEES/12 = ([\d.]+)", reason).group(1))
    sigmas = float(re.search(r"off by ([\d.]+) Cramer-Rao", reason).group(1))
    assert f"mean NEES/12 is {window:.1f}" in prose and f"its J2 is {sigmas:.1f} bound sigmas off" in prose
    anees = summary["statistics"]["crlb5"]["anees_second_half_per_dof"]
    n_crlb5 = summary["statistics"]["crlb5"]["n"]
    assert f"Here that is {anees:.2f} on {['no', 'one', 'two', 'three'][n_crlb5]} trials" in prose
    assert np.isfinite(anees)


# --- docs/pipeline.md -----------------------------------------------------------------------------

def test_pipeline_settings_fragment_is_the_default_handover():
    """"The user's default hand-over reads:" and the fragment, which must be the default preset's."""
    from liaison.catalog import get_preset
    from liaison.scenario import Scenario

    text = (ROOT / "docs" / "pipeline.md").read_text()
    assert "The user's default hand-over reads:" in text
    fragment = json.loads("{" + blocks("docs/pipeline.md")[2][1] + "}")["handover"]
    default = get_preset("vesta-j2").model_dump(mode="json")
    edited = json.loads(json.dumps(default))
    edited["estimator"]["handover"] = fragment
    assert Scenario.model_validate(edited).model_dump(mode="json") == default
