"""Apply the Alembic migrations programmatically (``liaison serve``, compose ``migrate``)."""

from __future__ import annotations

from alembic import command
from alembic.config import Config

from app.core.config import Settings
from app.paths import alembic_ini, migrations_dir


def alembic_config(settings: Settings) -> Config:
    ini = alembic_ini()  # None in an installed wheel: every option is set here
    cfg = Config(str(ini) if ini else None)
    cfg.set_main_option("script_location", str(migrations_dir()))
    cfg.set_main_option("path_separator", "os")
    cfg.attributes["data_dir"] = str(settings.data_dir)
    cfg.attributes["configure_logging"] = False
    return cfg


def upgrade(settings: Settings, revision: str = "head") -> None:
    """Bring ``<data_dir>/liaison.sqlite`` to ``revision`` (creates the file if needed)."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    command.upgrade(alembic_config(settings), revision)
