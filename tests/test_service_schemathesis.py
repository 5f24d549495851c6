"""Property-based fuzzing of the OpenAPI schema: no input gives a 500."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from app.core.config import get_settings
from app.main import create_app
from app.migrate import upgrade

pytestmark = pytest.mark.slow

_DIR = Path(tempfile.mkdtemp(prefix="liaison-schemathesis-"))
atexit.register(shutil.rmtree, _DIR, True)
_SETTINGS = get_settings(data_dir=_DIR / "data", budget_work=4_000_000)
upgrade(_SETTINGS)
APP = create_app(_SETTINGS)

schema = schemathesis.openapi.from_asgi("/openapi.json", APP)
# The SSE stream of a queued job stays open by design (no worker runs here); the
# stream is exercised against a real server in test_service_queue.py.
schema = schema.exclude(path_regex=r".*/events$")


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    response = case.call()
    assert response.status_code < 500, (case.method, case.path, case.body, response.text[:500])
    case.validate_response(response, checks=[not_a_server_error])
