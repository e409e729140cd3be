"""The emulator on the wire, seen by a raw pymavlink client, in lockstep (deterministic).

The client answers the emulator's TIMESYNC barriers (``tc1 = 0``, ``ts1 = t`` in ns, one per
50 ms step) and ``step_until(predicate, max_steps)`` replaces every timing assumption: a test
counts simulated steps, never wall seconds. Wire conventions as PX4 (DESIGN.md): NED world,
FRD body, quaternions NED -> FRD, aerospace Z-Y-X Euler angles in ATTITUDE.
"""

from __future__ import annotations

import itertools
import math
import random
import select
import socket
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import pytest
from pymavlink.dialects.v20 import common as mavlink

if TYPE_CHECKING:
    from conftest import EmulatorFactory, EmulatorProcess

M = mavlink
HOST = "127.0.0.1"
STEP_S = 0.05  # the lockstep control period [s]
WALL_TIMEOUT_S = 10.0  # wall seconds to wait for the next barrier before failing
NAN = math.nan
GCS_SYSTEM, GCS_COMPONENT = 245, 190  # what MAVSDK uses

# PX4 custom_mode = (main << 16) | (sub << 24)
OFFBOARD = (6, 0)
HOLD = (4, 3)
LAND = (4, 6)
TAKEOFF = (4, 2)
POSCTL = (3, 0)

# SET_ATTITUDE_TARGET.type_mask: ignore the three body rates (attitude + thrust only)
IGNORE_BODY_RATES = 1 | 2 | 4


def q_from_euler_zyx(roll: float, pitch: float, yaw: float) -> list[float]:
    """Quaternion (w, x, y, z) rotating NED to FRD from aerospace angles, R = Rz Ry Rx.

    Written out here on purpose (not the emulator's frames module): roll > 0 is right side
    down, pitch > 0 nose up, yaw clockwise from north.
    """
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def main_sub(custom_mode: int) -> tuple[int, int]:
    """PX4 (main, sub) mode of a HEARTBEAT custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def is_type(kind: str) -> Callable[[mavlink.MAVLink_message], bool]:
    return lambda msg: msg.get_type() == kind


def statustext(msg: mavlink.MAVLink_message) -> str:
    text = msg.text
    return (text.decode(errors="replace") if isinstance(text, bytes) else str(text)).rstrip("\0")


def text_contains(*words: str) -> Callable[[mavlink.MAVLink_message], bool]:
    def predicate(msg: mavlink.MAVLink_message) -> bool:
        if msg.get_type() != "STATUSTEXT":
            return False
        text = statustext(msg).lower()
        return all(w.lower() in text for w in words)

    return predicate


def heartbeat_in(mode: tuple[int, int]) -> Callable[[mavlink.MAVLink_message], bool]:
    return lambda msg: msg.get_type() == "HEARTBEAT" and main_sub(msg.custom_mode) == mode


@dataclass(frozen=True)
class Received:
    """A message and the simulated time [s] of the last barrier answered before it arrived:
    the emulator produced it in ``(t, t + STEP_S]`` (acks to commands sent at a barrier
    answer at ``t`` itself)."""

    t: float
    msg: mavlink.MAVLink_message


class _SocketWriter:
    """Lets pymavlink's ``*_send`` helpers write datagrams to a connected UDP socket."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock

    def write(self, data: bytes) -> None:
        self.sock.send(data)


