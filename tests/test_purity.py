"""The engine stays pure: importing it pulls in no web, database or app code."""

import subprocess
import sys


def test_engine_imports_no_service_code():
    code = (
        "import sys, liaison, liaison.montecarlo, liaison.metrics, liaison.crlb, liaison.fields, liaison.figures, liaison.cli;"
        "bad = [m for m in ('app', 'fastapi', 'sqlmodel', 'sqlalchemy', 'uvicorn', 'starlette') if m in sys.modules];"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"engine imported {out}"
