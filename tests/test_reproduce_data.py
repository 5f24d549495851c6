"""scripts/reproduce.py's data state (issue 24, item 2): the engine identity, ``--check`` arm by
arm, and ``--render``'s refusal of a missing or unreadable data file, on small real arms run
here (2 trials of a 10-step vesta-j2)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from conftest import small_scenario
from liaison.catalog import paper_method

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def R(monkeypatch):
    """reproduce.py with one preset and two tiny arms."""
    monkeypatch.syspath_prepend(str(ROOT / "scripts"))
    spec = importlib.util.spec_from_file_location("reproduce_data_under_test", ROOT / "scripts" / "reproduce.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    tiny = small_scenario("vesta-j2", steps=10, count=16, trials=2)
    arms = {"paper": paper_method(tiny), "previous": tiny}
    monkeypatch.setattr(module, "PRESETS", ("vesta-j2",))
    monkeypatch.setattr(module, "arm_scenarios", lambda name, every=False: dict(arms))
    module.tiny_arms = arms
    return module


def _check(R, cache, capsys) -> tuple[int, str]:
    code = R.main(["--check", "--trials", "2", "--workers", "1", "--cache", str(cache)])
    return code, capsys.readouterr().out


def test_engine_identity_follows_the_code(R, tmp_path, monkeypatch):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "a.py").write_text("x = 1\n")

    def identity():
        R.engine_identity.cache_clear()
        return R.engine_identity()
    monkeypatch.setattr(R, "liaison", SimpleNamespace(__file__=str(pkg / "__init__.py")))
    first = identity()
    assert identity() == first and len(first) == 64
    (pkg / "sub" / "a.py").write_text("x = 2\n")
    assert identity() != first
    (pkg / "sub" / "a.py").write_text("x = 1\n")
    assert identity() == first
    (pkg / "sub" / "a.py").rename(pkg / "b.py")
    assert identity() != first  # a move is a change too
    R.engine_identity.cache_clear()


def test_check_names_each_arm_state(R, tmp_path, capsys, monkeypatch):
    cache = tmp_path / "repro"
    cache.mkdir()
    assert R.main(["--check", "--trials", "2", "--cache", str(cache)]) == 2  # nothing there yet
    assert "missing  vesta-j2 paper (seed 1): no data file" in capsys.readouterr().out
    out = R.cached_arms("vesta-j2", 2, 1, 1, cache)  # the arms really run, and are stamped
    capsys.readouterr()
    assert set(out) == {"paper", "previous"} and out["paper"]["engine"] == R.engine_identity()
    assert len(json.loads((cache / "vesta-j2__paper__n2__s1.json").read_text())["results"]["trials"]) == 2

    code, text = _check(R, cache, capsys)
    assert code == 0 and "current  vesta-j2 paper (seed 1)" in text and "2 arms: 2 current, 0 stale" in text

    monkeypatch.setattr(R, "engine_identity", lambda: "0" * 64)  # the engine code changed
    code, text = _check(R, cache, capsys)
    assert code == 1 and "stale    vesta-j2 paper (seed 1): computed by other engine code" in text
    monkeypatch.undo()


def test_check_and_render_name_a_changed_missing_or_corrupt_arm(R, tmp_path, capsys, monkeypatch):
    cache = tmp_path / "repro"
    cache.mkdir()
    R.cached_arms("vesta-j2", 2, 1, 1, cache)
    capsys.readouterr()
    changed = R.tiny_arms["previous"].model_copy(update={"steps": 11})
    monkeypatch.setattr(R, "arm_scenarios", lambda name, every=False: {**R.tiny_arms, "previous": changed})
    code, text = _check(R, cache, capsys)
    assert code == 1 and "stale    vesta-j2 previous (seed 1): its scenario is not the arm's: steps" in text

    (cache / "vesta-j2__previous__n2__s1.json").write_text('{"results": {"scena')
    code, text = _check(R, cache, capsys)
    assert code == 2 and "corrupt  vesta-j2 previous (seed 1): unreadable (JSONDecodeError" in text

    def no_trials(*a, **k):
        raise AssertionError("--render ran a trial")
    monkeypatch.setattr(R, "run_arm", no_trials)
    (cache / "vesta-j2__paper__n2__s1.json").unlink()
    code = R.main(["--render", "--trials", "2", "--workers", "1", "--cache", str(cache),
                   "--out", str(tmp_path / "docs" / "reproduction.md"), "--readme", ""])
    err = capsys.readouterr().err
    assert code == 2 and "--render needs every arm's data file" in err
    assert f"vesta-j2 paper (seed 1): {cache / 'vesta-j2__paper__n2__s1.json'} no data file" in err
    assert "vesta-j2 previous (seed 1)" in err and "unreadable" in err
    assert not (tmp_path / "docs" / "reproduction.md").exists()