class WireClient:
    """A raw MAVLink client of a lockstep emulator.

    A step is *open* from the barrier (TIMESYNC request for time t) until the client answers
    it; while it is open simulated time stands still. ``step()`` waits for the next barrier,
    calls ``on_step(client)`` (what the client commands at t), then answers. ``request()``
    (and ``command()``) sends while a step is open and waits for the reply without answering,
    so the request is handled at a known simulated time whatever the wall-clock timing. A
    passive client (``answer=False``) only follows the barriers another client answers. Every
    message received is kept in ``log`` with its simulated time.
    """

    def __init__(
        self,
        port: int,
        system: int = GCS_SYSTEM,
        component: int = GCS_COMPONENT,
        answer: bool = True,
        target: int = 1,
    ) -> None:
        self.target = target  # the emulator's system id
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, 0))
        self.sock.connect((HOST, port))
        self.mav = mavlink.MAVLink(
            _SocketWriter(self.sock), srcSystem=system, srcComponent=component
        )
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.answer = answer
        self.log: list[Received] = []
        self.t = 0.0  # simulated time of the last barrier [s]
        self.on_step: Callable[[WireClient], None] | None = None
        self._open: int | None = None  # ts1 [ns] of the open step
        self._last_ts = -1
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def close(self) -> None:
        self.sock.close()

    # --- receiving ----------------------------------------------------------------------

    def _receive(self, timeout_s: float) -> None:
        ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        while ready:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                break
            for msg in self.parser.parse_buffer(data) or []:
                self._on_message(msg)
            ready, _, _ = select.select([self.sock], [], [], 0.0)

    def _on_message(self, msg: mavlink.MAVLink_message) -> None:
        if msg.get_type() == "BAD_DATA":
            return
        if msg.get_type() == "TIMESYNC" and msg.tc1 == 0 and msg.get_srcSystem() == self.target:
            if msg.ts1 > self._last_ts:  # re-sent requests repeat the same ts1
                self._open = self._last_ts = msg.ts1
                self.t = msg.ts1 * 1e-9
            return
        self.log.append(Received(self.t, msg))

    def _receive_until(
        self, done: Callable[[], bool], what: str, timeout_s: float = WALL_TIMEOUT_S
    ) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(
                    f"{what}: nothing within {timeout_s} s wall (t = {self.t:.3f} s)"
                )
            self._receive(remaining)

    def listen_until(
        self, predicate: Callable[[mavlink.MAVLink_message], bool], timeout_s: float
    ) -> Received:
        """Receive without answering any step until a message satisfies ``predicate``."""
        since = len(self.log)
        found: list[Received] = []

        def done() -> bool:
            found[:] = [r for r in self.log[since:] if predicate(r.msg)][:1]
            return bool(found)

        self._receive_until(done, "listen", timeout_s)
        return found[0]

    # --- stepping -----------------------------------------------------------------------

    def open_step(self) -> None:
        """Wait until a step is open (its barrier received, not yet answered)."""
        self._receive_until(lambda: self._open is not None, "lockstep barrier")

    def step(self) -> list[Received]:
        """Close the current (or next) step; returns the messages logged meanwhile."""
        start = len(self.log)
        self.open_step()
        ts, self._open = self._open, None
        assert ts is not None
        if self.answer:
            if self.on_step is not None:
                self.on_step(self)
            self.mav.timesync_send(ts + 1, ts)  # tc1 != 0: the answer for step ts
        return self.log[start:]

    def follow(self, until_t: float) -> None:
        """Passive client: take barriers until the one for ``until_t`` [s]."""
        while self.t < until_t - 1e-9 or self._open is not None:
            self.step()

    def steps(self, n: int) -> list[Received]:
        out: list[Received] = []
        for _ in range(n):
            out += self.step()
        return out

    def step_until(
        self,
        predicate: Callable[[mavlink.MAVLink_message], bool],
        max_steps: int,
        since: int | None = None,
    ) -> Received:
        """Step until a message satisfies ``predicate``; messages logged from index ``since``
        (default: now) count too. Fails after ``max_steps`` steps."""
        index = len(self.log) if since is None else since
        for _ in range(max_steps + 1):
            for item in self.log[index:]:
                if predicate(item.msg):
                    return item
            index = len(self.log)
            self.step()
        raise AssertionError(f"condition not met within {max_steps} steps (t = {self.t:.2f} s)")

    def messages(self, kind: str, since: int = 0) -> list[Received]:
        return [r for r in self.log[since:] if r.msg.get_type() == kind]

    def latest(self, kind: str) -> mavlink.MAVLink_message:
        found = self.messages(kind)
        assert found, f"no {kind} received"
        return found[-1].msg

    # --- sending ------------------------------------------------------------------------

    def request(
        self, send: Callable[[], None], reply: Callable[[mavlink.MAVLink_message], bool]
    ) -> Received:
        """In an open step: ``send()``, then wait (wall-bounded) for the first ``reply``.
        The step stays open; the emulator handles the request at ``self.t``."""
        self.open_step()
        since = len(self.log)
        send()
        found: list[Received] = []

        def done() -> bool:
            found[:] = [r for r in self.log[since:] if reply(r.msg)][:1]
            return bool(found)

        self._receive_until(done, "reply")
        return found[0]

    def command(self, command: int, *params: float) -> Received:
        """COMMAND_LONG to 1/1 (missing params NaN) in an open step; returns its COMMAND_ACK."""
        p = list(params) + [NAN] * (7 - len(params))
        return self.request(
            lambda: self.mav.command_long_send(self.target, 1, command, 0, *p),
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
        )

    def set_mode(self, mode: tuple[int, int]) -> Received:
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *mode)

    def param_set(self, name: str, value: float) -> Received:
        """PARAM_SET in an open step; returns the PARAM_VALUE echo."""
        return self.request(
            lambda: self.mav.param_set_send(
                self.target, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32
            ),
            lambda m: m.get_type() == "PARAM_VALUE" and _pname(m) == name,
        )

    def attitude_setpoint(self, roll: float, pitch: float, yaw: float, thrust: float) -> None:
        """SET_ATTITUDE_TARGET (attitude + thrust) from aerospace angles on NED/FRD."""
        self.mav.set_attitude_target_send(
            int(self.t * 1000),
            self.target,
            1,
            IGNORE_BODY_RATES,
            q_from_euler_zyx(roll, pitch, yaw),
            0.0,
            0.0,
            0.0,
            thrust,
        )


def _pname(msg: mavlink.MAVLink_message) -> str:
    raw = msg.param_id
    return (raw.decode() if isinstance(raw, bytes) else str(raw)).rstrip("\0")


@pytest.fixture
def client(lockstep_emulator: EmulatorProcess) -> Iterator[WireClient]:
    c = WireClient(lockstep_emulator.port)
    c.step()  # the first barrier: the emulator has heard us
    yield c
    c.close()


def arm_and_take_off(c: WireClient) -> None:
    """Arm, take off to MIS_TAKEOFF_ALT (2.5 m) and wait until Hold, settled."""
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF).msg.result == M.MAV_RESULT_ACCEPTED
    c.step_until(text_contains("takeoff complete"), max_steps=100)
    c.steps(40)  # 2 s of hold: the position loop settles


def hover_thrust(c: WireClient, since: int) -> float:
    """The autopilot's own hover thrust, from its ATTITUDE_TARGET stream."""
    values = [float(r.msg.thrust) for r in c.messages("ATTITUDE_TARGET", since)][-10:]
    assert values
    return sum(values) / len(values)


def enter_offboard_level(c: WireClient) -> tuple[float, float]:
    """From hover in Hold: stream level setpoints at the current heading, switch to OFFBOARD.
    Returns (yaw [rad, NED], hover thrust)."""
    since = max(0, len(c.log) - 200)
    thrust = hover_thrust(c, since)
    yaw = c.latest("ATTITUDE").yaw
    c.on_step = lambda cl: cl.attitude_setpoint(0.0, 0.0, yaw, thrust)
    c.steps(3)
    assert c.set_mode(OFFBOARD).msg.result == M.MAV_RESULT_ACCEPTED
    c.step_until(heartbeat_in(OFFBOARD), max_steps=25)
    return yaw, thrust


# --- identity: HEARTBEAT -----------------------------------------------------------------------


def test_heartbeat_identifies_a_px4_quadrotor(client: WireClient) -> None:
    got = client.step_until(is_type("HEARTBEAT"), max_steps=25).msg
    assert (got.get_srcSystem(), got.get_srcComponent()) == (1, 1)
    assert got.autopilot == M.MAV_AUTOPILOT_PX4 == 12
    assert got.type == M.MAV_TYPE_QUADROTOR == 2
    assert got.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not got.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert got.system_status == M.MAV_STATE_STANDBY
    assert main_sub(got.custom_mode) == HOLD  # PX4 boots into Hold (AUTO.LOITER)
    assert got.custom_mode == (4 << 16) | (3 << 24)
    assert got.mavlink_version == 3


