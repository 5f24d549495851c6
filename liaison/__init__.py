"""liaison: LiAISON navigation and asteroid gravity estimation with an MMAE bank of UKFs.

The engine is pure: it never imports the web service, a database, the clock or a
global random generator. See ``docs/engine-api.md`` for the public interface.
"""

__version__ = "0.1.0"
