"""liaison: LiAISON navigation and asteroid gravity estimation with an MMAE bank of UKFs.

The engine is pure: it never imports the web service, a database, the clock or a
global random generator. The notebook API (``liaison.preset``, ``run``, ``fit``,
``bound``, ``open_results``; see :mod:`liaison.api`) is loaded on first use, so
``import liaison`` stays light. See ``docs/engine-api.md`` for the whole interface.

>>> import liaison
>>> campaign = liaison.run("vesta-j2", trials=4, seed=1, workers=2)
>>> ds = campaign.to_xarray()
"""

__version__ = "0.1.0"

# Public names of the notebook API; none of them is the name of a submodule.
_API = ("preset", "presets", "run", "fit", "bound", "open_results", "read_measurements", "Campaign", "Fit")
__all__ = ["__version__", *_API]


def __getattr__(name):
    if name in _API:
        from liaison import api

        return getattr(api, name)
    raise AttributeError(f"module 'liaison' has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *_API})