def test_heartbeat_comes_at_1hz_of_simulated_time(client: WireClient) -> None:
    client.step_until(is_type("HEARTBEAT"), max_steps=25)
    since = len(client.log)
    client.steps(100)  # 5 s
    assert len(client.messages("HEARTBEAT", since)) == 5


# --- commands ------------------------------------------------------------------------------------


def test_command_ack_is_addressed_to_the_sender(client: WireClient) -> None:
    ack = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN, NAN, NAN, NAN, NAN, NAN)
    assert (ack.msg.get_srcSystem(), ack.msg.get_srcComponent()) == (1, 1)
    assert ack.msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM
    assert (ack.msg.target_system, ack.msg.target_component) == (GCS_SYSTEM, GCS_COMPONENT)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED


def test_arm_on_the_ground_is_accepted_and_shows_in_the_heartbeat(client: WireClient) -> None:
    ack = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    hb = client.step_until(
        lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        max_steps=25,
    ).msg
    assert hb.system_status == M.MAV_STATE_ACTIVE
    ack = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    client.step_until(
        lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        max_steps=25,
    )


def test_takeoff_while_disarmed_selects_takeoff_and_arming_climbs(client: WireClient) -> None:
    """PX4 v1.16 SIH ACKs NAV_TAKEOFF while disarmed with ACCEPTED (Takeoff mode); arming in
    Takeoff mode starts the climb to MIS_TAKEOFF_ALT."""
    ack = client.command(M.MAV_CMD_NAV_TAKEOFF)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    hb = client.step_until(heartbeat_in(TAKEOFF), max_steps=25).msg
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert -client.latest("LOCAL_POSITION_NED").z < 0.05
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == 0
    client.step_until(text_contains("takeoff complete"), max_steps=200)
    client.steps(40)
    assert -client.latest("LOCAL_POSITION_NED").z == pytest.approx(2.5, abs=0.1)


def home_amsl(c: WireClient) -> float:
    """HOME_POSITION.altitude [m AMSL], asked for with REQUEST_MESSAGE."""
    since = len(c.log)
    assert c.command(M.MAV_CMD_REQUEST_MESSAGE, 242).msg.result == M.MAV_RESULT_ACCEPTED
    home = c.step_until(is_type("HOME_POSITION"), max_steps=2, since=since).msg
    return float(home.altitude) / 1e3


@pytest.mark.parametrize(("param7_above_home", "height"), [(NAN, 2.5), (2.0, 2.0)])
def test_takeoff_climbs_to_the_requested_altitude_amsl(
    client: WireClient, param7_above_home: float, height: float
) -> None:
    """NAV_TAKEOFF param7 is AMSL (PX4): home altitude + 2 m climbs 2 m; NaN climbs
    MIS_TAKEOFF_ALT (PX4's default 2.5 m) above home."""
    hb_10hz = client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 1e5)
    assert hb_10hz.msg.result == M.MAV_RESULT_ACCEPTED  # to see the short Takeoff mode
    arm = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert arm.msg.result == M.MAV_RESULT_ACCEPTED
    home = home_amsl(client)
    ack = client.command(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, home + param7_above_home)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    client.step_until(heartbeat_in(TAKEOFF), max_steps=3)
    client.step_until(text_contains("takeoff complete"), max_steps=200)
    client.step_until(heartbeat_in(HOLD), max_steps=25)
    client.steps(40)
    assert -client.latest("LOCAL_POSITION_NED").z == pytest.approx(height, abs=0.1)
    gpi = client.latest("GLOBAL_POSITION_INT")
    assert gpi.relative_alt == pytest.approx(height * 1000, abs=100)
    assert gpi.alt / 1e3 == pytest.approx(home + height, abs=0.1)
    assert client.latest("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR


def test_home_global_position_and_origin_agree_on_the_amsl_altitude(client: WireClient) -> None:
    """PX4 SIH's default home (SIH_LOC_H0 489.4 m AMSL) in HOME_POSITION, GLOBAL_POSITION_INT
    and GPS_GLOBAL_ORIGIN alike (no altitude drift in the test emulator file)."""
    home = home_amsl(client)
    assert home == pytest.approx(489.4, abs=0.01)
    since = len(client.log)
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, 49).msg.result == M.MAV_RESULT_ACCEPTED
    origin = client.step_until(is_type("GPS_GLOBAL_ORIGIN"), max_steps=2, since=since).msg
    assert origin.altitude / 1e3 == pytest.approx(489.4, abs=0.001)
    gpi = client.step_until(is_type("GLOBAL_POSITION_INT"), max_steps=2).msg
    assert gpi.alt / 1e3 == pytest.approx(home, abs=0.02)
    assert gpi.relative_alt == pytest.approx(0, abs=20)


def test_takeoff_below_the_vehicle_is_already_higher_and_does_not_climb(
    client: WireClient,
) -> None:
    """Param 7 = 1 m (a height above home, sent as if it were AMSL): PX4 accepts, says
    "Already higher than takeoff altitude", sits in Takeoff on the ground and disarms after
    COM_DISARM_PRFLT (10 s) with the mode kept (measured on PX4 v1.16 SIH)."""
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == M.MAV_RESULT_ACCEPTED
    since = len(client.log)
    ack = client.command(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 1.0)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    client.step_until(text_contains("already higher than takeoff"), max_steps=2, since=since)
    client.step_until(heartbeat_in(TAKEOFF), max_steps=25)
    disarmed = client.step_until(
        lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        max_steps=240,
    )
    assert main_sub(disarmed.msg.custom_mode) == TAKEOFF
    zs = [-r.msg.z for r in client.messages("LOCAL_POSITION_NED", since)]
    assert max(zs) < 0.05


