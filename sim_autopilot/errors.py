"""The root of every error the emulator raises on purpose.

A bad emulator or wind file, endpoint, link-fault or signing option: each is a subclass of
:class:`SimAutopilotError` and names the file, key or value and what is allowed.
``sim-autopilot`` prints such an error as one line; any other exception is a bug and shows
its traceback. The emulator shares no code with the companion (it must stay replaceable by a
real PX4), so it has a root of its own.
"""

from __future__ import annotations


class SimAutopilotError(Exception):
    """Root of the emulator's errors."""


class InputError(SimAutopilotError, ValueError):
    """A value given at run time (a flag, a PARAM_SET) outside its allowed range; names it."""
