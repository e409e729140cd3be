"""The companion link against a scripted fake autopilot on a loopback UDP socket."""

from __future__ import annotations

import itertools
import math
import socket
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from companion.config import load_vehicle
from companion.link.mavlink_link import (
    ANSWER_GUARD_S,
    DECODED_IDS,
    MavlinkLink,
    SigningKeyError,
    load_signing_key,
)
from companion.link.telemetry import AutopilotTelemetry
from companion.link.transport import LinkStats, MavCodec
from tests.paths import VEHICLE

THRUST = load_vehicle(VEHICLE).thrust


class FakeAutopilot:
    """A UDP socket speaking as system 1 / component 1."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, 1, 1)
        self.parser = mavlink.MAVLink(None, 255, 0)
        self.peer: tuple[str, int] | None = None

    def send(self, msg: mavlink.MAVLink_message) -> None:
        assert self.peer is not None
        self.sock.sendto(msg.pack(self.mav), self.peer)
        self.mav.seq = (self.mav.seq + 1) % 256

    def receive(self, timeout_s: float = 1.0) -> list[mavlink.MAVLink_message]:
        self.sock.settimeout(timeout_s)
        out: list[mavlink.MAVLink_message] = []
        try:
            while True:
                data, addr = self.sock.recvfrom(65535)
                self.peer = addr
                out += self.parser.parse_buffer(data) or []
                self.sock.settimeout(0.05)
        except TimeoutError:
            return out

    def telemetry(self, t_ms: int, voltage_mv: int = 15800) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(2, 12, 1, (4 << 16) | (3 << 24), 3, 3))
        self.send(mavlink.MAVLink_local_position_ned_message(t_ms, 2.0, 1.0, -3.0, 0.2, 0.1, -0.3))
        self.send(
            mavlink.MAVLink_sys_status_message(0, 0, 0, 0, voltage_mv, 0, 80, 0, 0, 0, 0, 0, 0)
        )
        q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # facing east
        self.send(
            mavlink.MAVLink_attitude_quaternion_message(t_ms, *q, 0.0, 0.0, 0.0, [0, 0, 0, 0])
        )


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def pair() -> Iterator[tuple[FakeAutopilot, MavlinkLink, FakeClock]]:
    ap = FakeAutopilot()
    clock = FakeClock()
    link = MavlinkLink(f"udpout://127.0.0.1:{ap.port}", THRUST, clock=clock)
    link.open()
    ap.receive()  # the link greets with a HEARTBEAT, which tells the fake where to answer
    ap.telemetry(1000)
    link.poll(1.0)
    link.poll(0.1)
    yield ap, link, clock
    link.close()
    ap.sock.close()


def test_state_is_converted_to_enu(pair: tuple[FakeAutopilot, MavlinkLink, FakeClock]) -> None:
    _, link, _ = pair
    state = link.state
    assert state is not None
    assert np.allclose(state.p_enu, [1.0, 2.0, 3.0])  # NED (2, 1, -3)
    assert np.allclose(state.v_enu, [0.1, 0.2, 0.3], atol=1e-6)
    assert np.allclose(state.euler, [0.0, 0.0, 0.0], atol=1e-6)  # facing east = ENU yaw 0
    assert state.voltage == pytest.approx(15.8)
    assert state.mode == "AUTO_LOITER"
    assert state.t == pytest.approx(1.0)


def test_telemetry_loss_detected_within_0_3_s(
    pair: tuple[FakeAutopilot, MavlinkLink, FakeClock],
) -> None:
    _, link, clock = pair
    assert not link.stale()
    clock.now += 0.29
    assert not link.stale()
    clock.now += 0.02
    assert link.stale()


def test_nan_setpoint_refused_before_the_wire(
    pair: tuple[FakeAutopilot, MavlinkLink, FakeClock],
) -> None:
    ap, link, _ = pair
    ap.receive(0.1)
    assert link.send_attitude(np.array([0.1, math.nan, 0.0, 9.81]), 15.8, 0.0) is None
    assert link.send_attitude(np.array([0.1, 0.0, 0.0, 9.81]), math.nan, 0.0) is None
    assert link.stats.setpoints_refused == 2
    assert not [m for m in ap.receive(0.2) if m.get_type() == "SET_ATTITUDE_TARGET"]


def test_setpoint_on_the_wire(pair: tuple[FakeAutopilot, MavlinkLink, FakeClock]) -> None:
    ap, link, _ = pair
    ap.receive(0.1)
    t_c = link.send_attitude(np.array([0.1, -0.05, 0.2, 9.81]), 15.8, 0.0)
    assert t_c is not None and 0.0 < t_c < 1.0
    (msg,) = [m for m in ap.receive(0.5) if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert msg.type_mask == 3
    assert msg.body_yaw_rate == pytest.approx(-0.2)
    assert msg.thrust == pytest.approx(t_c)
    assert msg.target_system == 1 and msg.target_component == 1


def test_signing_key_file_rules(tmp_path: pytest.TempPathFactory) -> None:
    path = tmp_path / "key"  # type: ignore[operator]
    path.write_text("ab" * 32)
    path.chmod(0o644)
    with pytest.raises(SigningKeyError, match="readable by others"):
        load_signing_key(path)
    path.chmod(0o600)
    assert load_signing_key(path) == bytes.fromhex("ab" * 32)
    path.write_text("abc")
    with pytest.raises(SigningKeyError, match="64 hex"):
        load_signing_key(path)


def test_signed_link_frames_verify_with_the_key() -> None:
    key = bytes(range(32))
    ap = FakeAutopilot()
    link = MavlinkLink(f"udpout://127.0.0.1:{ap.port}", THRUST, signing_key=key)
    link.open()
    try:
        data, _ = ap.sock.recvfrom(65535)
        assert data[0] == 0xFD and data[2] & 0x01  # MAVLink 2, incompat flag "signed"
        good = mavlink.MAVLink(None, 255, 0)
        good.signing.secret_key = key
        (msg,) = good.parse_buffer(data) or []
        assert msg.get_type() == "HEARTBEAT"
        wrong = mavlink.MAVLink(None, 255, 0)
        wrong.signing.secret_key = bytes(32)
        wrong.robust_parsing = True
        assert [m.get_type() for m in wrong.parse_buffer(data) or []] != ["HEARTBEAT"]
    finally:
        link.close()
        ap.sock.close()


def test_loop_on_telemetry_loss_levels_asks_hold_and_stays_halted() -> None:
    from companion.flight.loop import FlightError, FlightLoop
    from companion.telemetry.sink import MemorySink

    ap = FakeAutopilot()
    link = MavlinkLink(f"udpout://127.0.0.1:{ap.port}", THRUST, stale_timeout_s=0.3)
    link.open()
    sink = MemorySink()
    loop = FlightLoop(link, sink)
    try:
        ap.receive()
        ap.telemetry(1000)
        link.poll(1.0)
        loop.step()  # one good step, then the autopilot goes silent
        with pytest.raises(FlightError, match="telemetry lost"):
            for _ in range(40):
                loop.step()
        sent = ap.receive(0.5)
        modes = [m for m in sent if m.get_type() == "COMMAND_LONG" and m.command == 176]
        assert modes and (modes[-1].param2, modes[-1].param3) == (4, 3)  # AUTO_LOITER
        last_sp = [m for m in sent if m.get_type() == "SET_ATTITUDE_TARGET"][-1]
        assert last_sp.body_yaw_rate == 0.0
        assert any(e["kind"] == "failsafe" for e in sink.of("events"))
        ap.telemetry(2000)
        link.poll(0.5)
        with pytest.raises(FlightError, match="halted"):
            loop.step()
        loop.resume()
        assert loop.step().t == pytest.approx(2.0)
    finally:
        link.close()
        ap.sock.close()


def test_link_locks_on_to_the_autopilot_that_heartbeats_whatever_its_system_id() -> None:
    """PX4 SITL instance N heartbeats as system N + 1: the link follows it, ignores others,
    and addresses its commands and setpoints to it."""
    ap = FakeAutopilot()
    ap.mav = mavlink.MAVLink(None, 4, 1)  # PX4 instance 3
    other = mavlink.MAVLink(None, 9, 1)
    link = MavlinkLink(f"udpout://127.0.0.1:{ap.port}", THRUST)
    link.open()
    try:
        ap.receive()
        gcs_heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)  # a GCS: invalid AP
        ap.send(gcs_heartbeat)
        ap.telemetry(1000)
        stray = mavlink.MAVLink_local_position_ned_message(1000, 50.0, 50.0, -9.0, 0, 0, 0)
        ap.sock.sendto(stray.pack(other), ap.peer)
        link.poll(1.0)
        link.poll(0.1)
        assert link.target_system == 4
        assert link.stats.ignored >= 1
        state = link.state
        assert state is not None and np.allclose(state.p_enu, [1.0, 2.0, 3.0])
        link.request_mode_nowait("AUTO_LOITER")
        link.send_attitude(np.array([0.0, 0.0, 0.0, 9.81]), 15.8, 0.0)
        sent = [m for m in ap.receive(0.5) if m.get_type() != "HEARTBEAT"]
        assert sent and all(m.target_system == 4 and m.target_component == 1 for m in sent)
    finally:
        link.close()
        ap.sock.close()


def test_a_given_target_system_is_kept() -> None:
    ap = FakeAutopilot()  # system 1
    link = MavlinkLink(f"udpout://127.0.0.1:{ap.port}", THRUST, target_system=2)
    link.open()
    try:
        ap.receive()
        ap.telemetry(1000)
        link.poll(1.0)
        assert link.target_system == 2 and link.state is None
    finally:
        link.close()
        ap.sock.close()


def test_heights_are_measured_from_the_datum(
    pair: tuple[FakeAutopilot, MavlinkLink, FakeClock],
) -> None:
    _, link, _ = pair
    assert link.set_height_datum() == pytest.approx(3.0)
    state = link.state
    assert state is not None and state.p_enu[2] == pytest.approx(0.0)
    assert state.p_enu[:2] == pytest.approx([1.0, 2.0])


def test_undefined_landed_state_keeps_the_last_known(
    pair: tuple[FakeAutopilot, MavlinkLink, FakeClock],
) -> None:
    ap, link, _ = pair
    ap.send(mavlink.MAVLink_extended_sys_state_message(0, 2))  # IN_AIR
    link.poll(0.5)
    assert link.state is not None and not link.state.landed
    ap.send(mavlink.MAVLink_extended_sys_state_message(0, 0))  # UNDEFINED
    link.poll(0.5)
    assert link.state is not None and not link.state.landed


def test_home_and_version_are_read() -> None:
    from companion.link.telemetry import px4_version_string

    version = mavlink.MAVLink_autopilot_version_message(
        0, 0x01100000, 0, 0, 0, [0, 0, 0, 230, 191, 101, 124, 182], [0] * 8, [0] * 8, 0, 0, 0
    )
    assert px4_version_string(version) == "PX4 1.16.0 dev (git b67c65bf)"


def test_integer_parameters_are_decoded_bytewise(
    pair: tuple[FakeAutopilot, MavlinkLink, FakeClock],
) -> None:
    """PX4 sends an INT32 parameter as the float with the integer's bytes (4 -> 5.6e-45)."""
    from companion.link import params

    ap, link, _ = pair
    wire = params.encode(4, mavlink.MAV_PARAM_TYPE_INT32)
    assert wire == pytest.approx(5.605193857299268e-45, rel=1e-6)
    ap.send(mavlink.MAVLink_param_value_message(b"BAT1_N_CELLS", wire, 6, 903, 3))
    link.poll(0.5)
    assert link._params["BAT1_N_CELLS"] == (4.0, 6)


