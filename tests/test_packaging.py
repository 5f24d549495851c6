"""The wheel is the product: its package list, its data files, the resolver, offline /docs.

The full install-and-serve smoke test of the built wheel is ``.ci/wheel_smoke.py``
(run by ``.ci/run``); these are the fast checks of the same pieces.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.paths import CHECKOUT_DIR, frontend_dir, migrations_dir, resource_dir

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
DATA_PACKAGES = {"app.frontend": "frontend", "app.migrations": "migrations"}


def _python_packages() -> set[str]:
    return {".".join(p.parent.relative_to(ROOT).parts) for top in ("liaison", "app")
            for p in (ROOT / top).rglob("__init__.py")}


def test_pyproject_lists_every_package_and_maps_the_data_dirs():
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    mapped = PYPROJECT["tool"]["setuptools"]["package-dir"]
    assert mapped == DATA_PACKAGES
    data = {f"{pkg}.{'.'.join(d.relative_to(ROOT / folder).parts)}".rstrip(".")
            for pkg, folder in DATA_PACKAGES.items() for d in [ROOT / folder, *(ROOT / folder).rglob("*")]
            if d.is_dir() and d.name != "__pycache__"}
    assert listed == _python_packages() | data


def test_the_lean_install_has_no_test_tooling():
    core = " ".join(PYPROJECT["project"]["dependencies"]).lower()
    for tool in ("pytest", "playwright", "schemathesis", "filterpy", "dask", "distributed", "kaleido", "httpx",
                 "swagger-ui-bundle"):
        assert tool not in core, tool
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert {"test", "dask", "report"} <= set(extras)
    assert "xarray" in core and "fastapi-offline" in core


def test_resolver_finds_the_checkout_copies():
    assert frontend_dir() == CHECKOUT_DIR / "frontend" == ROOT / "frontend"
    assert migrations_dir() == ROOT / "migrations"
    with pytest.raises(FileNotFoundError, match="no-such-dir"):
        resource_dir("no-such-dir")


def test_wheel_carries_frontend_and_migrations_as_package_data(tmp_path):
    subprocess.run([sys.executable, "-m", "build", "--wheel", "--outdir", str(tmp_path), str(ROOT)],
                   check=True, capture_output=True, timeout=300)
    (wheel,) = tmp_path.glob("liaison-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in ("frontend", "migrations"):
        for f in (ROOT / folder).rglob("*"):
            if f.is_file() and f.name != "README.md" and "__pycache__" not in f.parts:
                assert f"app/{f.relative_to(ROOT).as_posix()}" in names, f
    assert "app/paths.py" in names and "liaison/cli.py" in names
    assert not any(n.startswith(("tests/", "frontend/", "migrations/", "scripts/")) for n in names)


def test_docs_are_served_offline(tmp_path):
    from app.core.config import get_settings
    from app.main import create_app
    from app.migrate import upgrade

    settings = get_settings(data_dir=tmp_path / "data")
    upgrade(settings)
    with TestClient(create_app(settings)) as c:
        html = c.get("/docs").text
        assert "/docs-assets/swagger-ui-bundle.js" in html and "/docs-assets/swagger-ui.css" in html
        assert "cdn" not in html.lower() and "https://" not in html
        js = c.get("/docs-assets/swagger-ui-bundle.js")
        assert js.status_code == 200 and b"SwaggerUIBundle" in js.content
        assert c.get("/docs-assets/swagger-ui.css").status_code == 200
        redoc = c.get("/redoc")
        assert redoc.status_code == 200 and "/docs-assets/redoc.standalone.js" in redoc.text
        assert "https://" not in redoc.text and c.get("/docs-assets/redoc.standalone.js").status_code == 200


def test_dockerfile_installs_the_wheel_not_the_tree():
    text = (ROOT / "Dockerfile").read_text()
    assert "pip install -e" not in text and "pip wheel --no-deps" in text
    assert "pip install --no-deps /dist/liaison-*.whl" in text  # the wheel, its dependencies from the lock
    assert "-r /src/in/requirements.lock" in text
    runtime = text.split("FROM ${BASE_IMAGE}\n", 1)[1]  # the final stage copies only the built venv
    assert [line for line in runtime.splitlines() if line.startswith("COPY")] == ["COPY --from=build /opt/liaison /opt/liaison"]
    for line in text.splitlines():
        if line.startswith("COPY ") and "--from" not in line:
            for src in line.split()[1:-1]:
                if src.startswith("${"):  # a build argument's file (CA_BUNDLE), defaulting to the lock
                    continue
                assert list(ROOT.glob(src.rstrip("*"))) or (ROOT / src).exists(), src
