"""What a ground station (QGroundControl, MAVProxy) needs from the emulator, on the wire in
lockstep: connect-time protocol, missions (mission, fence, rally), guided commands, streams,
MAVLink FTP's NAK, several clients at once (issue 15)."""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.mavlink import ftp
from sim_autopilot.mavlink.extra_messages import unpack_protocol_version
from sim_autopilot.mavlink.transport import UdpTransport
from tests.test_emulator_wire import (
    HOLD,
    LAND,
    NAN,
    WireClient,
    arm_and_take_off,
    heartbeat_in,
    home_amsl,
    is_type,
    main_sub,
)

if TYPE_CHECKING:
    from conftest import EmulatorProcess

M = mavlink
MISSION_MODE = (4, 4)
RTL = (4, 5)
HOME_LAT, HOME_LON = 47.397742, 8.545594  # PX4 SIH's default origin
EARTH_RADIUS_M = 6_378_137.0


@pytest.fixture
def client(lockstep_emulator: EmulatorProcess) -> Iterator[WireClient]:
    c = WireClient(lockstep_emulator.port)
    c.step()
    yield c
    c.close()


def north_east_to_e7(north_m: float, east_m: float) -> tuple[int, int]:
    """A point north/east of the origin as (lat, lon) degE7 (flat earth)."""
    lat = HOME_LAT + math.degrees(north_m / EARTH_RADIUS_M)
    lon = HOME_LON + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(HOME_LAT))))
    return round(lat * 1e7), round(lon * 1e7)


def upload(
    c: WireClient, items: list[tuple[int, int, float, float, float]], mission_type: int = 0
) -> int:
    """Upload (frame, command, north, east, z) items as MISSION_ITEM_INT; returns the final
    MISSION_ACK type."""
    c.request(
        lambda: c.mav.mission_count_send(1, 1, len(items), mission_type),
        lambda m: m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"),
    )
    for seq, (frame, command, north, east, z) in enumerate(items):
        lat, lon = north_east_to_e7(north, east) if (north or east) else (0, 0)
        reply = c.request(
            lambda s=seq, f=frame, cmd=command, la=lat, lo=lon, zz=z: c.mav.mission_item_int_send(
                1, 1, s, f, cmd, 0, 1, 0, 0, 0, NAN, la, lo, zz, mission_type
            ),
            lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"),
        ).msg
        if reply.get_type() == "MISSION_ACK":
            return int(reply.type)
    raise AssertionError("no MISSION_ACK after the last item")


REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
SQUARE = [
    (REL, M.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 3.0),
    (REL, M.MAV_CMD_NAV_WAYPOINT, 6.0, 0.0, 3.0),
    (REL, M.MAV_CMD_NAV_WAYPOINT, 6.0, 6.0, 4.0),
    (REL, M.MAV_CMD_NAV_WAYPOINT, 0.0, 6.0, 3.0),
    (REL, M.MAV_CMD_NAV_LAND, 0.0, 6.0, 0.0),
]


# --- connect ----------------------------------------------------------------------------------


@pytest.mark.parametrize("mission_type", [0, 1, 2])
def test_mission_request_list_is_answered_for_every_type(
    client: WireClient, mission_type: int
) -> None:
    count = client.request(
        lambda: client.mav.mission_request_list_send(1, 1, mission_type),
        is_type("MISSION_COUNT"),
    ).msg
    assert (count.count, count.mission_type) == (0, mission_type)
    assert (count.target_system, count.target_component) == (245, 190)


def test_protocol_version_by_request_message_and_by_command(client: WireClient) -> None:
    for send in (
        lambda: client.mav.command_long_send(1, 1, 512, 0, 300, *[NAN] * 6),
        lambda: client.mav.command_long_send(1, 1, 519, 0, 1, *[NAN] * 6),
    ):
        # pymavlink 2.4.50 has no PROTOCOL_VERSION: it arrives as UNKNOWN_300 with its payload
        got = client.request(send, is_type("UNKNOWN_300"))
        frame = bytes(got.msg.data)  # the whole MAVLink 2 frame: 10 header bytes, payload
        assert unpack_protocol_version(frame[10 : 10 + frame[1]]) == (200, 100, 200)


def test_autopilot_version_names_px4_1_16_and_honest_capabilities(client: WireClient) -> None:
    got = client.request(
        lambda: client.mav.command_long_send(1, 1, 520, 0, 1, *[NAN] * 6),
        is_type("AUTOPILOT_VERSION"),
    ).msg
    assert got.flight_sw_version >> 16 == (1 << 8) | 16
    caps = got.capabilities
    for bit in (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
        M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    ):
        assert caps & bit
    assert not caps & M.MAV_PROTOCOL_CAPABILITY_FTP  # FTP is answered with NAK only


