"""Refusals with the field at fault as data, and their plain text.

:class:`ScenarioError` carries ``loc``, the path of the field inside a scenario; pydantic's
own errors carry theirs. :func:`describe_error` and :func:`format_validation_error` turn
either into the one-line ``field.path: message`` that the CLI prints and the API's 422 says.
"""

from __future__ import annotations

from pydantic import ValidationError
from pydantic_core import InitErrorDetails, PydanticCustomError

__all__ = ["ScenarioError", "located", "describe_error", "format_validation_error", "Cancelled", "DivergenceError"]

class ScenarioError(ValueError):
    """A scenario (or a job made of it) refused, with the field at fault as data.

    ``loc`` is the path of the field inside the scenario, e.g. ``("orbits", 1)`` or
    ``("mmae", "grids")``; ``msg`` says what is wrong in plain words.
    """

    def __init__(self, loc: tuple, msg: str, type: str = "value_error"):
        super().__init__(f"{'.'.join(map(str, loc))}: {msg}" if loc else msg)
        self.loc, self.msg, self.type = tuple(loc), msg, type


def located(title: str, loc: tuple, msg: str, value, type: str = "value_error") -> ValidationError:
    """A pydantic ValidationError at ``loc`` (relative to the model being validated)."""
    err = PydanticCustomError(type, msg.replace("{", "{{").replace("}", "}}"))
    return ValidationError.from_exception_data(title, [InitErrorDetails(type=err, loc=loc, input=value)])


def describe_error(loc, msg: str) -> tuple[str, str]:
    """The field path and plain message of one pydantic error.

    ``loc`` is the error's location tuple (every check of this module raises its error
    at the field at fault, model-level ones too), ``msg`` its message.
    """
    return ".".join(str(p) for p in loc), str(msg).removeprefix("Value error, ")


def format_validation_error(exc) -> str:
    """One line per pydantic error: ``field.path: message``."""
    lines = []
    for err in exc.errors():
        field, msg = describe_error(err["loc"], err["msg"])
        lines.append(f"{field or 'scenario'}: {msg}")
    return "\n".join(lines)


class Cancelled(Exception):
    """Raised when ``should_stop()`` asks a running simulation or estimate to stop."""


class DivergenceError(FloatingPointError):
    """The estimator produced no finite value: every hypothesis of the bank, or the augmented
    filter (every component of it), went non-finite."""
