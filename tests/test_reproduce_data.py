"""scripts/reproduce.py and the report as a view of committed data (issue 24): the engine
identity, ``--check`` arm by arm, ``--restamp``, ``--render``'s refusal of a missing or corrupt
file (on tiny arms run here: 2 trials of a 10-step vesta-j2), and the committed report
rebuilt byte for byte from the committed data in docs/data/ without running a trial."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from conftest import small_scenario

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import reproduce as R  # noqa: E402
import report  # noqa: E402


@pytest.fixture
def tiny(monkeypatch):
    """Two arms of a tiny vesta-j2 (the default and the paper's method), 2 trials each."""
    arms = (R.Arm("default", "vesta-j2", "default", 1, 2), R.Arm("paper", "vesta-j2", "paper_method", 1, 2))
    monkeypatch.setattr(R, "ARMS", arms)
    monkeypatch.setattr(R, "get_preset", lambda name: small_scenario(name, steps=10, count=16, trials=2))
    return arms


def _main(capsys, *argv) -> tuple[int, str, str]:
    code = R.main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_engine_identity_follows_the_code(tmp_path, monkeypatch):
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


def test_check_restamp_and_render_name_each_arm_state(tiny, tmp_path, capsys, monkeypatch):
    data = tmp_path / "data"
    d = ("--data", str(data))
    code, out, _ = _main(capsys, "--check", *d)
    assert code == 2 and "missing  vesta-j2/default/s1: " in out and "no data file" in out
    for arm in tiny:  # the arms really run, through the library, and are stamped
        R.run_arm(arm, data=data)
    ds = R.load_arm(tiny[0], data)
    assert ds.sizes["trial"] == 2 and ds.attrs["engine_identity"] == R.engine_identity()
    assert "P" not in ds and "x_est" not in ds and ds.attrs["scenario_json"]  # compact, stamped with its scenario
    code, out, _ = _main(capsys, "--check", *d)
    assert code == 0 and "current  vesta-j2/paper/s1" in out and "2 arms: 2 current, 0 stale" in out

    monkeypatch.setattr(R, "engine_identity", lambda: "0" * 64)  # the engine code changed
    code, out, _ = _main(capsys, "--check", *d)
    assert code == 1 and "stale    vesta-j2/default/s1: computed by other engine code" in out
    before = {a.key: a.path(data).read_bytes() for a in tiny}
    code, out, _ = _main(capsys, "--restamp", *d)  # the same answers: re-stamped
    assert code == 0 and "restamped vesta-j2/default/s1" in out
    assert {a.key: a.path(data).read_bytes() for a in tiny} == before  # beside the data, not in it
    assert set(json.loads((data / R.REPRODUCED).read_text())) == {a.key for a in tiny}
    code, out, _ = _main(capsys, "--check", *d)
    assert code == 0 and R.load_arm(tiny[0], data).attrs["restamps"].endswith("->000000000000(2 trials)")

    ds = R.load_arm(tiny[1], data)  # answers that do not reproduce are not re-stamped
    ds["stage_crlb_z"] = ds.stage_crlb_z + 1e-3
    ds.attrs["engine_identity"] = "1" * 64
    R.to_netcdf(ds, R.Arm.path(tiny[1], data))
    code, out, _ = _main(capsys, "--restamp", *d)
    assert code == 1 and "refused  vesta-j2/paper/s1: stage_crlb_z differs" in out
    monkeypatch.undo()
    monkeypatch.setattr(R, "ARMS", tiny)

    changed = small_scenario("vesta-j2", steps=11, count=16, trials=2)
    monkeypatch.setattr(R, "get_preset", lambda name: changed)
    code, out, _ = _main(capsys, "--check", *d)
    assert code == 1 and "stale    vesta-j2/default/s1: its scenario is not the arm's: steps" in out

    def no_trials(*a, **k):
        raise AssertionError("--render ran a trial")
    monkeypatch.setattr(R, "run_trials", no_trials)
    good = R.arm_of("vesta-j2/paper/s1", tiny).path(data).read_bytes()
    R.arm_of("vesta-j2/paper/s1", tiny).path(data).write_bytes(b"CDF\x02 not a campaign")
    R.arm_of("vesta-j2/default/s1", tiny).path(data).unlink()
    code, out, _ = _main(capsys, "--check", *d)
    assert code == 2 and "corrupt  vesta-j2/paper/s1" in out and "missing  vesta-j2/default/s1" in out
    target = tmp_path / "docs" / "reproduction.md"
    code, _, err = _main(capsys, "--render", *d, "--out", str(target), "--readme", "")
    assert code == 2 and "--render needs every arm's data file" in err
    assert f"vesta-j2/default/s1: {data / 'vesta-j2__default__s1.nc'} no data file" in err
    assert f"vesta-j2/paper/s1: {data / 'vesta-j2__paper__s1.nc'} unreadable (ValueError: Unexpected header" in err
    assert not target.exists()
    for junk, why in ((b"not netcdf at all", "not a NetCDF 3 file"), (good[:100], "a truncated NetCDF file")):
        R.arm_of("vesta-j2/paper/s1", tiny).path(data).write_bytes(junk)
        with pytest.raises(R.DataError, match=why) as err:  # not xarray's advice to install netcdf4
            R.load_arm(R.arm_of("vesta-j2/paper/s1", tiny), data)
        assert "netcdf4" not in str(err.value)
    assert not target.exists()


def test_the_committed_report_is_the_committed_data_rendered(tmp_path, monkeypatch):
    """``--render`` from docs/data/ alone, into a temporary folder: the same bytes as the committed
    docs/reproduction.md, README's results block and every figure (SVG), in under a minute."""
    def no_trials(*a, **k):
        raise AssertionError("--render ran a trial")
    monkeypatch.setattr(R, "run_trials", no_trials)
    out = tmp_path / "docs" / "reproduction.md"
    readme = tmp_path / "README.md"
    shutil.copy(ROOT / "README.md", readme)
    t0 = time.perf_counter()
    assert R.main(["--render", "--out", str(out), "--readme", str(readme)]) == 0
    assert time.perf_counter() - t0 < 60
    assert out.read_bytes() == (ROOT / "docs" / "reproduction.md").read_bytes()
    assert readme.read_bytes() == (ROOT / "README.md").read_bytes()
    figures = sorted(p.name for p in (out.parent / "figures").iterdir())
    assert figures and all(name.endswith(".svg") for name in figures)
    for name in figures:
        assert (out.parent / "figures" / name).read_bytes() == (ROOT / "docs" / "figures" / name).read_bytes(), name


def test_the_data_are_compact():
    files = list((ROOT / "docs" / "data").glob("*.nc"))
    assert len(files) == len(R.ARMS) and sum(f.stat().st_size for f in files) < 8e6


def test_the_report_uses_the_library():
    from liaison import montecarlo
    from liaison import verdicts as V
    assert R.run_trials is montecarlo.run_trials and report.V is V
