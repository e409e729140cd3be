"""The root of every error the companion raises on purpose.

Bad input (a config file, a flag, a log), a refused or failed flight: each is a subclass of
:class:`CompanionError` and carries a message that names the file, key or value and what is
allowed. ``companion``'s CLI prints such an error as one line; any other exception is a bug
and shows its traceback. The built-in base of each subclass (``ValueError`` for bad input,
``RuntimeError`` for a failed flight) is kept for callers that catch those.
"""

from __future__ import annotations


class CompanionError(Exception):
    """Root of the companion's errors."""


class UsageError(CompanionError, ValueError):
    """An option value the companion cannot use (outside the config files); names it."""
