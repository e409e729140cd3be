"""MAVSDK against the emulator in real-time mode: the emulator must pass for a PX4.

Uses ``mavsdk-grpc`` (import ``mavsdk_grpc``), the classic ``System()`` API with the
``mavsdk_server`` binary bundled in its wheel: the dev dependency pyproject.toml declares. The
test starts that binary itself, from the installed package, with ``-p 0`` (a free gRPC port,
read from its log) and ``udpout://`` to the emulator (MAVSDK 3+ address syntax), so no port is
fixed. Real clients keep wall-clock timeouts (DESIGN.md), hence real time, and every wait here
is bounded by a timeout.
"""

from __future__ import annotations

import asyncio
import math
import queue
import re
import subprocess
import threading
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator
from importlib.resources import as_file, files
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import pytest
from mavsdk_grpc import System
from mavsdk_grpc.offboard import Attitude
from mavsdk_grpc.telemetry import FlightMode

if TYPE_CHECKING:
    from conftest import EmulatorProcess

pytestmark = pytest.mark.slow

SERVER_READY_TIMEOUT_S = 20.0
STEP_TIMEOUT_S = 15.0  # wall seconds for any single wait of the flight
FLIGHT_TIMEOUT_S = 120.0
_GRPC_PORT = re.compile(r"Server set to listen on [0-9.]+:(\d+)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")

T = TypeVar("T")


def mavsdk_server_binary() -> Path:
    """The ``mavsdk_server`` bundled in the installed mavsdk-grpc wheel."""
    with as_file(files("mavsdk_grpc.bin") / "mavsdk_server") as path:
        assert path.is_file(), f"mavsdk_server missing from the mavsdk-grpc wheel: {path}"
        return path


