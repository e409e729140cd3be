"""The root of every error the identification raises on purpose.

Unusable logs, maps, fits, excitation parameters or a refused routine: each is a subclass of
:class:`SysidError` and names the file, key or value and what is allowed. The ``sysid`` CLI
prints such an error (and the companion's own, e.g. a bad vehicle file) as one line; any
other exception is a bug and shows its traceback.
"""

from __future__ import annotations


class SysidError(Exception):
    """Root of the identification's errors."""