@given(value=st.integers(min_value=-(2**31), max_value=2**31 - 1))
def test_int32_parameter_codec_round_trips(value: int) -> None:
    from companion.link import params

    try:
        wire = params.encode(value, mavlink.MAV_PARAM_TYPE_INT32)
    except ValueError as exc:  # only the signalling-NaN bit patterns
        assert "NaN" in str(exc)
        assert 0x7F800000 < value & 0x7FFFFFFF < 0x7FC00000
        return
    assert params.decode(wire, mavlink.MAV_PARAM_TYPE_INT32) == value


@given(value=st.floats(width=32, allow_nan=False))
def test_real32_parameter_codec_is_the_float(value: float) -> None:
    from companion.link import params

    assert params.decode(params.encode(value, 9), 9) == value


# --- the receive path: one-frame datagrams, skipped messages, lockstep answers ------------------


def _frame(msg: mavlink.MAVLink_message) -> bytes:
    data: bytes = msg.pack(mavlink.MAVLink(None, 1, 1))
    return data


def test_the_one_frame_path_decodes_as_pymavlink_does() -> None:
    """A one-frame datagram (fast path) and the same frames two to a datagram (pymavlink's
    stream parser) give the same messages; a frame of an id not decoded is checked, counted
    and skipped."""
    hb = _frame(mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3))
    pos = _frame(mavlink.MAVLink_local_position_ned_message(1000, 1.5, -2.0, -3.0, 0.1, 0, 0))
    att = _frame(mavlink.MAVLink_attitude_message(1000, 0.1, 0.2, 0.3, 0, 0, 0))
    stats = LinkStats()
    codec = MavCodec(stats, decode_ids=DECODED_IDS)
    one = [m.to_dict() for d in (hb, pos) for m in codec.parse(d)]
    both = [m.to_dict() for m in MavCodec(LinkStats()).parse(hb + pos)]
    assert one == both and [m["mavpackettype"] for m in one] == ["HEARTBEAT", "LOCAL_POSITION_NED"]
    assert codec.parse(att) == [] and stats.skipped == 1 and stats.received == 3
    bad_crc = att[:-2] + bytes([att[-2] ^ 0xFF, att[-1]])
    assert codec.parse(bad_crc) == [] and stats.by_reason == {"bad CRC": 1}
    assert [m.get_type() for m in MavCodec(LinkStats()).parse(att)] == ["ATTITUDE"]


