"""One flight session: the emulator (embedded or remote), the link, the sinks, the loop.

``Session`` is what every CLI mode opens: without ``connect`` it starts the bundled emulator in
lockstep on a free port and stops it at the end; with ``connect`` it talks to whatever
autopilot listens there on the wall clock (a real PX4, or the emulator in real time), or in
lockstep when the autopilot is the emulator started with ``--lockstep`` (it answers the
emulator-only parameter ``SIM_LOCKSTEP = 1``). Every
flight is recorded to one MCAP file, finalised on normal exit and on SIGINT.
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

from companion.config import VehicleParams
from companion.embedded import EmulatorProcess
from companion.flight.loop import FlightLoop
from companion.link.mavlink_link import MavlinkLink, load_signing_key
from companion.telemetry.mcap_recorder import McapRecorder
from companion.telemetry.sink import NullSink, TeeSink, TelemetrySink
from companion.telemetry.zenoh_bus import BusConfig, TelemetryBus

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class SessionOptions:
    """Where to fly and what to record."""

    vehicle: VehicleParams
    connect: str | None = None
    emulator: Path | None = None
    wind: Path | None = None
    seed: int = 0
    record: Path | None = None
    force: bool = False
    zenoh: bool = True
    zenoh_connect: tuple[str, ...] = ()
    vehicle_name: str = "sim"
    signing_key: Path | None = None
    target_system: int | None = None
    payload_kg: float = 0.0
    emulator_args: tuple[str, ...] = field(default_factory=tuple)
    metadata: tuple[tuple[str, str], ...] = ()


class Session:
    """Context manager: ``with Session(opts) as s: s.loop.step(...)``."""

    def __init__(self, options: SessionOptions) -> None:
        self.options = options
        self._stack = contextlib.ExitStack()
        self.emulator: EmulatorProcess | None = None
        self.link: MavlinkLink
        self.loop: FlightLoop
        self.recorder: McapRecorder | None = None
        self.sink: TelemetrySink

    def __enter__(self) -> Session:
        opts = self.options
        stack = self._stack
        try:
            # the key first: a bad key file is refused before anything starts
            key = load_signing_key(opts.signing_key) if opts.signing_key else None
            url = opts.connect
            if url is None:
                signing = ["--signing-key", str(opts.signing_key)] if opts.signing_key else []
                emu = EmulatorProcess(
                    seed=opts.seed,
                    wind=opts.wind,
                    payload_kg=opts.payload_kg,
                    extra_args=signing + list(opts.emulator_args),
                )
                if opts.emulator is not None:
                    emu.emulator = opts.emulator
                self.emulator = emu
                url = emu.start()
                stack.callback(emu.stop)
            self.link = MavlinkLink(
                url,
                opts.vehicle.thrust,
                lockstep=opts.connect is None,
                signing_key=key,
                target_system=opts.target_system,
            )
            self.link.open()
            stack.callback(self.link.close)
            sinks: list[TelemetrySink] = []
            if opts.record is not None:
                opts.record.parent.mkdir(parents=True, exist_ok=True)
                self.recorder = McapRecorder(
                    opts.record, force=opts.force, metadata=dict(opts.metadata)
                )
                stack.callback(self.recorder.close)
                sinks.append(self.recorder)
            if opts.zenoh:
                bus = TelemetryBus(
                    BusConfig(vehicle=opts.vehicle_name, connect=opts.zenoh_connect)
                ).open()
                stack.callback(bus.close)
                sinks.append(bus)
            self.sink = TeeSink(*sinks) if sinks else NullSink()  # nothing reads it
            self.link.connect()
            log.info(
                "autopilot: system %s, %s", self.link.target_system, self.link.autopilot_version
            )
            sim_lockstep = self.link.get_param("SIM_LOCKSTEP") if opts.connect else None
            if sim_lockstep is not None:  # the windnav emulator, started on its own
                # each flight starts as on a fresh bundled emulator: full battery, its payload
                self.link.set_param("SIM_BAT_SOC", 1.0)
                self.link.set_param("SIM_PAYLOAD_KG", opts.payload_kg)
            if sim_lockstep == 1.0:
                log.info("the autopilot is the windnav emulator in lockstep: stepping with it")
                self.link.lockstep = True
            self.loop = FlightLoop(self.link, self.sink)
        except BaseException:
            stack.close()
            raise
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stack.close()
