"""Column-mapping files: how a foreign CSV becomes flight-log columns (config/maps/*.toml).

A CSV whose header already uses the flight-log names (DESIGN.md) needs no map. Any other CSV
needs one TOML file, validated strictly on load (unknown key, missing key, wrong type or a value
outside its allowed set raises :class:`MapError` naming the file, the key, the value and what
is allowed)::

    [map]                      # required
    name = "nanobench"         # required, free text
    description = "..."        # optional
    delimiter = ","            # optional, one character (default ",")

    [time]                     # required
    source = "t"               # CSV column holding the sample time
    unit = "s"                 # s | ms | us | ns
    origin = "start"           # "start" (t - earliest t) | "source" (as is) | a number
                               # (subtracted, in the source unit)

    [quaternion]               # optional: roll, pitch, yaw from a unit quaternion
    w = "qw"                   # CSV column of each component
    x = "qx"
    y = "qy"
    z = "qz"
    frame = "enu_flu"          # enu_flu (body FLU -> world ENU) | ned_frd (body FRD -> NED, PX4)

    [columns.<flight-log column>]   # one table per flight-log column (t excluded)
    source = "name"            # CSV column, or a list of columns averaged (e.g. four motors)
    scale = 1.0                # optional
    offset = 0.0               # optional, added after scale (source unit)
    sign = 1                   # optional, +1 or -1
    unit = "rad"               # angle columns only: rad | deg (deg/s for yaw_rate_cmd)
    range = [0.0, 65535.0]     # thrust_cmd only: raw command range mapped onto 0..1
    valid = [lo, hi]           # optional: converted values outside are missing (NaN), then
                               # repaired or rejected like any missing sample
    default = 0.0              # instead of source: the column is absent from the CSV and is
                               # filled with this constant (reported as "defaulted")
    note = "..."               # optional, free text (why, where the convention comes from)

Conversion of one column, in this order: average the sources; ``(raw - lo) / (hi - lo)`` if
``range``; ``sign * (scale * raw + offset)``; degrees to radians if ``unit = "deg"``; values
outside ``valid`` become missing. Every required flight-log column must have a table (with a
source or a default) unless ``[quaternion]`` provides roll, pitch and yaw; the optional columns
(ax, ay, az, mass_added, wind_x, wind_y) may be omitted.
"""

from __future__ import annotations

import csv
import difflib
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from companion.telemetry.flightlog import (
    ALL_COLUMNS,
    REQUIRED_COLUMNS,
    FlightLogError,
    FloatArray,
)
from sysid.errors import SysidError
from sysid.logs.repair import IntArray, RawTable
from sysid.logs.ulog import euler_zxy_from_quaternion

TimeUnit = Literal["s", "ms", "us", "ns"]
AngleUnit = Literal["rad", "deg"]
QuaternionFrame = Literal["enu_flu", "ned_frd"]