def test_takeoff_nan_in_the_air_climbs_mis_takeoff_alt_above_the_vehicle(
    client: WireClient,
) -> None:
    """In the air, NaN climbs MIS_TAKEOFF_ALT above where the vehicle is (PX4 SIH: from 1.8 m
    to 4.2 m); a lower AMSL target is "already higher": no climb, Hold stays."""
    arm_and_take_off(client)
    z0 = -client.latest("LOCAL_POSITION_NED").z
    assert client.command(M.MAV_CMD_NAV_TAKEOFF).msg.result == M.MAV_RESULT_ACCEPTED
    client.step_until(text_contains("takeoff complete"), max_steps=200)
    client.steps(40)
    z1 = -client.latest("LOCAL_POSITION_NED").z
    assert z1 - z0 == pytest.approx(2.5, abs=0.15)
    since = len(client.log)
    low = home_amsl(client) + 1.0
    assert client.command(M.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, low).msg.result == 0
    client.step_until(text_contains("already higher"), max_steps=2, since=since)
    hb = client.step_until(is_type("HEARTBEAT"), max_steps=25).msg
    assert main_sub(hb.custom_mode) == HOLD
    assert -client.latest("LOCAL_POSITION_NED").z == pytest.approx(z1, abs=0.1)


def test_command_ack_comes_before_the_heartbeat_that_shows_the_change(
    client: WireClient,
) -> None:
    """PX4: the ACK at once, the change in the next regular 1 Hz heartbeat, no extra one."""
    first = client.step_until(is_type("HEARTBEAT"), max_steps=25)
    client.steps(5)
    ack = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    since = len(client.log)
    armed = client.step_until(
        lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        max_steps=25,
        since=since,
    )
    assert armed.t > ack.t
    beats = [r.t for r in client.messages("HEARTBEAT") if r.t >= first.t]
    gaps = [b - a for a, b in itertools.pairwise(beats)]
    assert all(g == pytest.approx(1.0, abs=1e-6) for g in gaps), gaps


def test_heartbeat_base_mode_flags_are_px4s(client: WireClient) -> None:
    """Measured on PX4 v1.16 SITL: Hold disarmed 29, Hold armed 157."""
    assert client.step_until(is_type("HEARTBEAT"), max_steps=25).msg.base_mode == 29
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == M.MAV_RESULT_ACCEPTED
    armed = client.step_until(
        lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        max_steps=25,
    )
    assert armed.msg.base_mode == 157


def test_system_id_option_answers_from_that_system(emulator_factory: EmulatorFactory) -> None:
    """``--system-id 5`` poses as PX4 instance 4: heartbeat, acks and commands to system 5."""
    emu = emulator_factory(lockstep=True, extra=("--system-id", "5"))
    c = WireClient(emu.port, target=5)
    try:
        c.step()
        hb = c.step_until(is_type("HEARTBEAT"), max_steps=25).msg
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (5, 1)
        ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.msg.get_srcSystem() == 5
        assert ack.msg.result == M.MAV_RESULT_ACCEPTED
        since = len(c.log)
        c.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, *[NAN] * 6)
        c.steps(3)
        assert not c.messages("COMMAND_ACK", since)  # system 1 is not us
    finally:
        c.close()


def test_disarm_in_the_air_is_refused(client: WireClient) -> None:
    arm_and_take_off(client)
    since = len(client.log)
    ack = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.msg.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    client.step_until(text_contains("disarming denied"), max_steps=2, since=since)
    assert client.latest("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_arm_in_offboard_without_a_setpoint_stream_is_refused(client: WireClient) -> None:
    client.on_step = lambda c: c.attitude_setpoint(0.0, 0.0, math.pi / 2, 0.0)
    client.steps(3)
    assert client.set_mode(OFFBOARD).msg.result == M.MAV_RESULT_ACCEPTED  # disarmed: allowed
    client.on_step = None
    client.steps(22)  # the stream is stale after COM_OF_LOSS_T (1 s)
    since = len(client.log)
    ack = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.msg.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    client.step_until(text_contains("arming denied"), max_steps=2, since=since)


def test_unknown_command_is_unsupported(client: WireClient) -> None:
    ack = client.command(M.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert ack.msg.result == M.MAV_RESULT_UNSUPPORTED


def test_command_int_is_answered_like_command_long(client: WireClient) -> None:
    ack = client.request(
        lambda: client.mav.command_int_send(
            1,
            1,
            M.MAV_FRAME_GLOBAL,
            M.MAV_CMD_COMPONENT_ARM_DISARM,
            0,
            0,
            1,
            NAN,
            NAN,
            NAN,
            0,
            0,
            NAN,
        ),
        is_type("COMMAND_ACK"),
    ).msg
    assert (ack.command, ack.result) == (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED)


@pytest.mark.parametrize(
    ("command", "params"),
    [
        (M.MAV_CMD_DO_SET_MODE, (1, 1e38, -1e38)),
        (M.MAV_CMD_DO_SET_MODE, (math.inf, NAN, NAN)),
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_ATTITUDE, math.inf)),
        (M.MAV_CMD_SET_MESSAGE_INTERVAL, (-math.inf, 1e5)),
        (M.MAV_CMD_REQUEST_MESSAGE, (NAN,)),
        (M.MAV_CMD_REQUEST_MESSAGE, (1e30,)),
        (M.MAV_CMD_NAV_TAKEOFF, (*[NAN] * 6, -math.inf)),
        (M.MAV_CMD_COMPONENT_ARM_DISARM, (NAN, NAN)),
        (65535, ()),
    ],
)
def test_nonsense_values_in_valid_commands_are_answered(
    client: WireClient, command: int, params: tuple[float, ...]
) -> None:
    ack = client.command(command, *params)
    assert ack.msg.result in M.enums["MAV_RESULT"]  # a MAV_RESULT, whichever
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, 148).msg.result == M.MAV_RESULT_ACCEPTED


def test_nonsense_setpoints_and_params_do_not_kill_the_emulator(client: WireClient) -> None:
    for q, thrust in (([NAN] * 4, 0.5), ([1.0, 0, 0, 0], NAN), ([1.0, 0, 0, 0], 5.0)):
        client.mav.set_attitude_target_send(0, 1, 1, 0, q, NAN, NAN, math.inf, thrust)
    client.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
    client.mav.param_set_send(1, 1, b"\xff\xfe" * 8, 1.0, M.MAV_PARAM_TYPE_REAL32)
    client.mav.param_request_read_send(1, 1, b"", 9999)
    client.mav.timesync_send(5, -1)
    client.steps(3)
    assert client.command(M.MAV_CMD_REQUEST_MESSAGE, 148).msg.result == M.MAV_RESULT_ACCEPTED