def test_ftp_is_answered_with_a_nak(client: WireClient) -> None:
    request = bytes([7, 0, 0, ftp.OPEN_FILE_RO]) + bytes(247)
    got = client.request(
        lambda: client.mav.file_transfer_protocol_send(0, 1, 1, list(request)),
        is_type("FILE_TRANSFER_PROTOCOL"),
    ).msg
    seq, opcode, size, req_opcode, error = ftp.unpack(got.payload)
    assert (seq, opcode, size, req_opcode) == (8, ftp.NAK, 1, ftp.OPEN_FILE_RO)
    assert error == ftp.ERR_FILE_NOT_FOUND


def test_gcs_streams_at_px4_rates(client: WireClient) -> None:
    since = len(client.log)
    client.steps(40)  # 2 s
    counts = {
        k: len(client.messages(k, since))
        for k in ("VFR_HUD", "GPS_RAW_INT", "ALTITUDE", "SYSTEM_TIME", "MISSION_CURRENT")
    }
    assert counts == {
        "VFR_HUD": 8,
        "GPS_RAW_INT": 10,
        "ALTITUDE": 2,
        "SYSTEM_TIME": 2,
        "MISSION_CURRENT": 2,
    }
    gps = client.latest("GPS_RAW_INT")
    assert gps.fix_type == M.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible > 0
    hud = client.latest("VFR_HUD")
    assert hud.alt == pytest.approx(489.4, abs=0.1)
    alt = client.latest("ALTITUDE")
    assert alt.altitude_relative == pytest.approx(0.0, abs=0.05)


# --- missions ---------------------------------------------------------------------------------


def test_mission_upload_and_download_round_trip(client: WireClient) -> None:
    assert upload(client, SQUARE) == M.MAV_MISSION_ACCEPTED
    count = client.request(
        lambda: client.mav.mission_request_list_send(1, 1, 0), is_type("MISSION_COUNT")
    ).msg
    assert count.count == len(SQUARE)
    for seq, (frame, command, north, east, z) in enumerate(SQUARE):
        item = client.request(
            lambda s=seq: client.mav.mission_request_int_send(1, 1, s, 0),
            is_type("MISSION_ITEM_INT"),
        ).msg
        lat, lon = north_east_to_e7(north, east) if (north or east) else (0, 0)
        assert (item.seq, item.frame, item.command, item.x, item.y) == (
            seq,
            frame,
            command,
            lat,
            lon,
        )
        assert item.z == pytest.approx(z)
    beyond = client.request(
        lambda: client.mav.mission_request_int_send(1, 1, len(SQUARE), 0), is_type("MISSION_ACK")
    ).msg
    assert beyond.type == M.MAV_MISSION_INVALID_SEQUENCE


@pytest.mark.parametrize(
    ("item", "error"),
    [
        ((99, M.MAV_CMD_NAV_WAYPOINT, 1.0, 1.0, 3.0), M.MAV_MISSION_UNSUPPORTED_FRAME),
        ((REL, M.MAV_CMD_DO_SET_SERVO, 1.0, 1.0, 3.0), M.MAV_MISSION_UNSUPPORTED),
        ((REL, M.MAV_CMD_NAV_WAYPOINT, 1.0, 1.0, NAN), 13),  # MAV_MISSION_INVALID_PARAM7
    ],
)
def test_rejected_items_get_px4s_error_codes(
    client: WireClient, item: tuple[int, int, float, float, float], error: int
) -> None:
    assert upload(client, [item]) == error


def test_fence_and_rally_are_stored_and_cleared(client: WireClient) -> None:
    circle = (M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 1.0, 1.0, 0.0)
    rally = (REL, M.MAV_CMD_NAV_RALLY_POINT, 5.0, 5.0, 10.0)
    assert upload(client, [circle], mission_type=1) == M.MAV_MISSION_ACCEPTED
    assert upload(client, [rally], mission_type=2) == M.MAV_MISSION_ACCEPTED
    for t in (1, 2):
        got = client.request(
            lambda tt=t: client.mav.mission_request_list_send(1, 1, tt), is_type("MISSION_COUNT")
        ).msg
        assert got.count == 1
    ack = client.request(
        lambda: client.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_ALL),
        is_type("MISSION_ACK"),
    ).msg
    assert ack.type == M.MAV_MISSION_ACCEPTED
    got = client.request(
        lambda: client.mav.mission_request_list_send(1, 1, 1), is_type("MISSION_COUNT")
    ).msg
    assert got.count == 0


def test_mission_count_zero_clears_and_is_acknowledged(client: WireClient) -> None:
    assert upload(client, SQUARE[:2]) == M.MAV_MISSION_ACCEPTED
    ack = client.request(
        lambda: client.mav.mission_count_send(1, 1, 0, 0), is_type("MISSION_ACK")
    ).msg
    assert ack.type == M.MAV_MISSION_ACCEPTED