class MavsdkServer:
    """``mavsdk_server -p 0 udpout://...``; its log is drained by a thread (kept in ``lines``)."""

    def __init__(self, emulator_port: int) -> None:
        self.proc = subprocess.Popen(
            [
                str(mavsdk_server_binary()),
                "-p",
                "0",
                "--sysid",
                "245",
                "--compid",
                "190",
                f"udpout://127.0.0.1:{emulator_port}",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self._ports: queue.Queue[int] = queue.Queue()
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            line = _ANSI.sub("", raw.rstrip())
            self.lines.append(line)
            match = _GRPC_PORT.search(line)
            if match:
                self._ports.put(int(match.group(1)))

    def grpc_port(self) -> int:
        """Wait for the gRPC server (it starts once the autopilot is discovered)."""
        try:
            return self._ports.get(timeout=SERVER_READY_TIMEOUT_S)
        except queue.Empty:
            raise AssertionError(
                f"mavsdk_server did not start its gRPC server within {SERVER_READY_TIMEOUT_S} s:"
                "\n" + "\n".join(self.lines)
            ) from None

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        self._reader.join(10)


@pytest.fixture
def mavsdk_server(realtime_emulator: EmulatorProcess) -> Iterator[MavsdkServer]:
    server = MavsdkServer(realtime_emulator.port)
    yield server
    server.stop()


async def first(
    stream: AsyncIterator[T],
    predicate: Callable[[T], bool],
    what: str,
    timeout_s: float = STEP_TIMEOUT_S,
) -> T:
    """The first item of a MAVSDK telemetry stream that satisfies ``predicate``."""

    async def scan() -> T:
        async for item in stream:
            if predicate(item):
                return item
        raise AssertionError(f"{what}: stream ended")

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except TimeoutError:
        raise AssertionError(f"{what}: not within {timeout_s} s") from None


async def bounded(call: Awaitable[T], what: str, timeout_s: float = STEP_TIMEOUT_S) -> T:
    try:
        return await asyncio.wait_for(call, timeout_s)
    except TimeoutError:
        raise AssertionError(f"{what}: no answer within {timeout_s} s") from None


async def hover_for(
    drone: System,
    seconds: float,
    roll_deg: float,
    yaw_deg: float,
    altitude_m: float,
) -> None:
    """Offboard attitude control for ``seconds`` (wall): the commanded roll, the heading held,
    and a PD loop on altitude in the thrust (the test knows no hover thrust)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + seconds

    async def fly() -> None:
        async for pv in drone.telemetry.position_velocity_ned():
            if loop.time() >= end:
                return
            up, v_up = -pv.position.down_m, -pv.velocity.down_m_s
            thrust = 0.53 + 0.08 * (altitude_m - up) - 0.08 * v_up
            tilt = math.cos(math.radians(roll_deg))
            await drone.offboard.set_attitude(
                Attitude(roll_deg, 0.0, yaw_deg, min(0.9, max(0.2, thrust / tilt)))
            )

    await bounded(fly(), "offboard flight", seconds + STEP_TIMEOUT_S)


async def fly_with_mavsdk(grpc_port: int) -> None:
    drone = System(mavsdk_server_address="127.0.0.1", port=grpc_port)
    await bounded(drone.connect(), "connect to mavsdk_server")
    await first(drone.core.connection_state(), lambda s: s.is_connected, "connected")

    # telemetry: home at PX4 SIH's default start point (SIH_LOC_LAT0/LON0/H0), on the
    # ground, facing east, battery full
    position = await first(drone.telemetry.position(), lambda p: True, "position")
    assert position.latitude_deg == pytest.approx(47.397742, abs=1e-4)
    assert position.longitude_deg == pytest.approx(8.545594, abs=1e-4)
    assert position.absolute_altitude_m == pytest.approx(489.4, abs=0.1)
    assert position.relative_altitude_m == pytest.approx(0.0, abs=0.05)
    attitude = await first(drone.telemetry.attitude_euler(), lambda a: True, "attitude")
    assert attitude.roll_deg == pytest.approx(0.0, abs=1.0)
    assert attitude.yaw_deg == pytest.approx(90.0, abs=2.0)  # ENU yaw 0 = east
    battery = await first(drone.telemetry.battery(), lambda b: True, "battery")
    assert 14.0 < battery.voltage_v < 17.0  # 4S
    assert battery.remaining_percent == pytest.approx(100.0, abs=2.0)
    health = await first(
        drone.telemetry.health(),
        lambda h: h.is_armable and h.is_local_position_ok and h.is_home_position_ok,
        "health: armable, local position, home",
    )
    assert health.is_global_position_ok
    version = await bounded(drone.info.get_version(), "info.get_version")
    assert version.flight_sw_major == 1
    await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, "Hold at boot")

    # arm, take off to 1.5 m (MIS_TAKEOFF_ALT over the param protocol)
    await bounded(drone.action.set_takeoff_altitude(1.5), "set_takeoff_altitude")
    assert await bounded(drone.action.get_takeoff_altitude(), "get_takeoff_altitude") == (
        pytest.approx(1.5)
    )
    await bounded(drone.action.arm(), "arm")
    await first(drone.telemetry.armed(), bool, "armed")
    await bounded(drone.action.takeoff(), "takeoff")
    await first(drone.telemetry.in_air(), bool, "in air")
    await first(
        drone.telemetry.position(), lambda p: p.relative_altitude_m > 1.4, "at takeoff altitude"
    )
    await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, "Hold after takeoff")

    # offboard attitude control: one setpoint before start, as MAVSDK's docs do it (PX4 v1.16
    # accepts OFFBOARD while the last setpoint is younger than COM_OF_LOSS_T)
    yaw_deg = (await first(drone.telemetry.attitude_euler(), lambda a: True, "yaw")).yaw_deg
    await bounded(drone.offboard.set_attitude(Attitude(0.0, 0.0, yaw_deg, 0.53)), "setpoint")
    await bounded(drone.offboard.start(), "offboard start")
    await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD, "Offboard")
    await hover_for(drone, 1.0, 0.0, yaw_deg, 1.5)
    start = await first(drone.telemetry.position_velocity_ned(), lambda p: True, "start")

    # roll right 8 deg, facing east: the vehicle moves to its right, south (north decreases)
    await hover_for(drone, 2.0, 8.0, yaw_deg, 1.5)
    attitude = await first(drone.telemetry.attitude_euler(), lambda a: True, "rolled")
    assert attitude.roll_deg == pytest.approx(8.0, abs=1.5)
    assert attitude.yaw_deg == pytest.approx(yaw_deg, abs=3.0)
    end = await first(drone.telemetry.position_velocity_ned(), lambda p: True, "end")
    north = end.position.north_m - start.position.north_m
    east = end.position.east_m - start.position.east_m
    assert north < -0.5, f"rolled right while facing east: north moved {north:.2f} m"
    assert abs(east) < 0.3 * abs(north), f"east moved {east:.2f} m"
    assert end.velocity.north_m_s < -0.3

    # stop offboard (MAVSDK switches to Hold), land, auto-disarm after touchdown
    await bounded(drone.offboard.stop(), "offboard stop")
    await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD, "Hold after stop")
    await bounded(drone.action.land(), "land")
    await first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.LAND, "Land")
    await first(drone.telemetry.in_air(), lambda air: not air, "on the ground", 20.0)
    await first(drone.telemetry.armed(), lambda armed: not armed, "auto-disarmed")


def test_mavsdk_flies_the_emulator(
    realtime_emulator: EmulatorProcess, mavsdk_server: MavsdkServer
) -> None:
    grpc_port = mavsdk_server.grpc_port()
    asyncio.run(bounded(fly_with_mavsdk(grpc_port), "the whole flight", FLIGHT_TIMEOUT_S))
    assert realtime_emulator.proc.poll() is None
    warnings = [ln for ln in mavsdk_server.lines if "|Warn ]" in ln or "|Error]" in ln]
    assert not warnings, "mavsdk_server complained:\n" + "\n".join(warnings)
