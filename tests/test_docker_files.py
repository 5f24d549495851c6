"""The Docker files' promises that can be read without Docker (.ci/docker_e2e.sh runs them for real)."""

from __future__ import annotations

import re
import tomllib

import yaml
from packaging.requirements import Requirement

from service_utils import ROOT

COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
SERVICES = COMPOSE["services"]


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def lock() -> dict[str, str]:
    lines = (ROOT / "requirements.lock").read_text().splitlines()
    pins = (ln.split("==") for ln in lines if ln and not ln.startswith("#"))
    return {_norm(name): version for name, version in pins}


def test_lock_pins_every_runtime_dependency_within_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = lock()
    for spec in project["dependencies"] + project["optional-dependencies"]["dask"]:
        req = Requirement(spec)
        assert _norm(req.name) in pins, f"{req.name} is not in requirements.lock: run scripts/lock_requirements.sh"
        assert req.specifier.contains(pins[_norm(req.name)], prereleases=True), \
            f"requirements.lock pins {req.name}=={pins[_norm(req.name)]}, outside {req.specifier}: refresh it"


def test_one_build_and_a_healthcheck():
    assert [k for k, s in SERVICES.items() if "build" in s] == ["migrate"]
    assert len({s["image"] for s in SERVICES.values()}) == 1
    assert set(SERVICES["migrate"]["build"]["args"]) == {"BASE_IMAGE", "CA_BUNDLE"}
    test = SERVICES["api"]["healthcheck"]["test"]
    assert test[:2] == ["CMD", "python"] and "/api/health" in test[-1]
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "ARG BASE_IMAGE" in dockerfile and "requirements.lock" in dockerfile and "app.warm_cache" in dockerfile


def test_dask_profile_has_no_local_worker():
    assert SERVICES["worker"]["profiles"] == ["local"]
    assert all(s.get("profiles") == ["dask"] for k, s in SERVICES.items() if k.startswith("dask"))
    assert {k for k, s in SERVICES.items() if "profiles" not in s} == {"migrate", "api"}
    env_file = (ROOT / ".env").read_text().splitlines()
    assert "COMPOSE_PROFILES=local" in env_file  # plain `docker compose up` runs the local worker


def test_warm_cache_runs():
    from app import warm_cache

    seconds = warm_cache.warm(("vesta-j2",), steps=3)
    assert set(seconds) == {"vesta-j2"} and seconds["vesta-j2"] > 0