def test_a_repeat_that_crossed_the_answer_is_not_answered_again(
    pair: tuple[FakeAutopilot, MavlinkLink, FakeClock],
) -> None:
    ap, link, clock = pair
    link.lockstep = True
    request = mavlink.MAVLink_timesync_message(0, 1_050_000_000)
    ap.send(request)
    link.wait_step()
    link.end_step()
    ap.send(request)  # sent before the answer arrived: it crossed it
    link.poll(0.2)
    clock.now += 2 * ANSWER_GUARD_S
    ap.send(request)  # still asking after the guard: the answer was lost
    link.poll(0.2)
    answers = [m.ts1 for m in ap.receive(0.3) if m.get_type() == "TIMESYNC"]
    assert answers == [1_050_000_000, 1_050_000_000]
    assert link.stats.answers_resent == 1


def _position(t_ms: int, x: float) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_local_position_ned_message(t_ms, x, 0.0, -1.0, x, 0.0, 0.0)


def _attitude(t_ms: int, roll: float) -> mavlink.MAVLink_message:
    q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
    return mavlink.MAVLink_attitude_quaternion_message(t_ms, *q, 0.0, 0.0, 0.0, [0, 0, 0, 0])


def _telemetry_with_voltage() -> AutopilotTelemetry:
    tel = AutopilotTelemetry(LinkStats(), target_system=1)
    tel.digest(mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 15800, 0, 80, 0, 0, 0, 0, 0, 0), 0.0)
    return tel


