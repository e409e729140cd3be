"""Truth recording of the emulator: one MCAP file, JSON rows with the flight-log columns.

Channel ``/truth/flightlog`` carries, at the telemetry rate, the flight-log table of DESIGN.md
(ENU/FLU, SI, radians, thrust_cmd normalised as applied) plus the truth-only columns ``ax, ay,
az, mass_added, wind_x, wind_y``. Channel ``/events`` carries every STATUSTEXT the autopilot
sends (arming, mode changes, failsafes such as "Offboard signal lost"), as ``windnav.Event``
messages ``{t [s], level, kind: "autopilot", text, severity}`` (the fields of the companion's
events, so one reader serves both files). Log times are simulated nanoseconds, so a lockstep run
with the same seed gives the same file content.

Crash safety: chunks go straight to the OS (no user-space buffer) and a chunk is closed at the
latest every ``flush_period_s`` of simulated time, so a SIGKILL leaves a file readable up to its
last chunk (about the last second is lost); ``close()`` (on SIGINT/SIGTERM) finalises it. An
existing file is never replaced unless ``force`` (the file is created exclusively).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from sim_autopilot.errors import SimAutopilotError

TRUTH_TOPIC = "/truth/flightlog"
EVENTS_TOPIC = "/events"
FLUSH_PERIOD_NS = 1_000_000_000  # close a chunk at least every simulated second
# MAV_SEVERITY -> the event levels of windnav.Event
_LEVELS = {
    0: "error",
    1: "error",
    2: "error",
    3: "error",
    4: "warning",
    5: "info",
    6: "info",
    7: "debug",
}
TRUTH_COLUMNS = (
    "t",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "roll",
    "pitch",
    "yaw",
    "roll_cmd",
    "pitch_cmd",
    "yaw_rate_cmd",
    "thrust_cmd",
    "voltage",
    "ax",
    "ay",
    "az",
    "mass_added",
    "wind_x",
    "wind_y",
)
_SCHEMA = {
    "title": "windnav.TruthRow",
    "type": "object",
    "properties": {name: {"type": "number"} for name in TRUTH_COLUMNS}
    | {"mode": {"type": "string"}, "armed": {"type": "boolean"}},
}
_EVENT_SCHEMA = {
    "title": "windnav.Event",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "simulated time since boot [s]"},
        "level": {"type": "string", "enum": ["debug", "info", "warning", "error"]},
        "kind": {"type": "string"},
        "text": {"type": "string"},
        "severity": {"type": "integer", "description": "MAV_SEVERITY of the STATUSTEXT"},
    },
    "required": ["t", "level", "kind", "text"],
}


class RecordError(SimAutopilotError, OSError):
    """The truth recording cannot be written (it exists and no ``--force``, no such folder)."""


class _UnbufferedFile:
    """A write-only file without a user-space buffer: what the writer writes is in the OS."""

    def __init__(self, raw: io.FileIO) -> None:
        self._raw = raw

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        done = 0
        while done < len(view):
            done += self._raw.write(view[done:]) or 0
        return done

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self) -> None:
        self._raw.close()


class TruthRecorder:
    """Writes truth rows; ``open()`` creates the file (refusing to overwrite without force)."""

    def __init__(self, path: Path | str, force: bool = False) -> None:
        self.path = Path(path)
        self._force = force
        self._fh: _UnbufferedFile | None = None
        self._writer: Writer | None = None
        self._channel = 0
        self._events_channel = 0
        self._last_flush_ns = 0

    def open(self) -> None:
        try:
            raw = io.FileIO(self.path, "w" if self._force else "x")
        except FileExistsError:
            raise RecordError(f"{self.path}: exists; pass --force to overwrite") from None
        except OSError as exc:
            raise RecordError(f"{self.path}: cannot write: {exc.strerror}") from None
        self._fh = _UnbufferedFile(raw)
        writer = Writer(self._fh, chunk_size=64 * 1024, compression=CompressionType.NONE)
        writer.start(profile="", library="windnav sim_autopilot")
        schema = writer.register_schema(
            "windnav.TruthRow", "jsonschema", json.dumps(_SCHEMA).encode()
        )
        self._channel = writer.register_channel(TRUTH_TOPIC, "json", schema)
        event_schema = writer.register_schema(
            "windnav.Event", "jsonschema", json.dumps(_EVENT_SCHEMA).encode()
        )
        self._events_channel = writer.register_channel(EVENTS_TOPIC, "json", event_schema)
        self._writer = writer

    def row(self, t_ns: int, values: dict[str, Any]) -> None:
        """Record one row at simulated time ``t_ns``."""
        if self._writer is None:
            return
        data = json.dumps(values, separators=(",", ":")).encode()
        self._writer.add_message(self._channel, t_ns, data, t_ns)
        if t_ns - self._last_flush_ns >= FLUSH_PERIOD_NS:
            self._writer.flush()
            self._last_flush_ns = t_ns

    def event(self, t: float, severity: int, text: str) -> None:
        """Record one autopilot event (a STATUSTEXT) at simulated time ``t`` [s]."""
        if self._writer is None:
            return
        t_ns = round(t * 1e9)
        message = {
            "t": t,
            "level": _LEVELS.get(int(severity), "info"),
            "kind": "autopilot",
            "text": text,
            "severity": int(severity),
        }
        data = json.dumps(message, separators=(",", ":")).encode()
        self._writer.add_message(self._events_channel, t_ns, data, t_ns)

    def close(self) -> None:
        """Finish the file (idempotent)."""
        if self._writer is not None:
            self._writer.finish()
            self._writer = None
        if self._fh is not None:
            self._fh.close()
            self._fh = None
