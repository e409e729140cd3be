"""Read a recorded flight (MCAP) back: its messages, and the flight-log table.

The reader scans the file record by record itself (with the ``mcap`` library's record
parsers), so that it can tell the two failures apart:

- truncated (the process was killed, the disk filled): a record runs past the end of the file.
  Everything before it is returned, the recording is flagged ``truncated`` (with the byte
  offset) and a warning is logged. With chunked writing that is everything up to the last
  complete chunk.
- corrupt (bad magic, a chunk failing its CRC or its decompression, a malformed record or
  message): :class:`McapReadError`, naming the file and the byte offset.

Any bytes give either a :class:`Recording` or a :class:`McapReadError` (never another error).
"""

from __future__ import annotations

import io
import logging
import math
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lz4.frame
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema

from companion.errors import CompanionError
from companion.telemetry import schemas
from companion.telemetry.flightlog import (
    ALL_COLUMNS,
    ANGLE_COLUMNS,
    HOLD_COLUMNS,
    TIME_TOL_S,
    FlightLog,
    FlightLogError,
    FloatArray,
    hold_previous,
    interp_linear,
    time_grid,
)

logger = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
_MAX_CHUNK_BYTES = 1 << 30  # refuse to inflate a (corrupt) chunk claiming more than 1 GiB
_MESSAGE_HEADER_BYTES = 22

ROW_TOPIC = "/truth/flightlog"
"""Topic of JSON rows keyed by the flight-log column names (the emulator's truth recording)."""