def test_commands_to_another_system_are_ignored(client: WireClient) -> None:
    since = len(client.log)
    client.mav.command_long_send(42, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[NAN] * 6)
    hb = client.step_until(is_type("HEARTBEAT"), max_steps=25, since=since).msg
    assert not client.messages("COMMAND_ACK", since)
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


# --- offboard and its failsafe -------------------------------------------------------------------


def test_offboard_while_disarmed_is_accepted_without_setpoints(client: WireClient) -> None:
    """PX4 v1.16: disarmed, the mode switch is accepted; arming is what needs the stream."""
    ack = client.set_mode(OFFBOARD)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    client.step_until(heartbeat_in(OFFBOARD), max_steps=25)


def test_offboard_while_armed_is_refused_without_a_setpoint(client: WireClient) -> None:
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == M.MAV_RESULT_ACCEPTED
    since = len(client.log)
    ack = client.set_mode(OFFBOARD)
    assert ack.msg.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    client.step_until(text_contains("offboard"), max_steps=2, since=since)
    client.step_until(is_type("HEARTBEAT"), max_steps=25)
    assert main_sub(client.latest("HEARTBEAT").custom_mode) == HOLD


def test_offboard_while_armed_is_accepted_after_one_setpoint(client: WireClient) -> None:
    """PX4 v1.16 (offboardCheck.cpp): available while the last setpoint is younger than
    COM_OF_LOSS_T; one setpoint is enough (what MAVSDK's offboard.start() relies on)."""
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == M.MAV_RESULT_ACCEPTED
    client.on_step = lambda c: c.attitude_setpoint(0.0, 0.0, math.pi / 2, 0.0)
    client.steps(1)
    client.on_step = None
    ack = client.set_mode(OFFBOARD)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize(("age_steps", "result"), [(18, 0), (22, 1)])
def test_offboard_needs_a_setpoint_younger_than_com_of_loss_t(
    client: WireClient, age_steps: int, result: int
) -> None:
    """A setpoint 0.9 s old is enough, 1.1 s old is not (PX4 SIH: 0.8 s yes, 1.2 s no)."""
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == M.MAV_RESULT_ACCEPTED
    client.on_step = lambda c: c.attitude_setpoint(0.0, 0.0, math.pi / 2, 0.0)
    client.steps(1)
    client.on_step = None
    client.steps(age_steps)
    assert client.set_mode(OFFBOARD).msg.result == result


def descend_and_disarm(c: WireClient, settle_steps: int) -> mavlink.MAVLink_message:
    """After ``settle_steps``, the descent is at MPC_LAND_SPEED (0.7 m/s, NED down; PX4 SIH
    descended at 0.69-0.88 m/s in Land); returns the first disarmed heartbeat."""
    c.steps(settle_steps)
    vz = [r.msg.vz for r in c.messages("LOCAL_POSITION_NED")[-15:]]
    assert sum(vz) / len(vz) == pytest.approx(0.7, abs=0.12)
    return c.step_until(
        lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        max_steps=300,
    ).msg


