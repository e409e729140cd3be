"""Real-log timing for synthetic flights: what a flight logger does to the samples.

A synthetic flight's log is exact: every row at its grid instant. A real logger stamps rows
with jitter, drops some and writes some twice, and the commands it holds come from a
controller running on its own clock (the flight is flown with ``FlightSpec.control_period``
for that). :func:`degrade` applies the logger's part and reads the result back through the
same path as a real CSV log (:func:`sysid.logs.read_log`: repair, then resampling to the
grid, commands held), so the analysis sees what it would see from a real log.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.telemetry.flightlog import FlightLog
from sysid.logs import read_log
from sysid.logs.stamps import CommandStamps, command_stamps


@dataclass(frozen=True, slots=True)
class LoggerTiming:
    """``jitter_s``: standard deviation [s] of a row's stamp (clipped to 3 sigma);
    ``drop``, ``duplicate``: shares of rows dropped and written twice."""

    jitter_s: float = 0.001
    drop: float = 0.02
    duplicate: float = 0.01

    def __post_init__(self) -> None:
        if not 0.0 <= self.jitter_s < 0.005:
            raise ValueError(f"jitter_s = {self.jitter_s!r}: allowed 0 <= jitter < 0.005 s")
        for name in ("drop", "duplicate"):
            v = getattr(self, name)
            if not 0.0 <= v < 0.2:
                raise ValueError(f"{name} = {v!r}: allowed 0 <= share < 0.2")


def degrade(
    log: FlightLog, rng: np.random.Generator, timing: LoggerTiming | None = None
) -> tuple[FlightLog, CommandStamps]:
    """``log`` as a real logger would have written it, read back onto its grid, and the
    command changes of the logger's rows (what a reader of that file knows)."""
    timing = timing or LoggerTiming()
    d = log.to_dict()
    t = np.asarray(d["t"], dtype=np.float64)
    n = len(t)
    j = np.clip(rng.normal(0.0, timing.jitter_s, n), -3 * timing.jitter_s, 3 * timing.jitter_s)
    keep = rng.random(n) >= timing.drop
    keep[[0, -1]] = True  # the span stays the same
    twice = rng.random(n) < timing.duplicate
    idx = np.flatnonzero(keep)
    idx = np.sort(np.concatenate([idx, idx[twice[idx]]]))
    rows = {k: np.asarray(v)[idx] for k, v in d.items()}
    rows["t"] = (t + j)[idx]
    dt = float(t[1] - t[0])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "logged.csv"
        names = list(rows)
        table = np.column_stack([rows[k] for k in names])
        np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
        out = read_log(path, dt=None).log
    grid = out.resample(dt, t_start=float(np.ceil(out.t[0] / dt) * dt), t_end=float(out.t[-1]))
    return grid, command_stamps(out)
