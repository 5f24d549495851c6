"""Shared test configuration: small scenarios and a single BLAS thread."""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402

from liaison.catalog import get_preset  # noqa: E402
from liaison.scenario import Scenario


def small_scenario(preset: str = "vesta-j2", steps: int = 20, count: int = 20, trials: int = 3, **update) -> Scenario:
    """A preset shortened to ``steps`` steps with ``count`` values per grid axis."""
    payload = get_preset(preset).model_dump()
    payload.update(steps=steps, trials=trials, **update)
    for grid in payload["mmae"]["grids"].values():
        grid["count"] = count
    return Scenario.model_validate(payload)


@pytest.fixture
def small():
    return small_scenario()


# Modules whose every test is slow and whose import alone is costly: building the schemathesis
# tests (one per API operation, with their coverage cases) takes ~5 s of collection. The quick
# local run, ``-m "not slow"``, would deselect all of them, so it does not import them at all.
SLOW_ONLY_MODULES = {"test_service_schemathesis.py"}


def pytest_ignore_collect(collection_path, config):
    if collection_path.name in SLOW_ONLY_MODULES and " ".join(config.option.markexpr.split()) == "not slow":
        return True
    return None


# The browser tests (marker ``browser``) run one after another, in their order, before the others,
# so that they share one Chromium (dashboard_utils.shared_browser), closed after the last of them.
# First, because they are the longest files: in 2 processes (-n 2 --dist loadfile) the short ones
# then fill both processes to the end, instead of one process finishing a long file alone.
def pytest_collection_modifyitems(config, items):
    items[:] = sorted(items, key=lambda item: item.get_closest_marker("browser") is None)


def pytest_configure(config):
    # --dist loadfile would otherwise hand out the files by their number of tests, most first,
    # which puts the few-test, long browser files last
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item, nextitem):
    yield
    if nextitem is None or nextitem.get_closest_marker("browser") is None:
        utils = sys.modules.get("dashboard_utils")
        if utils is not None:
            utils.close_shared_browser()