def test_offboard_loss_falls_back_to_position_descends_and_disarms(client: WireClient) -> None:
    """Default COM_OBL_RC_ACT (0) without RC, as PX4 v1.16 SIH does it: Position mode after
    COM_OF_LOSS_T, a descent at MPC_LAND_SPEED where it is, landing, auto-disarm; then the
    heartbeat shows the user's mode (OFFBOARD) again."""
    arm_and_take_off(client)
    enter_offboard_level(client)
    client.steps(10)  # the last of these sends the last setpoint, at client.t
    t_sp = client.t
    client.on_step = None
    since = len(client.log)

    lost = client.step_until(text_contains("failsafe", "offboard"), max_steps=30, since=since)
    # produced in (lost.t, lost.t + STEP]: after COM_OF_LOSS_T = 1 s, within one more step
    assert t_sp + 1.0 - STEP_S - 1e-9 <= lost.t <= t_sp + 1.0 + 1e-9
    hb = client.step_until(is_type("HEARTBEAT"), max_steps=25).msg
    assert main_sub(hb.custom_mode) == POSCTL
    assert hb.base_mode == 209  # PX4's Position mode, armed
    disarmed = descend_and_disarm(client, 30)
    assert main_sub(disarmed.custom_mode) == OFFBOARD
    texts = [statustext(r.msg).lower() for r in client.messages("STATUSTEXT", since)]
    assert any("landing detected" in t for t in texts)
    assert client.latest("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert client.latest("LOCAL_POSITION_NED").z == pytest.approx(0.0, abs=0.05)


def test_setpoints_that_come_back_return_to_offboard(client: WireClient) -> None:
    """PX4 v1.16 SIH: the Position fallback clears when setpoints resume (measured 2.6 s
    after the last one, back in OFFBOARD at the next heartbeat)."""
    arm_and_take_off(client)
    enter_offboard_level(client)
    on_step = client.on_step
    client.on_step = None
    client.step_until(text_contains("failsafe", "offboard"), max_steps=30)
    client.step_until(heartbeat_in(POSCTL), max_steps=25)
    client.on_step = on_step
    client.step_until(heartbeat_in(OFFBOARD), max_steps=25)


def test_land_descends_at_mpc_land_speed(client: WireClient) -> None:
    arm_and_take_off(client)
    assert client.command(M.MAV_CMD_NAV_LAND).msg.result == M.MAV_RESULT_ACCEPTED
    disarmed = descend_and_disarm(client, 50)
    assert main_sub(disarmed.custom_mode) == HOLD  # PX4: Hold after a landing disarm


def test_a_silent_lockstep_client_still_meets_the_offboard_failsafe(
    emulator_factory: EmulatorFactory,
) -> None:
    emu = emulator_factory(lockstep=True, lockstep_timeout_s=0.3)
    c = WireClient(emu.port)
    try:
        c.step()
        arm_and_take_off(c)
        enter_offboard_level(c)
        c.steps(5)
        t_dead = c.t
        # the companion dies: no answers, no setpoints; after 0.3 s wall the emulator paces
        # in real time, so COM_OF_LOSS_T still runs out (bounded in wall time, generously)
        c.listen_until(text_contains("failsafe", "offboard"), timeout_s=WALL_TIMEOUT_S)
        assert c.t >= t_dead + 1.0 - STEP_S, "simulated time went on without answers"
        c.listen_until(heartbeat_in(POSCTL), timeout_s=WALL_TIMEOUT_S)
    finally:
        c.close()


def test_setpoint_with_a_bad_quaternion_does_not_keep_offboard_alive(client: WireClient) -> None:
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == M.MAV_RESULT_ACCEPTED
    client.on_step = lambda c: c.attitude_setpoint(0.0, 0.0, math.pi / 2, 0.0)
    client.steps(3)
    client.on_step = lambda c: c.mav.set_attitude_target_send(
        0, 1, 1, IGNORE_BODY_RATES, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.5
    )
    client.steps(22)  # > COM_OF_LOSS_T of invalid setpoints only: no offboard
    ack = client.set_mode(OFFBOARD)
    assert ack.msg.result == M.MAV_RESULT_TEMPORARILY_REJECTED


# --- attitude setpoints move the vehicle the right way ------------------------------------------

TILT = 0.15  # [rad]


@pytest.mark.parametrize(
    ("roll", "pitch", "expect_dx", "expect_dy", "case"),
    [
        (TILT, 0.0, -1, 0, "roll right (facing east): south, NED x decreases"),
        (-TILT, 0.0, +1, 0, "roll left (facing east): north"),
        (0.0, -TILT, 0, +1, "nose down (project pitch > 0): forward = east, NED y increases"),
        (0.0, TILT, 0, -1, "nose up: backward = west"),
    ],
)
def test_attitude_setpoint_moves_the_vehicle(
    client: WireClient, roll: float, pitch: float, expect_dx: int, expect_dy: int, case: str
) -> None:
    arm_and_take_off(client)
    yaw, thrust = enter_offboard_level(client)
    assert yaw == pytest.approx(math.pi / 2, abs=0.05), "ENU yaw 0 = facing east = NED 90 deg"
    start = client.latest("LOCAL_POSITION_NED")

    client.on_step = lambda c: c.attitude_setpoint(
        roll, pitch, yaw, thrust / (math.cos(roll) * math.cos(pitch))
    )
    client.steps(20)  # 1 s
    att = client.latest("ATTITUDE")
    assert att.roll == pytest.approx(roll, abs=0.03)
    assert att.pitch == pytest.approx(pitch, abs=0.03)
    end = client.latest("LOCAL_POSITION_NED")
    dx, dy = end.x - start.x, end.y - start.y
    for moved, expect, axis in ((dx, expect_dx, "x"), (dy, expect_dy, "y")):
        if expect:
            assert moved * expect > 0.25, f"{case}: d{axis} = {moved:.3f} m"
        else:
            assert abs(moved) < 0.1, f"{case}: d{axis} = {moved:.3f} m"
    target = client.latest("ATTITUDE_TARGET")
    q = q_from_euler_zyx(roll, pitch, yaw)
    dot = abs(sum(a * b for a, b in zip(target.q, q, strict=True)))
    assert dot == pytest.approx(1.0, abs=1e-3), "ATTITUDE_TARGET echoes the setpoint"


def test_attitude_quaternion_matches_attitude_euler(client: WireClient) -> None:
    arm_and_take_off(client)
    yaw, thrust = enter_offboard_level(client)
    client.on_step = lambda c: c.attitude_setpoint(0.1, -0.05, yaw, thrust)
    client.steps(20)
    att, quat = client.latest("ATTITUDE"), client.latest("ATTITUDE_QUATERNION")
    assert att.time_boot_ms == quat.time_boot_ms
    q = q_from_euler_zyx(att.roll, att.pitch, att.yaw)
    got = (quat.q1, quat.q2, quat.q3, quat.q4)
    assert abs(sum(a * b for a, b in zip(got, q, strict=True))) == pytest.approx(1.0, abs=1e-5)


YAW_RATE_ONLY_IGNORED_RATES = 1 | 2  # roll and pitch rates ignored, body_yaw_rate used


@pytest.mark.parametrize(
    ("offset", "rate", "case"),
    [
        (0.5, 0.0, "a quaternion heading 0.5 rad away, no yaw rate: the vehicle turns to it"),
        (0.0, 0.3, "the quaternion turning at 0.3 rad/s with the feed-forward: it follows"),
    ],
)
def test_offboard_attitude_tracks_the_quaternion_heading(
    client: WireClient, offset: float, rate: float, case: str
) -> None:
    """PX4's attitude controller tracks SET_ATTITUDE_TARGET's yaw (MC_YAW_P) and adds
    ``body_yaw_rate`` as a feed-forward; on PX4 SIH a setpoint that re-sent the measured yaw
    let the heading wander by 40 deg in an MPCC lap (README)."""
    arm_and_take_off(client)
    yaw0, thrust = enter_offboard_level(client)
    t0 = client.t

    def send(c: WireClient) -> None:
        heading = yaw0 + offset + rate * (c.t - t0)  # NED yaw
        c.mav.set_attitude_target_send(
            int(c.t * 1000),
            c.target,
            1,
            YAW_RATE_ONLY_IGNORED_RATES,
            q_from_euler_zyx(0.0, 0.0, heading),
            0.0,
            0.0,
            rate,
            thrust,
        )

    client.on_step = send
    client.steps(40)  # 2 s: MC_YAW_P 2.8 1/s settles 0.5 rad to within 0.2 %
    want = yaw0 + offset + rate * (client.t - t0)
    got = client.latest("ATTITUDE").yaw
    error = math.atan2(math.sin(got - want), math.cos(got - want))
    assert abs(error) < 0.03, f"{case}: heading error {error:.3f} rad"


# --- REQUEST_MESSAGE, SET_MESSAGE_INTERVAL -------------------------------------------------------


def test_request_message_autopilot_version(client: WireClient) -> None:
    since = len(client.log)
    ack = client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    version = client.step_until(is_type("AUTOPILOT_VERSION"), max_steps=2, since=since).msg
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert version.flight_sw_version >> 24 == 1


def test_request_message_home_position(client: WireClient) -> None:
    since = len(client.log)
    ack = client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    home = client.step_until(is_type("HOME_POSITION"), max_steps=2, since=since).msg
    assert home.latitude != 0 and home.longitude != 0
    # home is the estimate at boot (noise 2 mm in the test file), in the local frame
    assert (home.x, home.y, home.z) == pytest.approx((0.0, 0.0, 0.0), abs=0.02)


def test_request_message_gps_global_origin(client: WireClient) -> None:
    since = len(client.log)
    ack = client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    origin = client.step_until(is_type("GPS_GLOBAL_ORIGIN"), max_steps=2, since=since).msg
    home = client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert home.msg.result == M.MAV_RESULT_ACCEPTED
    assert origin.latitude == pytest.approx(client.latest("HOME_POSITION").latitude, abs=2)


def test_request_message_unknown_id_is_not_accepted(client: WireClient) -> None:
    ack = client.command(M.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert ack.msg.result != M.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize(
    ("interval_us", "expected_in_2s"),
    [(100_000, 20), (25_000, 80), (-1, 0), (0, 40)],  # 0: back to the default 20 Hz
)
def test_set_message_interval_changes_the_stream_rate(
    client: WireClient, interval_us: float, expected_in_2s: int
) -> None:
    since = len(client.log)
    client.steps(40)
    assert len(client.messages("ATTITUDE", since)) == 40  # default 20 Hz
    ack = client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, interval_us)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED  # applied at client.t, the open step
    since = len(client.log)
    client.steps(41)  # close it, then 40 more: what was produced in (t, t + 2 s]
    assert len(client.messages("ATTITUDE", since)) == expected_in_2s


def test_set_message_interval_for_an_unknown_message_is_refused(client: WireClient) -> None:
    ack = client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100_000)
    assert ack.msg.result != M.MAV_RESULT_ACCEPTED