class McapReadError(CompanionError, ValueError):
    """An MCAP file is corrupt or not an MCAP file; the message names the file and offset."""


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One decoded JSON message: ``topic``, its schema name, log time [ns] and content."""

    topic: str
    schema_name: str
    log_time_ns: int
    data: dict[str, Any]


@dataclass(frozen=True, slots=True)
class Recording:
    """The JSON messages of one MCAP file, in log-time order.

    ``truncated`` is True when the file ends inside a record (or has no footer);
    ``truncated_at`` is then the byte offset of the first incomplete record, and the messages
    are those of the complete records before it.
    """

    source: str
    messages: tuple[RecordedMessage, ...]
    metadata: Mapping[str, Mapping[str, str]] = field(default_factory=dict)
    truncated: bool = False
    truncated_at: int | None = None
    size: int = 0

    def topic(self, topic: str) -> list[RecordedMessage]:
        """The messages on one topic, in log-time order."""
        return [m for m in self.messages if m.topic == topic]

    @property
    def topics(self) -> list[str]:
        """The topics present, in order of first message."""
        return list(dict.fromkeys(m.topic for m in self.messages))

    def flight_log(self, dt: float | None = None) -> FlightLog:
        """The flight-log table (see :func:`read_flight_log`)."""
        return _flight_log(self, dt)


# -- scanning -------------------------------------------------------------------------------------


@dataclass(slots=True)
class _Scan:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[tuple[Message, int]] = field(default_factory=list)  # (message, offset)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _record(scan: _Scan, opcode: int, body: bytes, offset: int) -> None:
    """Parse one record that may appear in the data section or inside a chunk."""
    if opcode == Opcode.SCHEMA:
        s = Schema.read(_stream(body))
        scan.schemas[s.id] = s
    elif opcode == Opcode.CHANNEL:
        c = Channel.read(_stream(body))
        scan.channels[c.id] = c
    elif opcode == Opcode.MESSAGE:
        if len(body) < _MESSAGE_HEADER_BYTES:
            raise ValueError(f"message record of {len(body)} bytes is too short")
        scan.messages.append((Message.read(_stream(body), len(body)), offset))
    elif opcode == Opcode.METADATA:
        m = Metadata.read(_stream(body))
        scan.metadata[m.name] = dict(m.metadata)
    elif opcode == Opcode.CHUNK:
        _chunk(scan, body, offset)
    # anything else (header, indexes, statistics, attachments, unknown) carries no messages


def _chunk(scan: _Scan, body: bytes, offset: int) -> None:
    chunk = Chunk.read(_stream(body))
    size = int(chunk.uncompressed_size)
    if size > _MAX_CHUNK_BYTES:
        raise ValueError(f"chunk claims {size} uncompressed bytes")
    if chunk.compression == "zstd":
        data = zstandard.decompress(chunk.data, max_output_size=size)
    elif chunk.compression == "lz4":
        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unsupported chunk compression {chunk.compression!r}")
    if len(data) != size:
        raise ValueError(f"chunk inflates to {len(data)} bytes, its header says {size}")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise ValueError("chunk CRC mismatch")
    pos = 0
    while pos < len(data):
        if pos + 9 > len(data):
            raise ValueError(f"record header cut at {pos} bytes into the chunk")
        opcode = data[pos]
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        end = pos + 9 + length
        if end > len(data):
            raise ValueError(f"record at {pos} bytes into the chunk runs past its end")
        if opcode != Opcode.CHUNK:  # chunks do not nest
            _record(scan, opcode, data[pos + 9 : end], offset)
        pos = end


def _scan_bytes(path: str, data: bytes) -> tuple[_Scan, int | None]:
    """All records of ``data``; returns the scan and the truncation offset (None if whole)."""
    if data[:8] != MAGIC:
        raise McapReadError(f"{path}: byte offset 0: not an MCAP file (magic {data[:8]!r})")
    scan = _Scan()
    off = 8
    while True:
        if off + 9 > len(data):
            return scan, off
        opcode = data[off]
        length = int.from_bytes(data[off + 1 : off + 9], "little")
        end = off + 9 + length
        if end > len(data):
            return scan, off
        try:
            _record(scan, opcode, data[off + 9 : end], off)
        except Exception as e:
            try:
                name = Opcode(opcode).name.lower()
            except ValueError:
                name = f"opcode 0x{opcode:02x}"
            raise McapReadError(
                f"{path}: corrupt {name} record at byte offset {off}: {type(e).__name__}: {e}"
            ) from e
        if opcode == Opcode.FOOTER:
            tail = data[end:]
            if tail == MAGIC:
                return scan, None
            if MAGIC.startswith(tail):
                return scan, end
            raise McapReadError(f"{path}: byte offset {end}: bad closing magic {tail[:8]!r}")
        off = end


def read_recording(path: str | Path) -> Recording:
    """Read every JSON message of an MCAP file (a truncated file: up to its last record)."""
    return parse_recording(Path(path).read_bytes(), source=str(path))


def parse_recording(data: bytes, source: str = "<bytes>") -> Recording:
    """Like :func:`read_recording`, from the bytes of a file; ``source`` names it in errors."""
    path = source
    scan, truncated_at = _scan_bytes(path, data)
    out: list[RecordedMessage] = []
    for msg, offset in scan.messages:
        channel = scan.channels.get(msg.channel_id)
        if channel is None:
            raise McapReadError(
                f"{path}: message at byte offset {offset} refers to unknown channel "
                f"{msg.channel_id}"
            )
        if channel.message_encoding != "json":
            continue
        schema = scan.schemas.get(channel.schema_id)
        try:
            content = schemas.decode(msg.data)
        except (ValueError, UnicodeDecodeError) as e:
            raise McapReadError(
                f"{path}: message on {channel.topic} at log time {msg.log_time} ns "
                f"(record at byte offset {offset}): invalid JSON: {e}"
            ) from e
        out.append(
            RecordedMessage(
                topic=channel.topic,
                schema_name=schema.name if schema is not None else "",
                log_time_ns=int(msg.log_time),
                data=content,
            )
        )
    out.sort(key=lambda m: m.log_time_ns)  # stable: file order within a log time
    if truncated_at is not None:
        last = f"{out[-1].log_time_ns / 1e9:.3f} s" if out else "no message"
        logger.warning(
            "%s is truncated at byte offset %d of %d: read %d messages (up to %s) from the "
            "complete records before it",
            path,
            truncated_at,
            len(data),
            len(out),
            last,
        )
    return Recording(
        source=source,
        messages=tuple(out),
        metadata=scan.metadata,
        truncated=truncated_at is not None,
        truncated_at=truncated_at,
        size=len(data),
    )


def read_flight_log(
    path: str | Path, *, dt: float | None = None, strict: bool = False
) -> FlightLog:
    """The flight-log table of a recorded flight.

    Rows: the ``/state`` sample times (``dt`` None) or the grid ``t0 + k*dt`` [s], from the
    first time at which both a state and a setpoint exist (commands are undefined before the
    first setpoint) to the last state. States are interpolated linearly (angles unwrapped),
    the setpoint columns ``roll_cmd, pitch_cmd, yaw_rate_cmd`` (= u[0:3]) and ``thrust_cmd``
    (the wire value, 0..1) are zero-order held, ``/truth`` fills the optional columns.

    A file with ``/truth/flightlog`` rows and no ``/state`` (the emulator's truth recording)
    gives those rows as they are (resampled if ``dt`` is given). A truncated file is read up
    to its last complete chunk with a warning, or is an error with ``strict``.
    """
    rec = read_recording(path)
    if strict and rec.truncated:
        raise McapReadError(f"{rec.source}: truncated at byte offset {rec.truncated_at}")
    return rec.flight_log(dt)


# -- the table ------------------------------------------------------------------------------------


def _series(
    rec: Recording, topic: str, fields: Mapping[str, Callable[[dict[str, Any]], Any]]
) -> tuple[FloatArray, dict[str, FloatArray]]:
    """Times [s] and named float columns of one topic (null -> NaN), sorted, de-duplicated."""
    msgs = rec.topic(topic)
    t = np.empty(len(msgs))
    cols = {k: np.empty(len(msgs)) for k in fields}
    for i, m in enumerate(msgs):
        try:
            t[i] = float(m.data["t"])
            for k, get in fields.items():
                v = get(m.data)
                cols[k][i] = math.nan if v is None else float(v)
        except (KeyError, IndexError, TypeError, ValueError) as e:
            raise FlightLogError(
                f"{rec.source}: malformed {topic} message at log time {m.log_time_ns} ns: "
                f"{type(e).__name__}: {e}"
            ) from None
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0.0]) if len(t) else np.zeros(0, dtype=bool)
    if not np.all(keep):
        logger.warning(
            "%s: %d %s messages repeat an earlier time; the first one is kept",
            rec.source,
            int(np.count_nonzero(~keep)),
            topic,
        )
    return t[keep], {k: v[order][keep] for k, v in cols.items()}


def _nth(key: str, i: int) -> Callable[[dict[str, Any]], Any]:
    def get(d: dict[str, Any]) -> Any:
        v = d[key]
        return None if v is None else v[i]

    return get


def _key(key: str) -> Callable[[dict[str, Any]], Any]:
    return lambda d: d[key]


_STATE_FIELDS = {
    "x": _nth("p_enu", 0),
    "y": _nth("p_enu", 1),
    "z": _nth("p_enu", 2),
    "vx": _nth("v_enu", 0),
    "vy": _nth("v_enu", 1),
    "vz": _nth("v_enu", 2),
    "roll": _nth("euler", 0),
    "pitch": _nth("euler", 1),
    "yaw": _nth("euler", 2),
    "voltage": _key("voltage"),
}
_SETPOINT_FIELDS = {
    "roll_cmd": _nth("u", 0),
    "pitch_cmd": _nth("u", 1),
    "yaw_rate_cmd": _nth("u", 2),
    "thrust_cmd": _key("thrust_cmd"),
}
_TRUTH_FIELDS = {
    "ax": _nth("a_enu", 0),
    "ay": _nth("a_enu", 1),
    "az": _nth("a_enu", 2),
    "mass_added": _key("mass_added"),
    "wind_x": _nth("wind_xy", 0),
    "wind_y": _nth("wind_xy", 1),
}


def _onto(name: str, t: FloatArray, y: FloatArray, grid: FloatArray) -> FloatArray | None:
    """Column ``name`` sampled at ``(t, y)`` put on ``grid`` from its finite samples, or None."""
    ok = np.isfinite(y)
    if not np.any(ok):
        return None
    t, y = t[ok], y[ok]
    if name in HOLD_COLUMNS:
        return hold_previous(t, y, grid)
    return interp_linear(t, y, grid, angle=name in ANGLE_COLUMNS)


def _rows_log(rec: Recording, dt: float | None) -> FlightLog:
    """The table from rows that already carry the column names (the emulator's truth file)."""
    msgs = rec.topic(ROW_TOPIC)
    names = [c for c in ALL_COLUMNS if all(m.data.get(c) is not None for m in msgs)]
    _, cols = _series(rec, ROW_TOPIC, {c: _key(c) for c in names})
    try:
        log = FlightLog(cols)
        return log if dt is None else log.resample(dt)
    except FlightLogError as e:
        raise FlightLogError(f"{rec.source}: {ROW_TOPIC}: {e}") from None


def _flight_log(rec: Recording, dt: float | None) -> FlightLog:
    note = f" (file truncated at byte offset {rec.truncated_at})" if rec.truncated else ""
    ts, states = _series(rec, "/state", _STATE_FIELDS)
    if len(ts) == 0 and rec.topic(ROW_TOPIC):
        return _rows_log(rec, dt)
    if len(ts) == 0:
        raise FlightLogError(f"{rec.source}: no /state messages{note}")
    tc, cmds = _series(rec, "/setpoint", _SETPOINT_FIELDS)
    if len(tc) == 0:
        raise FlightLogError(
            f"{rec.source}: no /setpoint messages{note}: the command columns cannot be built"
        )
    t_begin = max(float(ts[0]), float(tc[0]))
    if dt is None:
        grid = ts[ts >= t_begin - TIME_TOL_S]
    elif t_begin <= ts[-1]:
        grid = time_grid(t_begin, float(ts[-1]), dt)
    else:
        grid = ts[:0]
    if len(grid) == 0:
        raise FlightLogError(
            f"{rec.source}: no state at or after the first setpoint (t = {t_begin} s){note}"
        )
    cols: dict[str, FloatArray] = {"t": grid}
    for t_src, series in ((ts, states), (tc, cmds)):
        for name, y in series.items():
            col = _onto(name, t_src, y, grid)
            if col is None:
                raise FlightLogError(f"{rec.source}: column {name!r} has no finite sample{note}")
            cols[name] = col
    tt, truth = _series(rec, "/truth", _TRUTH_FIELDS)
    for name, y in truth.items():
        col = _onto(name, tt, y, grid) if len(tt) else None
        if col is not None:
            cols[name] = col
    return FlightLog(cols)
