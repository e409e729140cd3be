"""Telemetry: the flight-log table, MCAP recording and reading, live zenoh telemetry.

- :mod:`.flightlog`: :class:`FlightLog`, the table every analysis uses (DESIGN.md).
- :mod:`.schemas`: the JSON schemas and message builders (windnav and Foxglove types).
- :mod:`.mcap_recorder` / :mod:`.mcap_reader`: one MCAP file per flight, and back.
- :mod:`.zenoh_bus`: :class:`~.zenoh_bus.TelemetryBus` on ``windnav/<vehicle>/...`` (imported
  from its module, so that reading logs does not load zenoh).
- :mod:`.sink`: the :class:`TelemetrySink` protocol, :class:`MemorySink`,
  :class:`NullSink`, :class:`TeeSink`.

See docs/telemetry.md.
"""

from companion.telemetry.flightlog import (
    OPTIONAL_COLUMNS,
    REQUIRED_COLUMNS,
    FlightLog,
    FlightLogError,
)
from companion.telemetry.mcap_reader import (
    McapReadError,
    Recording,
    read_flight_log,
    read_recording,
)
from companion.telemetry.mcap_recorder import McapRecorder
from companion.telemetry.sink import MemorySink, NullSink, TeeSink, TelemetrySink

__all__ = [
    "OPTIONAL_COLUMNS",
    "REQUIRED_COLUMNS",
    "FlightLog",
    "FlightLogError",
    "McapReadError",
    "McapRecorder",
    "MemorySink",
    "NullSink",
    "Recording",
    "TeeSink",
    "TelemetrySink",
    "read_flight_log",
    "read_recording",
]