TIME_UNITS: dict[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
"""Seconds per unit of the time column."""

ANGLE_UNIT_COLUMNS: frozenset[str] = frozenset(
    {"roll", "pitch", "yaw", "roll_cmd", "pitch_cmd", "yaw_rate_cmd"}
)
"""Columns that take ``unit = "rad" | "deg"`` (yaw_rate_cmd: rad/s | deg/s)."""

_MAP_KEYS = {"name", "description", "delimiter"}
_TIME_KEYS = {"source", "unit", "origin"}
_QUAT_KEYS = {"w", "x", "y", "z", "frame"}
_COLUMN_KEYS = {"source", "scale", "offset", "sign", "unit", "range", "valid", "default", "note"}
_TOP_KEYS = {"map", "time", "quaternion", "columns"}


class MapError(SysidError, ValueError):
    """A column-mapping file is malformed, or does not fit the CSV it is applied to."""


@dataclass(frozen=True, slots=True)
class TimeSpec:
    """The time column: ``source`` in ``unit``; ``origin`` "start", "source" or a number."""

    source: str
    unit: TimeUnit = "s"
    origin: str | float = "start"


@dataclass(frozen=True, slots=True)
class QuaternionSpec:
    """Columns of a unit quaternion (w, x, y, z) rotating body to world in ``frame``."""

    w: str
    x: str
    y: str
    z: str
    frame: QuaternionFrame = "enu_flu"


@dataclass(frozen=True, slots=True)
class ColumnSpec:
    """How one flight-log column is made (see the module docstring for the order)."""

    name: str
    sources: tuple[str, ...] = ()
    scale: float = 1.0
    offset: float = 0.0
    sign: int = 1
    unit: AngleUnit = "rad"
    range: tuple[float, float] | None = None
    valid: tuple[float, float] | None = None
    default: float | None = None
    note: str = ""

    def convert(self, raw: FloatArray) -> FloatArray:
        """The flight-log values [SI] of the raw source values (``valid`` not applied)."""
        v = np.asarray(raw, dtype=np.float64)
        if self.range is not None:
            lo, hi = self.range
            v = (v - lo) / (hi - lo)
        v = self.sign * (self.scale * v + self.offset)
        if self.unit == "deg":
            v = np.deg2rad(v)
        out: FloatArray = np.asarray(v, dtype=np.float64)
        return out


@dataclass(frozen=True, slots=True)
class ColumnMap:
    """A validated column-mapping file."""

    path: str
    name: str
    time: TimeSpec
    columns: tuple[ColumnSpec, ...]
    quaternion: QuaternionSpec | None = None
    description: str = ""
    delimiter: str = ","

    def column(self, name: str) -> ColumnSpec | None:
        """The spec of flight-log column ``name``, or None."""
        for c in self.columns:
            if c.name == name:
                return c
        return None

    @property
    def source_columns(self) -> tuple[str, ...]:
        """Every CSV column the map reads, in first-use order."""
        names: list[str] = [self.time.source]
        if self.quaternion is not None:
            q = self.quaternion
            names += [q.w, q.x, q.y, q.z]
        for c in self.columns:
            names += list(c.sources)
        return tuple(dict.fromkeys(names))

    @property
    def defaulted(self) -> tuple[str, ...]:
        """Flight-log columns filled with a constant (absent from the source)."""
        return tuple(c.name for c in self.columns if c.default is not None)


# -- loading --------------------------------------------------------------------------------------


def _where(path: str, table: str, key: str | None = None) -> str:
    return f"{path}: [{table}]" + (f" key {key!r}" if key is not None else "")


def _check_keys(path: str, table: str, got: Mapping[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(got) - allowed)
    if unknown:
        hint = ""
        close = difflib.get_close_matches(unknown[0], sorted(allowed), n=1)
        if close:
            hint = f" (did you mean {close[0]!r}?)"
        raise MapError(
            f"{_where(path, table)}: unknown key(s) {unknown}{hint}; "
            f"allowed keys: {', '.join(sorted(allowed))}"
        )


def _table(path: str, doc: Mapping[str, Any], name: str, required: bool) -> dict[str, Any] | None:
    if name not in doc:
        if required:
            raise MapError(f"{path}: missing required table [{name}]")
        return None
    value = doc[name]
    if not isinstance(value, dict):
        raise MapError(f"{path}: [{name}] must be a table, got {type(value).__name__}")
    return value


def _str(path: str, table: str, d: Mapping[str, Any], key: str, default: str | None = None) -> str:
    if key not in d:
        if default is None:
            raise MapError(f"{_where(path, table, key)}: missing (a string is required)")
        return default
    v = d[key]
    if not isinstance(v, str) or (default is None and not v):
        raise MapError(f"{_where(path, table, key)} = {v!r}: expected a non-empty string")
    return v


def _choice(
    path: str, table: str, d: Mapping[str, Any], key: str, allowed: Sequence[str], default: str
) -> str:
    v = d.get(key, default)
    if v not in allowed:
        raise MapError(
            f"{_where(path, table, key)} = {v!r}: allowed values {', '.join(map(repr, allowed))}"
        )
    return str(v)


def _number(path: str, table: str, d: Mapping[str, Any], key: str, default: float) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise MapError(f"{_where(path, table, key)} = {v!r}: expected a finite number")
    return float(v)


def _pair(path: str, table: str, d: Mapping[str, Any], key: str) -> tuple[float, float] | None:
    if key not in d:
        return None
    v = d[key]
    ok = (
        isinstance(v, list)
        and len(v) == 2
        and all(not isinstance(x, bool) and isinstance(x, int | float) for x in v)
        and all(math.isfinite(float(x)) for x in v)
    )
    if not ok or not float(v[0]) < float(v[1]):
        raise MapError(
            f"{_where(path, table, key)} = {v!r}: expected [lo, hi], two finite numbers, lo < hi"
        )
    return float(v[0]), float(v[1])


def _time(path: str, d: Mapping[str, Any]) -> TimeSpec:
    _check_keys(path, "time", d, _TIME_KEYS)
    source = _str(path, "time", d, "source")
    unit = _choice(path, "time", d, "unit", tuple(TIME_UNITS), "s")
    origin_raw = d.get("origin", "start")
    origin: str | float
    if isinstance(origin_raw, str):
        if origin_raw not in ("start", "source"):
            raise MapError(
                f"{_where(path, 'time', 'origin')} = {origin_raw!r}: allowed values "
                "'start', 'source' or a number (in the source unit)"
            )
        origin = origin_raw
    else:
        origin = _number(path, "time", d, "origin", 0.0)
    return TimeSpec(source=source, unit=unit, origin=origin)  # type: ignore[arg-type]


def _quaternion(path: str, d: Mapping[str, Any]) -> QuaternionSpec:
    _check_keys(path, "quaternion", d, _QUAT_KEYS)
    frame = _choice(path, "quaternion", d, "frame", ("enu_flu", "ned_frd"), "enu_flu")
    return QuaternionSpec(
        w=_str(path, "quaternion", d, "w"),
        x=_str(path, "quaternion", d, "x"),
        y=_str(path, "quaternion", d, "y"),
        z=_str(path, "quaternion", d, "z"),
        frame=frame,  # type: ignore[arg-type]
    )


def _column(path: str, name: str, d: Mapping[str, Any]) -> ColumnSpec:
    table = f"columns.{name}"
    _check_keys(path, table, d, _COLUMN_KEYS)
    has_source, has_default = "source" in d, "default" in d
    if has_source == has_default:
        raise MapError(
            f"{_where(path, table)}: give exactly one of 'source' (a CSV column or a list of "
            "columns) or 'default' (a constant for a column the CSV lacks)"
        )
    sources: tuple[str, ...] = ()
    default: float | None = None
    if has_source:
        src = d["source"]
        if isinstance(src, str) and src:
            sources = (src,)
        elif isinstance(src, list) and src and all(isinstance(s, str) and s for s in src):
            sources = tuple(src)
        else:
            raise MapError(
                f"{_where(path, table, 'source')} = {src!r}: expected a column name or a "
                "non-empty list of column names"
            )
    else:
        default = _number(path, table, d, "default", 0.0)
        extra = sorted(set(d) & {"scale", "offset", "sign", "unit", "range"})
        if extra:
            raise MapError(
                f"{_where(path, table)}: {extra} have no effect with 'default' (the constant "
                "is already in flight-log units); remove them"
            )
    sign_raw = d.get("sign", 1)
    if isinstance(sign_raw, bool) or sign_raw not in (1, -1):
        raise MapError(f"{_where(path, table, 'sign')} = {sign_raw!r}: allowed values 1, -1")
    if "unit" in d and name not in ANGLE_UNIT_COLUMNS:
        raise MapError(
            f"{_where(path, table, 'unit')}: only angle columns take a unit "
            f"({', '.join(sorted(ANGLE_UNIT_COLUMNS))}); use 'scale' for {name!r}"
        )
    unit = _choice(path, table, d, "unit", ("rad", "deg"), "rad")
    rng = _pair(path, table, d, "range")
    if rng is not None and name != "thrust_cmd":
        raise MapError(f"{_where(path, table, 'range')}: only thrust_cmd takes a command range")
    scale = _number(path, table, d, "scale", 1.0)
    if scale == 0.0:
        raise MapError(f"{_where(path, table, 'scale')} = 0: must be non-zero")
    note = d.get("note", "")
    if not isinstance(note, str):
        raise MapError(f"{_where(path, table, 'note')} = {note!r}: expected a string")
    return ColumnSpec(
        name=name,
        sources=sources,
        scale=scale,
        offset=_number(path, table, d, "offset", 0.0),
        sign=int(sign_raw),
        unit=unit,  # type: ignore[arg-type]
        range=rng,
        valid=_pair(path, table, d, "valid"),
        default=default,
        note=note,
    )


def parse_map(doc: Mapping[str, Any], path: str = "<map>") -> ColumnMap:
    """Validate a parsed TOML document (``path`` names it in errors)."""
    _check_keys(path, "<top level>", doc, _TOP_KEYS)
    meta = _table(path, doc, "map", required=True)
    assert meta is not None
    _check_keys(path, "map", meta, _MAP_KEYS)
    name = _str(path, "map", meta, "name")
    description = _str(path, "map", meta, "description", "")
    delimiter = _str(path, "map", meta, "delimiter", ",")
    if len(delimiter) != 1:
        raise MapError(f"{_where(path, 'map', 'delimiter')} = {delimiter!r}: one character")
    time_t = _table(path, doc, "time", required=True)
    assert time_t is not None
    time = _time(path, time_t)
    quat_t = _table(path, doc, "quaternion", required=False)
    quat = _quaternion(path, quat_t) if quat_t is not None else None
    cols_t = _table(path, doc, "columns", required=True)
    assert cols_t is not None
    allowed = [c for c in ALL_COLUMNS if c != "t"]
    specs: list[ColumnSpec] = []
    for col, body in cols_t.items():
        if col not in allowed:
            close = difflib.get_close_matches(col, allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise MapError(
                f"{path}: [columns.{col}]: not a flight-log column{hint}; "
                f"allowed: {', '.join(allowed)}"
            )
        if not isinstance(body, dict):
            raise MapError(f"{path}: [columns.{col}] must be a table, got {body!r}")
        specs.append(_column(path, col, body))
    names = {s.name for s in specs}
    if quat is not None:
        both = sorted(names & {"roll", "pitch", "yaw"})
        if both:
            raise MapError(
                f"{path}: [quaternion] provides roll, pitch and yaw; remove [columns.{both[0]}]"
            )
        names |= {"roll", "pitch", "yaw"}
    missing = [c for c in REQUIRED_COLUMNS if c != "t" and c not in names]
    if missing:
        raise MapError(
            f"{path}: no [columns.<name>] table for required flight-log column(s) {missing}; "
            "give a 'source' or, if the CSV lacks it, a documented 'default'"
        )
    order = {c: i for i, c in enumerate(ALL_COLUMNS)}
    specs.sort(key=lambda s: order[s.name])
    return ColumnMap(
        path=path,
        name=name,
        description=description,
        delimiter=delimiter,
        time=time,
        quaternion=quat,
        columns=tuple(specs),
    )


def load_map(path: str | Path) -> ColumnMap:
    """Read and validate a column-mapping TOML file."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise MapError(f"{p}: column-mapping file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise MapError(f"{p}: not valid TOML: {e}") from None
    return parse_map(doc, str(p))


# -- applying a map to a CSV ----------------------------------------------------------------------


def read_csv_columns(
    path: str | Path, names: Sequence[str], *, delimiter: str = ","
) -> tuple[dict[str, FloatArray], IntArray, list[str]]:
    """The named columns of a CSV as float64 (an empty field is NaN), their line numbers and
    the header. A missing column, a ragged row or a non-number is an error naming the file,
    the line and the column."""
    p = Path(path)
    try:
        with open(p, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f, delimiter=delimiter)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise FlightLogError(f"{p}: empty file, expected a header line") from None
            dupes = sorted({h for h in header if header.count(h) > 1})
            if dupes:
                raise FlightLogError(f"{p}: duplicate column(s) {dupes} in the header")
            index = {h: i for i, h in enumerate(header)}
            absent = [n for n in names if n not in index]
            if absent:
                close = difflib.get_close_matches(absent[0], header, n=3)
                hint = f"; close matches: {close}" if close else ""
                raise FlightLogError(f"{p}: no column(s) {absent} in the header{hint}")
            cols = [index[n] for n in names]
            values: list[list[float]] = [[] for _ in names]
            lines: list[int] = []
            nan = math.nan
            for row in reader:
                line = reader.line_num
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(header):
                    raise FlightLogError(
                        f"{p}, line {line}: {len(row)} fields, the header has {len(header)}"
                    )
                for j, i in enumerate(cols):
                    cell = row[i].strip()
                    if not cell or cell.lower() in ("nan", "null", "none"):
                        values[j].append(nan)
                        continue
                    try:
                        values[j].append(float(cell))
                    except ValueError:
                        raise FlightLogError(
                            f"{p}, line {line}, column {header[i]!r}: not a number: {row[i]!r}"
                        ) from None
                lines.append(line)
    except (csv.Error, UnicodeDecodeError) as e:
        raise FlightLogError(f"{p}: not a readable CSV file: {e}") from None
    if not lines:
        raise FlightLogError(f"{p}: no data rows after the header")
    out = {n: np.asarray(v, dtype=np.float64) for n, v in zip(names, values, strict=True)}
    return out, np.asarray(lines, dtype=np.int64), header


def csv_header(path: str | Path, delimiter: str = ",") -> list[str]:
    """The header fields of a CSV file (stripped)."""
    p = Path(path)
    try:
        with open(p, newline="", encoding="utf-8-sig") as f:
            first = next(csv.reader(f, delimiter=delimiter), None)
    except (OSError, csv.Error, UnicodeDecodeError) as e:
        raise FlightLogError(f"{p}: not a readable CSV file: {e}") from None
    if first is None:
        raise FlightLogError(f"{p}: empty file, expected a header line")
    return [h.strip() for h in first]


def identity_map(header: Sequence[str], path: str = "<flight-log header>") -> ColumnMap:
    """The map of a CSV whose header already uses the flight-log names (t in s, as is)."""
    unknown = [h for h in header if h not in ALL_COLUMNS]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if unknown or missing:
        raise MapError(
            f"{path}: the header is not the flight-log header (unknown: {unknown}, missing: "
            f"{missing}); pass a column map (config/maps/*.toml) for this CSV"
        )
    specs = tuple(ColumnSpec(name=c, sources=(c,)) for c in ALL_COLUMNS if c in header and c != "t")
    return ColumnMap(
        path=path,
        name="flight-log header",
        time=TimeSpec(source="t", unit="s", origin="source"),
        columns=specs,
    )


def apply_map(path: str | Path, cmap: ColumnMap) -> RawTable:
    """Read ``path`` through ``cmap``: flight-log columns on the CSV's own (raw) time base."""
    p = Path(path)
    try:
        raw, lines, _ = read_csv_columns(p, cmap.source_columns, delimiter=cmap.delimiter)
    except FlightLogError as e:
        if "no column(s)" in str(e):
            raise MapError(f"{cmap.path}: does not fit {e}") from None
        raise
    t_raw = raw[cmap.time.source]
    bad = np.flatnonzero(~np.isfinite(t_raw))
    if bad.size:
        i = int(bad[0])
        raise FlightLogError(
            f"{p}, line {int(lines[i])}, column {cmap.time.source!r}: time is missing or "
            f"not finite ({t_raw[i]!r}); a sample without a time cannot be placed"
        )
    origin = cmap.time.origin
    if origin == "start":
        t0 = float(np.min(t_raw))
    elif origin == "source":
        t0 = 0.0
    else:
        t0 = float(origin)
    t = (t_raw - t0) * TIME_UNITS[cmap.time.unit]
    n = len(t)
    cols: dict[str, FloatArray] = {}
    invalid: dict[str, int] = {}
    if cmap.quaternion is not None:
        q = cmap.quaternion
        quat = np.column_stack([raw[q.w], raw[q.x], raw[q.y], raw[q.z]])
        euler = euler_zxy_from_quaternion(quat, q.frame)
        cols["roll"], cols["pitch"], cols["yaw"] = euler[:, 0], euler[:, 1], euler[:, 2]
    for spec in cmap.columns:
        if spec.default is not None:
            cols[spec.name] = np.full(n, spec.default)
            continue
        stack = np.column_stack([raw[s] for s in spec.sources])
        # mean of the sources; a missing source makes the sample missing (NaN), never a
        # silently different average
        v = spec.convert(np.mean(stack, axis=1))
        if spec.valid is not None:
            lo, hi = spec.valid
            out_of = np.isfinite(v) & ((v < lo) | (v > hi))
            if np.any(out_of):
                invalid[spec.name] = int(np.count_nonzero(out_of))
                v = np.where(out_of, np.nan, v)
        cols[spec.name] = v
    return RawTable(
        source=str(p),
        t=t,
        columns=cols,
        rows=lines,
        row_kind="line",
        defaulted=cmap.defaulted,
        invalid=invalid,
    )
