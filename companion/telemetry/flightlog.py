"""The flight-log table every analysis uses (DESIGN.md, "Flight log").

A :class:`FlightLog` is a set of named 1-D float64 columns sharing one time column ``t`` [s]:
SI units, ENU world, FLU body, radians; ``thrust_cmd`` is the normalised 0..1 command as sent
on the wire. The table is immutable (its arrays are read-only) and is validated on
construction: every required column present, no unknown column, equal lengths, ``t`` strictly
increasing and every value finite. Errors name the column and the first bad index.

Samples may be irregular (a CSV or a raw recording); :meth:`FlightLog.resample` puts them on a
fixed grid, interpolating states linearly (angles unwrapped first) and holding commands
(zero-order hold, "previous"), as the thesis did with the MAVROS topics on a 0.02 s grid.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import CompanionError

FloatArray = NDArray[np.float64]

REQUIRED_COLUMNS: tuple[str, ...] = (
    "t",  # time [s], any origin
    "x",  # position ENU [m]
    "y",
    "z",
    "vx",  # velocity ENU [m/s]
    "vy",
    "vz",
    "roll",  # Z-X-Y Euler angles FLU->ENU [rad]
    "pitch",
    "yaw",
    "roll_cmd",  # commanded roll phi_d [rad]
    "pitch_cmd",  # commanded pitch theta_d [rad]
    "yaw_rate_cmd",  # commanded yaw rate psidot_d [rad/s]
    "thrust_cmd",  # normalised thrust command as on the wire [0..1]
    "voltage",  # measured battery voltage [V]
)
"""Columns every flight log has, in canonical (CSV) order."""

OPTIONAL_COLUMNS: tuple[str, ...] = (
    "ax",  # true acceleration ENU [m/s^2] (simulation ground truth)
    "ay",
    "az",
    "mass_added",  # payload added to the nominal mass [kg]
    "wind_x",  # wind disturbance acceleration on v_x, v_y [m/s^2]
    "wind_y",
)
"""Ground-truth columns a simulated flight may add, in canonical order."""

ALL_COLUMNS: tuple[str, ...] = REQUIRED_COLUMNS + OPTIONAL_COLUMNS

HOLD_COLUMNS: frozenset[str] = frozenset(
    {"roll_cmd", "pitch_cmd", "yaw_rate_cmd", "thrust_cmd", "mass_added"}
)
"""Piecewise-constant signals: resampled with a zero-order hold under ``method="auto"``."""

ANGLE_COLUMNS: frozenset[str] = frozenset({"roll", "pitch", "yaw"})
"""Angles [rad]: unwrapped before linear interpolation and wrapped back to [-pi, pi]."""

ResampleMethod = Literal["auto", "linear", "previous"]

TIME_TOL_S = 1e-9
"""Grid points within this of a sample time [s] count as at that sample (zero-order hold)."""


class FlightLogError(CompanionError, ValueError):
    """A flight log (table, CSV or recording) is malformed; the message names what and where."""


def _as_column(name: str, values: ArrayLike) -> FloatArray:
    try:
        arr = np.array(values, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise FlightLogError(f"column {name!r}: not numeric ({e})") from e
    if arr.ndim != 1:
        raise FlightLogError(f"column {name!r}: expected a 1-D array, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


class FlightLog:
    """An immutable table of flight signals on one time column (see module docstring).

    ``columns`` maps column names (:data:`REQUIRED_COLUMNS` plus any of
    :data:`OPTIONAL_COLUMNS`) to 1-D arrays of equal length; values are copied as float64.
    """

    __slots__ = ("_cols",)

    def __init__(self, columns: Mapping[str, ArrayLike]) -> None:
        unknown = [k for k in columns if k not in ALL_COLUMNS]
        if unknown:
            raise FlightLogError(f"unknown column(s) {unknown}; allowed: {', '.join(ALL_COLUMNS)}")
        missing = [k for k in REQUIRED_COLUMNS if k not in columns]
        if missing:
            raise FlightLogError(f"missing required column(s) {missing}")
        cols = {k: _as_column(k, columns[k]) for k in ALL_COLUMNS if k in columns}
        n = len(cols["t"])
        if n == 0:
            raise FlightLogError("flight log has no rows")
        for k, v in cols.items():
            if len(v) != n:
                raise FlightLogError(f"column {k!r} has {len(v)} rows, column 't' has {n}")
        for k, v in cols.items():
            bad = np.flatnonzero(~np.isfinite(v))
            if bad.size:
                i = int(bad[0])
                raise FlightLogError(f"column {k!r}: non-finite value {v[i]} at index {i}")
        t = cols["t"]
        bad = np.flatnonzero(np.diff(t) <= 0.0)
        if bad.size:
            i = int(bad[0]) + 1
            what = "duplicate" if t[i] == t[i - 1] else "decreasing"
            raise FlightLogError(
                f"column 't' is not strictly increasing: {what} time at index {i} "
                f"(t[{i - 1}]={t[i - 1]!r}, t[{i}]={t[i]!r})"
            )
        self._cols = cols

    # -- access ---------------------------------------------------------------------------------

    @property
    def columns(self) -> tuple[str, ...]:
        """The column names present, in canonical order."""
        return tuple(self._cols)

    @property
    def t(self) -> FloatArray:
        """The time column [s] (read-only)."""
        return self._cols["t"]

    def column(self, name: str) -> FloatArray:
        """The named column (read-only array); unknown or absent names are errors."""
        try:
            return self._cols[name]
        except KeyError:
            raise FlightLogError(
                f"no column {name!r} in this flight log; present: {', '.join(self._cols)}"
            ) from None

    def has(self, name: str) -> bool:
        """Whether the named column is present."""
        return name in self._cols

    def to_dict(self) -> dict[str, FloatArray]:
        """The columns as a new dict of (read-only) arrays."""
        return dict(self._cols)

    def __len__(self) -> int:
        return len(self._cols["t"])

    def __repr__(self) -> str:
        t = self.t
        return (
            f"FlightLog({len(self)} rows, t=[{t[0]:.3f}, {t[-1]:.3f}] s, "
            f"columns={list(self._cols)})"
        )

    @property
    def duration(self) -> float:
        """``t[-1] - t[0]`` [s]."""
        return float(self.t[-1] - self.t[0])

    @property
    def dt(self) -> float | None:
        """The grid step [s] if the samples are uniformly spaced (within 1e-9 s), else None."""
        t = self.t
        if len(t) < 2:
            return None
        d = np.diff(t)
        step = (t[-1] - t[0]) / (len(t) - 1)
        if np.all(np.abs(d - step) <= TIME_TOL_S * max(1.0, abs(t[-1]))):
            return float(step)
        return None

    # -- slicing and resampling -----------------------------------------------------------------

    def between(self, t_start: float | None = None, t_end: float | None = None) -> FlightLog:
        """The rows with ``t_start <= t <= t_end`` [s] (either bound may be None)."""
        t = self.t
        lo = 0 if t_start is None else int(np.searchsorted(t, t_start, side="left"))
        hi = len(t) if t_end is None else int(np.searchsorted(t, t_end, side="right"))
        if hi <= lo:
            raise FlightLogError(
                f"no rows in [{t_start}, {t_end}] s; the log spans [{t[0]}, {t[-1]}] s"
            )
        return FlightLog({k: v[lo:hi] for k, v in self._cols.items()})

    def resample(
        self,
        dt: float = 0.02,
        method: ResampleMethod = "auto",
        *,
        t_start: float | None = None,
        t_end: float | None = None,
    ) -> FlightLog:
        """The log on the fixed grid ``t_start + k*dt`` up to ``t_end`` (default: the log's span).

        ``method``: "linear" interpolates every column, "previous" holds every column
        (zero-order hold), "auto" holds :data:`HOLD_COLUMNS` (the commands) and interpolates
        the rest. Angles are unwrapped before linear interpolation. The grid must lie inside
        the samples (no extrapolation).
        """
        if method not in ("auto", "linear", "previous"):
            raise FlightLogError(
                f"resample method {method!r} unknown; use 'auto', 'linear' or 'previous'"
            )
        t = self.t
        t0 = float(t[0]) if t_start is None else float(t_start)
        t1 = float(t[-1]) if t_end is None else float(t_end)
        if t0 < t[0] - TIME_TOL_S or t1 > t[-1] + TIME_TOL_S:
            raise FlightLogError(
                f"grid [{t0}, {t1}] s extends beyond the samples [{t[0]}, {t[-1]}] s"
            )
        grid = time_grid(t0, t1, dt)
        out: dict[str, FloatArray] = {"t": grid}
        for k, v in self._cols.items():
            if k == "t":
                continue
            hold = method == "previous" or (method == "auto" and k in HOLD_COLUMNS)
            if hold:
                out[k] = hold_previous(t, v, grid)
            else:
                out[k] = interp_linear(t, v, grid, angle=k in ANGLE_COLUMNS)
        return FlightLog(out)

    # -- CSV ------------------------------------------------------------------------------------

    def to_csv(self, path: str | Path) -> None:
        """Write the table as CSV with a header of column names; floats round-trip exactly."""
        cols = [self._cols[k] for k in self._cols]
        with open(path, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(self._cols)
            for row in zip(*cols, strict=True):
                w.writerow([repr(float(x)) for x in row])

    @classmethod
    def from_csv(cls, path: str | Path, *, ignore_unknown: bool = False) -> FlightLog:
        """Read a CSV whose header uses the column names, as it is (``t`` [s], any origin).

        Unknown header names are errors unless ``ignore_unknown``; errors name the file, the
        line and the column.
        """
        path = Path(path)
        try:
            return cls._read_csv(path, ignore_unknown)
        except (csv.Error, UnicodeDecodeError) as e:
            raise FlightLogError(f"{path}: not a readable CSV file: {e}") from None

    @classmethod
    def _read_csv(cls, path: Path, ignore_unknown: bool) -> FlightLog:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise FlightLogError(f"{path}: empty file, expected a header line") from None
            dupes = sorted({h for h in header if header.count(h) > 1})
            if dupes:
                raise FlightLogError(f"{path}: duplicate column(s) {dupes} in the header")
            unknown = [h for h in header if h not in ALL_COLUMNS]
            if unknown and not ignore_unknown:
                raise FlightLogError(
                    f"{path}: unknown column(s) {unknown} in the header; "
                    f"allowed: {', '.join(ALL_COLUMNS)}"
                )
            keep = [i for i, h in enumerate(header) if h in ALL_COLUMNS]
            values: list[list[float]] = [[] for _ in keep]
            for row in reader:
                line = reader.line_num
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(header):
                    raise FlightLogError(
                        f"{path}, line {line}: {len(row)} fields, the header has {len(header)}"
                    )
                for j, i in enumerate(keep):
                    try:
                        values[j].append(float(row[i]))
                    except ValueError:
                        raise FlightLogError(
                            f"{path}, line {line}, column {header[i]!r}: not a number: {row[i]!r}"
                        ) from None
        try:
            return cls({header[i]: values[j] for j, i in enumerate(keep)})
        except FlightLogError as e:
            raise FlightLogError(f"{path}: {e}") from None


# -- series helpers shared with the MCAP reader ---------------------------------------------------


def time_grid(t_start: float, t_end: float, dt: float) -> FloatArray:
    """The grid ``t_start + k*dt`` [s] for k = 0.. while it does not pass ``t_end`` (+1e-9 s)."""
    if not (math.isfinite(dt) and dt > 0.0):
        raise FlightLogError(f"grid step dt must be a positive finite number of seconds: {dt!r}")
    if not (math.isfinite(t_start) and math.isfinite(t_end)) or t_end < t_start:
        raise FlightLogError(f"grid needs finite t_start <= t_end: [{t_start}, {t_end}] s")
    n = math.floor((t_end - t_start) / dt + 1e-9) + 1
    return t_start + dt * np.arange(n, dtype=np.float64)


def wrap_angle(a: FloatArray) -> FloatArray:
    """Angles [rad] wrapped to [-pi, pi]; values already inside are returned unchanged."""
    two_pi = 2.0 * math.pi
    out: FloatArray = a - two_pi * np.round(a / two_pi)
    return out


def interp_linear(
    t_src: FloatArray, y_src: FloatArray, t_grid: FloatArray, *, angle: bool = False
) -> FloatArray:
    """Linear interpolation of ``y_src(t_src)`` at ``t_grid``; ends are held, not extrapolated.

    With ``angle`` the series [rad] is unwrapped first and the result wrapped to [-pi, pi].
    """
    if angle:
        out = np.interp(t_grid, t_src, np.unwrap(y_src))
        return wrap_angle(out)
    return np.interp(t_grid, t_src, y_src)


def hold_previous(t_src: FloatArray, y_src: FloatArray, t_grid: FloatArray) -> FloatArray:
    """Zero-order hold: at each grid time the last sample at or before it (within 1e-9 s).

    Grid times before the first sample take the first sample.
    """
    idx = np.searchsorted(t_src, t_grid + TIME_TOL_S, side="right") - 1
    return np.asarray(y_src[np.clip(idx, 0, len(y_src) - 1)], dtype=np.float64)