def test_default_stream_rates(client: WireClient) -> None:
    since = len(client.log)
    client.steps(40)  # 2 s
    counts = {
        k: len(client.messages(k, since))
        for k in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "SYS_STATUS", "ATTITUDE_TARGET")
    }
    assert counts["ATTITUDE_QUATERNION"] == 100  # 50 Hz
    assert 59 <= counts["LOCAL_POSITION_NED"] <= 62  # ~30 Hz (whole physics steps)
    assert counts["SYS_STATUS"] == 10  # 5 Hz
    assert counts["ATTITUDE_TARGET"] == 20  # 10 Hz


# --- parameters ----------------------------------------------------------------------------------


def test_param_request_list_sends_every_parameter(client: WireClient) -> None:
    client.open_step()
    since = len(client.log)
    client.mav.param_request_list_send(1, 1)
    client.steps(7)  # paced: 3 values per physics step
    values = [r for r in client.messages("PARAM_VALUE", since) if _pname(r.msg) != "_HASH_CHECK"]
    assert values
    count = values[0].msg.param_count
    assert sorted(r.msg.param_index for r in values) == list(range(count))
    names = {_pname(r.msg) for r in values}
    assert {"SIM_PAYLOAD_KG", "COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "SYS_AUTOSTART"} <= names
    assert len([n for n in names if not n.startswith("SIM_")]) >= 100
    by_name = {_pname(r.msg): r.msg for r in values}
    assert by_name["COM_OF_LOSS_T"].param_value == pytest.approx(1.0)
    assert by_name["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
    assert by_name["SIM_PAYLOAD_KG"].param_type == M.MAV_PARAM_TYPE_REAL32
    # INT32 as PX4 sends it: the int's bytes in the float field
    obl = by_name["COM_OBL_RC_ACT"]
    assert obl.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", obl.param_value))[0] == 0
    autostart = struct.unpack("<i", struct.pack("<f", by_name["SYS_AUTOSTART"].param_value))[0]
    assert autostart == 10040  # PX4 SITL's SIH quadrotor airframe
    (hash_check,) = [
        r.msg for r in client.messages("PARAM_VALUE", since) if _pname(r.msg) == "_HASH_CHECK"
    ]
    assert (hash_check.param_index, hash_check.param_type) == (65535, M.MAV_PARAM_TYPE_UINT32)


def test_int32_param_set_bytewise_changes_the_behaviour(client: WireClient) -> None:
    """COM_OBL_RC_ACT = 4 (Land), sent byte-wise as QGC does for PX4: offboard loss lands."""
    raw = struct.unpack("<f", struct.pack("<i", 4))[0]
    echo = client.request(
        lambda: client.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", raw, M.MAV_PARAM_TYPE_INT32),
        lambda m: m.get_type() == "PARAM_VALUE" and _pname(m) == "COM_OBL_RC_ACT",
    ).msg
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 4
    arm_and_take_off(client)
    enter_offboard_level(client)
    client.on_step = None
    client.step_until(text_contains("failsafe", "offboard"), max_steps=30)
    client.step_until(heartbeat_in(LAND), max_steps=25)


def test_sih_mass_sets_the_vehicle_mass(client: WireClient) -> None:
    """SIH_MASS (PX4 SIH's vehicle mass [kg]) is the emulator's body plus payload."""
    mass = client.param_set("SIM_PAYLOAD_KG", 0.0).msg
    assert mass.param_value == pytest.approx(0.0)
    echo = client.param_set("SIH_MASS", 1.9).msg
    assert echo.param_value == pytest.approx(1.9, abs=1e-6)
    read = client.request(
        lambda: client.mav.param_request_read_send(1, 1, b"SIM_PAYLOAD_KG", -1),
        lambda m: m.get_type() == "PARAM_VALUE" and _pname(m) == "SIM_PAYLOAD_KG",
    ).msg
    assert read.param_value == pytest.approx(0.4, abs=1e-6)  # body 1.5 kg in the test file


def passive_second_client(client: WireClient, port: int) -> WireClient:
    """A second, passive client (system 246) the emulator has heard from."""
    other = WireClient(port, system=246, component=191, answer=False)
    client.step()  # the emulator hears the second client while waiting for this answer
    other.follow(client.t)
    return other


def test_a_param_change_is_sent_to_every_client(
    lockstep_emulator: EmulatorProcess, client: WireClient
) -> None:
    other = passive_second_client(client, lockstep_emulator.port)
    try:
        client.param_set("MIS_TAKEOFF_ALT", 3.0)
        client.steps(2)  # the barrier after the next one comes after the echo
        other.follow(client.t)
        got = [r.msg for r in other.messages("PARAM_VALUE") if _pname(r.msg) == "MIS_TAKEOFF_ALT"]
        assert got and got[-1].param_value == pytest.approx(3.0)
    finally:
        other.close()


def test_param_set_payload_echoes_and_rejects_out_of_range(client: WireClient) -> None:
    echo = client.param_set("SIM_PAYLOAD_KG", 0.3).msg
    assert echo.param_value == pytest.approx(0.3, abs=1e-6)

    since = len(client.log)
    echo = client.param_set("SIM_PAYLOAD_KG", 100.0).msg
    assert echo.param_value == pytest.approx(0.3, abs=1e-6), "the old value is echoed"
    client.step_until(text_contains("SIM_PAYLOAD_KG", "rejected"), max_steps=2, since=since)

    read = client.request(
        lambda: client.mav.param_request_read_send(1, 1, b"SIM_PAYLOAD_KG", -1),
        lambda m: m.get_type() == "PARAM_VALUE",
    )
    assert _pname(read.msg) == "SIM_PAYLOAD_KG"
    assert read.msg.param_value == pytest.approx(0.3, abs=1e-6)


def test_battery_swap_on_the_ground_only(client: WireClient) -> None:
    assert client.param_set("SIM_BAT_SOC", 0.4).msg.param_value == pytest.approx(0.4, abs=1e-3)
    arm_and_take_off(client)
    since = len(client.log)
    assert client.param_set("SIM_BAT_SOC", 1.0).msg.param_value < 0.45  # refused in the air
    client.step_until(text_contains("SIM_BAT_SOC", "rejected"), max_steps=2, since=since)


def test_param_set_nan_is_rejected(client: WireClient) -> None:
    assert client.param_set("COM_OF_LOSS_T", NAN).msg.param_value == pytest.approx(1.0)


def test_payload_set_in_flight_is_absorbed_by_the_hold_controller(client: WireClient) -> None:
    arm_and_take_off(client)
    before = hover_thrust(client, max(0, len(client.log) - 100))
    assert client.param_set("SIM_PAYLOAD_KG", 0.5).msg.param_value == pytest.approx(0.5)
    client.steps(200)  # 10 s: the integrator takes the new weight
    after = hover_thrust(client, len(client.log) - 100)
    assert after > before + 0.05  # a third more weight needs clearly more thrust
    assert -client.latest("LOCAL_POSITION_NED").z == pytest.approx(2.5, abs=0.1)  # MIS_TAKEOFF_ALT


# --- determinism, several clients, garbage -------------------------------------------------------


def _fly_and_record(emu: EmulatorProcess, n_steps: int) -> list[tuple[float, ...]]:
    c = WireClient(emu.port)
    try:
        c.step()
        c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.command(M.MAV_CMD_NAV_TAKEOFF)
        c.steps(n_steps)
        return [
            (r.msg.time_boot_ms, r.msg.x, r.msg.y, r.msg.z, r.msg.vx, r.msg.vy, r.msg.vz)
            for r in c.messages("LOCAL_POSITION_NED")
        ]
    finally:
        c.close()


def test_same_seed_gives_identical_telemetry(emulator_factory: EmulatorFactory) -> None:
    runs = [_fly_and_record(emulator_factory(lockstep=True, seed=11), 80) for _ in range(2)]
    other = _fly_and_record(emulator_factory(lockstep=True, seed=12), 80)
    n = min(len(r) for r in (*runs, other))
    assert n > 100
    assert runs[0][:n] == runs[1][:n]
    assert runs[0][:n] != other[:n], "the seed drives the sensor noise"
    assert -runs[0][n - 1][3] > 0.5, "the recorded run includes the climb"


def test_a_second_client_receives_the_streams(
    client: WireClient, lockstep_emulator: EmulatorProcess
) -> None:
    other = passive_second_client(client, lockstep_emulator.port)
    try:
        start = len(other.log)
        client.steps(20)
        other.follow(client.t)
        kinds = {r.msg.get_type() for r in other.log[start:]}
        assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"} <= kinds
        assert len(other.messages("LOCAL_POSITION_NED", start)) >= 29

        # its commands are answered to it alone
        since_a, since_b = len(client.log), len(other.log)
        other.mav.command_long_send(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, *[NAN] * 6
        )
        client.steps(2)
        other.follow(client.t)
        acks_b = other.messages("COMMAND_ACK", since_b)
        assert [(r.msg.target_system, r.msg.target_component) for r in acks_b] == [(246, 191)]
        assert other.messages("AUTOPILOT_VERSION", since_b)
        assert not client.messages("COMMAND_ACK", since_a)
        assert not client.messages("AUTOPILOT_VERSION", since_a)
    finally:
        other.close()


def test_garbage_bytes_do_not_kill_the_emulator(
    client: WireClient, lockstep_emulator: EmulatorProcess
) -> None:
    rng = random.Random(3)
    valid = client.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    frame = valid.pack(client.mav)
    junk = (
        [bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 300))) for _ in range(30)]
        + [
            b"\xfd" + bytes(rng.getrandbits(8) for _ in range(40)),  # v2 magic, nonsense after
            b"\xfd\xff",  # a v2 header that never completes
            b"\xfe\x09" + bytes(7),  # a v1 header, truncated
            frame[:-2] + b"\x00\x00",  # a valid frame with a bad CRC
            frame[: len(frame) // 2],  # half a frame
            b"",
        ]
    )
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        stranger.connect((HOST, lockstep_emulator.port))
        for data in junk:
            client.sock.send(data)
            stranger.send(data)
        # the client's next datagrams (its barrier answers) must not be swallowed by a
        # truncated frame it sent before: each step here would otherwise wait 30 s and fail
        client.steps(5)
        ack = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.msg.result == M.MAV_RESULT_ACCEPTED
        since = len(client.log)
        client.steps(20)
        assert len(client.messages("LOCAL_POSITION_NED", since)) >= 29
    finally:
        stranger.close()
    assert lockstep_emulator.proc.poll() is None