def test_a_sample_pairs_the_position_and_attitude_of_one_instant() -> None:
    """The emulator sends ATTITUDE_QUATERNION, then LOCAL_POSITION_NED, at each step: a sample
    at every attitude carried the position of the step before (20 ms older)."""
    tel = _telemetry_with_voltage()
    for k in range(1, 6):  # position x and roll both encode the step k
        tel.digest(_attitude(20 * k, 0.01 * k), 0.0)
        tel.digest(_position(20 * k, float(k)), 0.0)
    samples = list(tel.new_samples)
    assert [s.t for s in samples] == pytest.approx([0.02 * k for k in range(1, 6)])
    for k, s in enumerate(samples, start=1):
        assert s.p_enu[1] == pytest.approx(float(k))  # NED x is ENU y
        assert abs(s.euler[0]) == pytest.approx(0.01 * k)


@given(st.lists(st.sampled_from(["position", "attitude"]), min_size=1, max_size=60))
def test_every_sample_holds_a_position_and_an_attitude_newer_than_the_last(
    order: list[str],
) -> None:
    tel = _telemetry_with_voltage()
    for i, part in enumerate(order, start=1):
        msg = _position(10 * i, float(i)) if part == "position" else _attitude(10 * i, 0.001 * i)
        tel.digest(msg, 0.0)
    samples = list(tel.new_samples)
    runs = 0  # samples expected: each time both parts have come since the last one
    fresh: set[str] = set()
    for part in order:
        fresh.add(part)
        if len(fresh) == 2:
            runs += 1
            fresh.clear()
    assert len(samples) == runs
    assert all(b.t > a.t for a, b in itertools.pairwise(samples))
    # the arrival index i is encoded in the position's x and in the roll (0.001 i)
    for a, b in itertools.pairwise(samples):
        assert b.p_enu[1] > a.p_enu[1] and abs(b.euler[0]) > abs(a.euler[0])


def test_px4s_staggered_streams_pair_within_one_stamp_gap() -> None:
    """PX4 v1.16 SIH at 50 Hz (measured 2026-12-24): ATTITUDE_QUATERNION first, then
    LOCAL_POSITION_NED stamped 4-8 ms later. A sample per attitude paired it with a position
    12-16 ms older; now each sample holds the attitude just before its position."""
    tel = _telemetry_with_voltage()
    for k in range(10):
        t_att = 11288 + 20 * k
        tel.digest(_attitude(t_att, 0.001 * k), 0.0)
        tel.digest(_position(t_att + (8 if k % 2 == 0 else 4), float(k)), 0.0)
        assert tel.t_pos - tel.t_att in (pytest.approx(0.008), pytest.approx(0.004))
    samples = list(tel.new_samples)
    assert len(samples) == 10
    for k, s in enumerate(samples):
        assert s.p_enu[1] == pytest.approx(float(k)) and abs(s.euler[0]) == pytest.approx(0.001 * k)
