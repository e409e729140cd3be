"""One entry point for every log kind: :func:`load_log` (and :func:`read_log` with its report).

Dispatch on the file suffix:

- ``.mcap``: a companion recording or an emulator truth recording (:mod:`sysid.logs.mcap`);
- ``.ulg``: a PX4 ULog (:mod:`sysid.logs.ulog`);
- ``.csv``: a CSV with the flight-log header as it is, or any CSV through a column-mapping
  TOML (:mod:`sysid.logs.csv_map`; ``config/maps/*.toml``).

The samples are checked and repaired as documented in :mod:`sysid.logs.repair` (a bad log is a
:class:`~companion.telemetry.flightlog.FlightLogError` naming file, column and row) and put on a
fixed grid, 0.02 s by default as in the thesis: states linearly, commands with a zero-order
hold (``dt=None`` keeps the source's own sample times).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.telemetry.flightlog import FlightLog, FlightLogError
from sysid.logs.csv_map import ColumnMap, apply_map, csv_header, identity_map, load_map
from sysid.logs.mcap import McapSource, read_mcap
from sysid.logs.repair import RepairPolicy, RepairReport, repair_table
from sysid.logs.stamps import CommandStamps, command_stamps
from sysid.logs.ulog import read_ulog

logger = logging.getLogger(__name__)

SUFFIXES = (".mcap", ".ulg", ".csv")


@dataclass(frozen=True, slots=True)
class LoadedLog:
    """A flight log, the report of what was read and repaired to make it, and the command
    changes of the file's own rows when they were resampled onto the grid (:mod:`.stamps`)."""

    log: FlightLog
    report: RepairReport
    stamps: CommandStamps | None = None


def read_log(
    path: str | Path,
    map: str | Path | ColumnMap | None = None,
    dt: float | None = 0.02,
    *,
    policy: RepairPolicy | None = None,
    mcap_source: McapSource = "auto",
) -> LoadedLog:
    """Read any supported log onto the grid ``dt`` [s]; see the module docstring.

    ``map``: a column-mapping file (or loaded map) for a CSV whose header is not the
    flight-log header; only CSV files take one. ``mcap_source`` picks the channels of an MCAP
    file ("auto": the companion's when present, else the emulator's truth rows).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in SUFFIXES:
        raise FlightLogError(f"{p}: unsupported log type {p.suffix!r}; supported: {SUFFIXES}")
    if not p.is_file():
        raise FlightLogError(f"{p}: no such file")
    if map is not None and suffix != ".csv":
        raise FlightLogError(f"{p}: a column map applies to CSV files only, not {suffix}")
    policy = policy or RepairPolicy()
    stamps: CommandStamps | None = None
    if suffix == ".mcap":
        log, report = read_mcap(p, dt, policy, mcap_source)
    elif suffix == ".ulg":
        log, report = read_ulog(p, dt, policy)
    else:
        if map is None:
            cmap = identity_map(csv_header(p), str(p))
        elif isinstance(map, ColumnMap):
            cmap = map
        else:
            cmap = load_map(map)
        raw = apply_map(p, cmap)
        clean, report = repair_table(raw, policy, warn=False)
        log = clean.flight_log()
        if dt is not None:
            stamps = command_stamps(log)
            log = log.resample(dt)
        report = dataclasses.replace(report, rows_out=len(log))
    if report.repaired:
        logger.warning("repaired: %s", report.summary())
    if report.defaulted:
        logger.info("%s: columns absent from the source: %s", p, report.defaulted)
    return LoadedLog(log=log, report=report, stamps=stamps)


def load_log(
    path: str | Path,
    map: str | Path | ColumnMap | None = None,
    dt: float | None = 0.02,
    *,
    policy: RepairPolicy | None = None,
    mcap_source: McapSource = "auto",
) -> FlightLog:
    """The flight log of ``path`` (see :func:`read_log`, which also returns the report)."""
    return read_log(path, map, dt, policy=policy, mcap_source=mcap_source).log


# -- selecting the flight part --------------------------------------------------------------------


def airborne_segments(
    log: FlightLog,
    *,
    thrust_min: float = 0.05,
    z_min: float | None = None,
    margin_s: float = 1.0,
    min_duration_s: float = 2.0,
) -> list[tuple[float, float]]:
    """Time spans [s] where the vehicle flies: ``thrust_cmd > thrust_min`` (and ``z > z_min``),
    each shrunk by ``margin_s`` at both ends (take-off and landing transients) and kept when
    at least ``min_duration_s`` long; in time order."""
    t = log.t
    flying = log.column("thrust_cmd") > thrust_min
    if z_min is not None:
        flying &= log.column("z") > z_min
    m = np.concatenate([[False], flying, [False]]).astype(np.int8)
    d = np.diff(m)
    out: list[tuple[float, float]] = []
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
        t0, t1 = float(t[a]) + margin_s, float(t[b - 1]) - margin_s
        if t1 - t0 >= min_duration_s:
            out.append((t0, t1))
    return out


def airborne(
    log: FlightLog,
    *,
    thrust_min: float = 0.05,
    z_min: float | None = None,
    margin_s: float = 1.0,
    min_duration_s: float = 2.0,
) -> FlightLog:
    """The longest airborne span of ``log`` (see :func:`airborne_segments`)."""
    segs = airborne_segments(
        log,
        thrust_min=thrust_min,
        z_min=z_min,
        margin_s=margin_s,
        min_duration_s=min_duration_s,
    )
    if not segs:
        raise FlightLogError(
            f"no airborne span of at least {min_duration_s} s (thrust_cmd > {thrust_min}"
            + (f", z > {z_min} m" if z_min is not None else "")
            + f") in {log!r}"
        )
    t0, t1 = max(segs, key=lambda s: s[1] - s[0])
    return log.between(t0, t1)
