"""The companion link and the emulator transport under bad input: NaN telemetry and NaN
controller outputs never reach the wire, the lockstep answer survives loss, garbage never
raises and every dropped frame is counted by reason.

The companion side is tested against a scripted fake autopilot on a loopback socket that
receives every frame the link sends (the seam where a NaN would leave the process).
"""

from __future__ import annotations

import math
import socket
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from companion.config import load_vehicle
from companion.flight.loop import FlightLoop, G
from companion.link.mavlink_link import MavlinkLink
from companion.link.thrust import thrust_command
from companion.link.transport import LinkStats, MavCodec
from companion.state import VehicleState
from companion.telemetry.sink import MemorySink
from sim_autopilot.mavlink import transport as emulator_transport
from sim_autopilot.mavlink.transport import UdpTransport
from tests.paths import VEHICLE

M = mavlink
THRUST = load_vehicle(VEHICLE).thrust
HOST = "127.0.0.1"
VOLTAGE_MV = 15800
Q_EAST = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # NED -> FRD, facing east


class Autopilot:
    """A scripted lockstep autopilot: telemetry, step requests, and everything the link sends."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, 0))
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, 1, 1)
        self.parser = M.MAVLink(None)
        self.peer: tuple[str, int] | None = None
        self.received: list[M.MAVLink_message] = []

    def send(self, msg: M.MAVLink_message) -> None:
        assert self.peer is not None
        self.sock.sendto(msg.pack(self.mav), self.peer)
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        assert self.peer is not None
        self.sock.sendto(data, self.peer)

    def receive(self, timeout_s: float = 0.2) -> list[M.MAVLink_message]:
        """Everything the link sent within ``timeout_s`` after the first datagram."""
        self.sock.settimeout(timeout_s)
        out: list[M.MAVLink_message] = []
        try:
            while True:
                data, self.peer = self.sock.recvfrom(65535)
                out += self.parser.parse_buffer(data) or []
                self.sock.settimeout(0.02)
        except TimeoutError:
            pass
        self.received += out
        return out

    def telemetry(
        self,
        t_ms: int,
        p: tuple[float, float, float] = (0.0, 0.0, -1.0),
        v: tuple[float, float, float] = (0.0, 0.0, 0.0),
        q: list[float] | None = None,
    ) -> None:
        self.send(M.MAVLink_heartbeat_message(2, 12, 129, (6 << 16), 4, 3))  # armed, offboard
        self.send(M.MAVLink_local_position_ned_message(t_ms, *p, *v))
        self.send(M.MAVLink_sys_status_message(0, 0, 0, 0, VOLTAGE_MV, 0, 80, 0, 0, 0, 0, 0, 0))
        self.send(
            M.MAVLink_attitude_quaternion_message(
                t_ms, *(Q_EAST if q is None else q), 0.0, 0.0, 0.0, [0.0] * 4
            )
        )

    def request(self, t_ms: int) -> None:
        """The lockstep step request for t (TIMESYNC, tc1 = 0, ts1 = t in ns)."""
        self.send(M.MAVLink_timesync_message(0, t_ms * 1_000_000))

    def answers(self) -> list[int]:
        return [m.ts1 for m in self.received if m.get_type() == "TIMESYNC" and m.tc1 != 0]

    def setpoints(self) -> list[M.MAVLink_message]:
        return [m for m in self.received if m.get_type() == "SET_ATTITUDE_TARGET"]


@pytest.fixture
def pair() -> Iterator[tuple[Autopilot, MavlinkLink]]:
    ap = Autopilot()
    link = MavlinkLink(f"udpout://{HOST}:{ap.port}", THRUST, lockstep=True)
    link.open()
    ap.receive()  # the greeting tells the fake where to answer
    ap.telemetry(1000)
    link.poll(0.5)
    yield ap, link
    link.close()
    ap.sock.close()


def x_enu(link: MavlinkLink) -> float:
    state = link.state
    assert state is not None
    return float(state.p_enu[0])


# --- NaN telemetry -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad",
    [
        {"p": (math.nan, 0.0, -1.0)},
        {"p": (0.0, math.inf, -1.0)},
        {"v": (0.0, -math.inf, 0.0)},
        {"v": (math.nan, 0.0, 0.0)},
        {"q": [math.nan, 0.0, 0.0, 1.0]},
        {"q": [0.0, 0.0, 0.0, 0.0]},
        {"q": [2.0, 0.0, 0.0, 0.0]},
        {"q": [math.inf, 0.0, 0.0, 0.0]},
    ],
)
def test_non_finite_telemetry_keeps_the_last_good_state(
    pair: tuple[Autopilot, MavlinkLink], bad: dict[str, object]
) -> None:
    ap, link = pair
    before = link.state
    assert before is not None
    ap.telemetry(2000, **bad)  # type: ignore[arg-type]
    link.poll(0.3)
    after = link.state
    assert after is not None
    for a, b in ((before.p_enu, after.p_enu), (before.v_enu, after.v_enu)):
        assert np.array_equal(a, b)
    assert np.array_equal(before.euler, after.euler)
    assert all(np.all(np.isfinite(s.x())) for s in link.new_samples)
    assert link.stats.by_reason == {"non-finite telemetry": 1}


# --- NaN and out-of-range controller outputs -----------------------------------------------------


class Scripted:
    """A controller that returns what it is told (the loop must never trust it)."""

    def __init__(self, output: object) -> None:
        self.output = output

    def reset(self, state: VehicleState) -> None:
        """Nothing to reset."""

    def command(self, state: VehicleState) -> np.ndarray:
        return self.output  # type: ignore[return-value]


def on_the_wire_ok(sp: M.MAVLink_message) -> None:
    q = np.array(sp.q, dtype=float)
    assert np.all(np.isfinite(q)) and abs(float(np.linalg.norm(q)) - 1.0) < 1e-4
    assert math.isfinite(sp.body_yaw_rate)
    assert math.isfinite(sp.thrust) and 0.0 <= sp.thrust <= 1.0


def is_hover(sp: M.MAVLink_message) -> bool:
    level = abs(sp.q[1]) < 1e-6 and abs(sp.q[2]) < 1e-6  # no roll, no pitch
    hover = thrust_command(THRUST, G, VOLTAGE_MV / 1000.0)
    return bool(level and sp.body_yaw_rate == 0.0 and sp.thrust == pytest.approx(hover, abs=1e-6))


@pytest.mark.parametrize(
    ("output", "fallback"),
    [
        (np.array([math.nan, 0.0, 0.0, 9.81]), True),
        (np.array([0.0, math.inf, 0.0, 9.81]), True),
        (np.array([0.0, 0.0, -math.inf, 9.81]), True),
        (np.array([0.0, 0.0, 0.0, math.nan]), True),
        (np.full(4, math.nan), True),
        (np.array([0.1, 0.1, 0.1]), True),  # wrong shape
        (np.zeros((2, 4)), True),
        (np.array([0.0, 0.0, 0.0, 1e30]), False),  # finite: thrust clamped to 1
        (np.array([0.0, 0.0, 0.0, -1e30]), False),  # clamped to 0
        (np.array([0.2, -0.1, 3.0, 9.81]), False),
    ],
)
def test_controller_faults_never_put_nan_or_out_of_range_values_on_the_wire(
    pair: tuple[Autopilot, MavlinkLink], output: np.ndarray, fallback: bool
) -> None:
    ap, link = pair
    sink = MemorySink()
    loop = FlightLoop(link, sink)
    for k in range(1, 4):
        ap.telemetry(1000 + 50 * k)
        ap.request(1000 + 50 * k)
        loop.step(Scripted(output))
    ap.receive(0.3)
    setpoints = ap.setpoints()
    assert len(setpoints) == 3
    for sp in setpoints:
        on_the_wire_ok(sp)
        assert is_hover(sp) == fallback
    assert loop.stats.fallbacks == (3 if fallback else 0)
    events = [e for e in sink.of("events") if e["kind"] == "fallback"]
    assert len(events) == (3 if fallback else 0)
    assert ap.answers() == [1050_000_000, 1100_000_000, 1150_000_000]


def test_the_link_refuses_non_finite_inputs_itself(pair: tuple[Autopilot, MavlinkLink]) -> None:
    ap, link = pair
    for u, voltage, yaw in (
        (np.array([0.0, 0.0, 0.0, math.nan]), 15.8, 0.0),
        (np.array([0.0, 0.0, 0.0, 9.81]), math.nan, 0.0),
        (np.array([0.0, 0.0, 0.0, 9.81]), 15.8, math.inf),
        (np.array([0.0, 0.0, 9.81]), 15.8, 0.0),
    ):
        assert link.send_attitude(u, voltage, yaw) is None
    assert link.stats.setpoints_refused == 4
    ap.receive(0.2)
    assert not ap.setpoints()


# --- lockstep over a lossy link ------------------------------------------------------------------


def test_a_repeated_request_is_answered_again_and_an_older_one_ignored(
    pair: tuple[Autopilot, MavlinkLink],
) -> None:
    ap, link = pair
    loop = FlightLoop(link, MemorySink())
    ap.request(1050)
    assert loop.step().t == pytest.approx(1.0)
    ap.receive(0.2)
    assert ap.answers() == [1050_000_000]
    ap.request(1050)  # the emulator did not get the answer: it asks again
    ap.request(1000)  # a late duplicate of an older request
    ap.telemetry(1100)
    ap.request(1100)
    loop.step()
    ap.receive(0.2)
    assert ap.answers() == [1050_000_000, 1050_000_000, 1100_000_000]
    assert link.stats.answers_resent == 1
    assert link.step_time_ms == 1100


# --- garbage -----------------------------------------------------------------------------------


def test_a_truncated_frame_does_not_swallow_the_next_datagram(
    pair: tuple[Autopilot, MavlinkLink],
) -> None:
    ap, link = pair
    frame = M.MAVLink_local_position_ned_message(2000, 0.0, 5.0, -1.0, 0, 0, 0).pack(ap.mav)
    ap.send_raw(frame[:9])  # half a header-and-payload, alone in its datagram
    ap.send(M.MAVLink_local_position_ned_message(2000, 0.0, 7.0, -1.0, 0, 0, 0))
    link.poll(0.3)
    assert x_enu(link) == pytest.approx(7.0)  # ENU x = NED y
    assert link.stats.by_reason == {"truncated frame": 1}


def test_every_dropped_frame_is_counted_by_reason(pair: tuple[Autopilot, MavlinkLink]) -> None:
    ap, link = pair
    good = M.MAVLink_heartbeat_message(2, 12, 129, (6 << 16), 4, 3).pack(ap.mav)
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    bad_flags = good[:2] + bytes([good[2] | 0x04]) + good[3:]
    unknown = bytes([0xFD, 2, 0, 0, 0, 1, 1, 0x10, 0x27, 0x00, 1, 2, 0, 0])  # id 10000
    for data in (bad_crc, bad_flags, unknown, b"\x00\x01garbage", good[:5]):
        ap.send_raw(data)
    received = link.stats.received
    ap.send_raw(good)  # and a good one after them all
    link.poll(0.3)
    assert link.stats.received == received + 1
    assert link.stats.by_reason == {
        "bad CRC": 1,
        "bad incompat flags": 1,
        "unknown message id": 1,
        "bad prefix (garbage)": 1,
        "truncated frame": 1,
    }
    assert link.stats.rejected == 5


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.binary(max_size=400))
def test_garbage_never_raises_in_the_companion_link(data: bytes) -> None:
    stats = LinkStats()
    codec = MavCodec(stats)
    codec.parse(data)
    codec.parse(M.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(M.MAVLink(None, 1, 1)))
    assert stats.received + stats.rejected > 0
    assert codec.pending_bytes() == 0  # nothing carried over to the next datagram


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=400))
def test_garbage_never_raises_in_the_emulator_transport(data: bytes) -> None:
    transport = UdpTransport("udpin://127.0.0.1:0")
    client = transport._client(("127.0.0.1", 5))
    list(transport._parse(client, data))
    hb = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(M.MAVLink(None, 245, 190))
    assert [m.get_type() for _, m in transport._parse(client, hb)] == ["HEARTBEAT"]
    assert sum(client.by_reason.values()) == client.rejected


def test_the_emulator_transport_classifies_rejections() -> None:
    transport = UdpTransport("udpin://127.0.0.1:0")
    client = transport._client(("127.0.0.1", 5))
    mav = M.MAVLink(None, 245, 190)
    good = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    cases = {
        emulator_transport.BAD_CRC: good[:-2] + bytes([good[-2] ^ 0x01, good[-1]]),
        emulator_transport.BAD_FLAGS: good[:2] + bytes([0x80]) + good[3:],
        emulator_transport.TRUNCATED: good[:-3],
        emulator_transport.GARBAGE: b"\x01\x02\x03",
        emulator_transport.UNKNOWN_ID: bytes([0xFD, 1, 0, 0, 0, 9, 9, 0xFF, 0xFF, 0x00, 7, 0, 0]),
    }
    for reason, data in cases.items():
        assert list(transport._parse(client, data)) == []
        assert client.by_reason.get(reason) == 1, (reason, client.by_reason)
    assert client.rejected == len(cases) == transport.stats.rejected
