"""Where the dashboard and the migration scripts are, in a checkout or an installed wheel.

The repository keeps ``frontend/`` and ``migrations/`` at its top level; the wheel
installs them as data inside this package (``app/frontend``, ``app/migrations``, see
``pyproject.toml``). The installed copy wins, so a stray top-level ``migrations``
folder in site-packages is never picked up.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
CHECKOUT_DIR = PACKAGE_DIR.parent


def resource_dir(name: str) -> Path:
    """``frontend`` or ``migrations``: the installed copy, else the checkout's."""
    for base in (PACKAGE_DIR, CHECKOUT_DIR):
        if (base / name).is_dir():
            return base / name
    raise FileNotFoundError(f"{name}/ is neither in {PACKAGE_DIR} (installed) nor in {CHECKOUT_DIR} (checkout)")


def frontend_dir() -> Path:
    return resource_dir("frontend")


def migrations_dir() -> Path:
    return resource_dir("migrations")


def alembic_ini() -> Path | None:
    """The checkout's ``alembic.ini`` (for the ``alembic`` command); None when installed."""
    path = CHECKOUT_DIR / "alembic.ini"
    return path if path.is_file() and (CHECKOUT_DIR / "migrations").is_dir() else None
