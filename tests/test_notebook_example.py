"""docs/notebook.md runs as written: every ```python block, in order, in one namespace."""

import re
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "notebook.md"


def test_notebook_example_runs(tmp_path, monkeypatch, capsys):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), re.S)
    assert len(blocks) >= 5
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    for i, code in enumerate(blocks):
        exec(compile(code, f"{DOC.name} block {i + 1}", "exec"), ns)
    out = capsys.readouterr().out
    assert "<Campaign vesta-j2: 3 trials, seed 1" in out and "(1 sigma)" in out
    assert (tmp_path / "vesta.nc").is_file() and (tmp_path / "nees.html").stat().st_size > 1000
    assert ns["fit"].J_names == ["J2"] and ns["ds"].sizes["trial"] == 3
