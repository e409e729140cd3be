"""When a log's commands changed, read from its own rows before they are resampled.

Resampling a log onto a fixed grid holds each command from the latest row stamped at or before
a grid instant. A logger whose rows are stamped with jitter around that same grid then shows a
change one grid step late whenever its row was stamped just after the instant (half of the
time for jitter centred on the grid): on the grid, the instants of the changes are known to one
step only. The rows' own stamps keep them to the jitter: a command that changed between two
rows began in ``(before, after]``, the stamps of the last row with the old value and the first
with the new one. :mod:`sysid.discrepancy.timing` matches these intervals to the controller's
clock.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.telemetry.flightlog import FlightLog

FloatArray = NDArray[np.float64]

COMMAND_COLUMNS = ("roll_cmd", "pitch_cmd", "thrust_cmd")
"""The commands whose changes time the log (the attitude and thrust setpoints)."""


@dataclass(frozen=True, slots=True)
class CommandStamps:
    """The command changes of a log's rows: change ``j`` began in ``(before[j], after[j]]``
    [s, the log's time base]; both increasing."""

    before: FloatArray
    after: FloatArray

    def __len__(self) -> int:
        return len(self.after)


def change_samples(cols: Mapping[str, FloatArray], n: int) -> NDArray[np.bool_]:
    """``True`` at samples ``i >= 1`` where any command column differs from sample ``i - 1``."""
    out = np.zeros(n, dtype=bool)
    for c in COMMAND_COLUMNS:
        if c in cols:
            out[1:] |= np.diff(cols[c]) != 0.0
    return out


def command_stamps(log: FlightLog) -> CommandStamps:
    """The change intervals of ``log``'s commands (module docstring); ``log`` as its rows were
    stamped, not resampled."""
    t = log.t
    cols = {c: log.column(c) for c in COMMAND_COLUMNS if log.has(c)}
    i = np.flatnonzero(change_samples(cols, len(t)))
    return CommandStamps(t[i - 1].astype(np.float64), t[i].astype(np.float64))