def test_auto_mission_flies_takeoff_waypoints_and_land(client: WireClient) -> None:
    assert upload(client, SQUARE) == M.MAV_MISSION_ACCEPTED
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == 0
    assert client.set_mode(MISSION_MODE).msg.result == M.MAV_RESULT_ACCEPTED
    client.step_until(heartbeat_in(MISSION_MODE), max_steps=25)
    reached: list[int] = []
    corner = None
    for _ in range(1200):  # 60 s
        client.step()
        reached = [int(r.msg.seq) for r in client.messages("MISSION_ITEM_REACHED")]
        if 2 in reached and corner is None:
            corner = client.latest("LOCAL_POSITION_NED")
        hb = client.latest("HEARTBEAT")
        if len(reached) == len(SQUARE) and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
            break
    assert reached == list(range(len(SQUARE)))
    assert corner is not None
    assert (corner.x, corner.y) == pytest.approx((6.0, 6.0), abs=2.5)  # NAV_ACC_RAD 2 m
    end = client.latest("LOCAL_POSITION_NED")
    assert (end.x, end.y, end.z) == pytest.approx((0.0, 6.0, 0.0), abs=0.5)
    current = client.latest("MISSION_CURRENT")
    assert current.mission_state == 5  # MISSION_STATE_COMPLETE


def test_return_to_launch_flies_home_at_rtl_return_alt_and_lands(client: WireClient) -> None:
    client.param_set("RTL_RETURN_ALT", 5.0)
    arm_and_take_off(client)
    home = home_amsl(client)
    lat, lon = north_east_to_e7(8.0, 0.0)
    ack = client.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, lat / 1e7, lon / 1e7, home + 3)
    assert ack.msg.result == M.MAV_RESULT_ACCEPTED
    client.steps(200)
    away = client.latest("LOCAL_POSITION_NED")
    assert (away.x, away.y, -away.z) == pytest.approx((8.0, 0.0, 3.0), abs=0.5)
    assert client.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH).msg.result == 0
    client.step_until(heartbeat_in(RTL), max_steps=25)
    top = 0.0
    for _ in range(1200):
        client.step()
        top = max(top, -client.latest("LOCAL_POSITION_NED").z)
        if not client.latest("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED:
            break
    assert top == pytest.approx(5.0, abs=0.4)  # RTL_RETURN_ALT above home
    end = client.latest("LOCAL_POSITION_NED")
    assert (end.x, end.y, end.z) == pytest.approx((0.0, 0.0, 0.0), abs=0.5)
    assert main_sub(client.latest("HEARTBEAT").custom_mode) == HOLD


def test_do_change_speed_sets_the_cruise_speed(client: WireClient) -> None:
    arm_and_take_off(client)
    home = home_amsl(client)
    lat, lon = north_east_to_e7(30.0, 0.0)
    client.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, lat / 1e7, lon / 1e7, home + 2.5)
    assert client.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1).msg.result == 0
    client.steps(100)
    vn = [r.msg.vx for r in client.messages("LOCAL_POSITION_NED")[-30:]]
    assert sum(vn) / len(vn) == pytest.approx(2.0, abs=0.2)


def test_land_command_still_lands(client: WireClient) -> None:
    arm_and_take_off(client)
    assert client.command(M.MAV_CMD_NAV_LAND).msg.result == 0
    client.step_until(heartbeat_in(LAND), max_steps=25)


# --- several ground stations ------------------------------------------------------------------


class SeqClient(WireClient):
    """A WireClient that also keeps the sequence number of every frame (barriers too)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.seqs: list[int] = []
        super().__init__(*args, **kwargs)

    def _on_message(self, msg: mavlink.MAVLink_message) -> None:
        if msg.get_type() != "BAD_DATA":
            self.seqs.append(msg.get_seq())
        super()._on_message(msg)


def test_each_client_has_its_own_sequence_numbers(lockstep_emulator: EmulatorProcess) -> None:
    a = SeqClient(lockstep_emulator.port)
    b = SeqClient(lockstep_emulator.port, system=246, component=191, answer=False)
    try:
        a.step()
        b.follow(a.t)
        a.steps(20)
        b.follow(a.t)
        for c in (a, b):
            gaps = [(y - x) % 256 for x, y in itertools.pairwise(c.seqs[5:])]
            assert len(gaps) > 100 and set(gaps) == {1}, "a client sees gaps in its sequence"
    finally:
        a.close()
        b.close()


def test_a_silent_client_keeps_its_streams() -> None:
    """PX4 streams to a ground station that has gone quiet; only a full table forgets."""
    t = UdpTransport("udpin://127.0.0.1:0")
    client = t._client(("127.0.0.1", 9))
    client.received = 1
    client.last_seen = time.monotonic() - 3600.0
    assert client in t.active_clients()
