"""Differential test: the same request sequence to PX4 v1.16 SITL + SIH and to the emulator.

PX4 (``../shared/px4_sih/run_sih.sh -i 5``, system 6, its onboard link) and a real-time
emulator started with ``--system-id 6`` get the same requests from the same kind of client;
for each request the reply message types (from the autopilot, component 1), the COMMAND_ACK
results and the MISSION_ACK codes are compared, and so are the types and default values of the
parameters both have. Rows in ``DIFFERS`` differ on purpose (the README table lists them); all
others must match. The comparison table is printed (``pytest -s``). Skipped without
``../shared``; bounded at 2 minutes; PX4 is stopped by its PID.
"""

from __future__ import annotations

import math
import os
import re
import select
import socket
import struct
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.mavlink.extra_messages import unpack_protocol_version

if TYPE_CHECKING:
    from conftest import EmulatorFactory

M = mavlink
SHARED = Path(__file__).resolve().parents[1].parent / "shared"
RUN_SIH = SHARED / "px4_sih" / "run_sih.sh"
STOP_SIH = SHARED / "px4_sih" / "stop_sih.sh"
INSTANCE = 5  # PX4 instance of this test: system 6, onboard link 14585 -> 14545
SYSTEM = INSTANCE + 1
HOST = "127.0.0.1"
NAN = math.nan
REPLY_S = 0.8  # wall seconds to collect the replies to one request
STREAMS = {  # periodic messages: not replies
    "HEARTBEAT",
    "ATTITUDE",
    "ATTITUDE_QUATERNION",
    "ATTITUDE_TARGET",
    "LOCAL_POSITION_NED",
    "ODOMETRY",
    "GLOBAL_POSITION_INT",
    "SYS_STATUS",
    "EXTENDED_SYS_STATE",
    "BATTERY_STATUS",
    "HOME_POSITION",
    "ORBIT_EXECUTION_STATUS",
    "VFR_HUD",
    "GPS_RAW_INT",
    "ALTITUDE",
    "SYSTEM_TIME",
    "TIMESYNC",
    "MISSION_CURRENT",
    "HIGHRES_IMU",
    "SERVO_OUTPUT_RAW",
    "ESTIMATOR_STATUS",
    "DISTANCE_SENSOR",
    "OPEN_DRONE_ID_LOCATION",
    "OPEN_DRONE_ID_SYSTEM",
    "PING",
    "SCALED_PRESSURE",
    "VIBRATION",
    "POSITION_TARGET_LOCAL_NED",
    "STATUSTEXT",
    "PARAM_VALUE",
    "UTM_GLOBAL_POSITION",
    "LINK_NODE_STATUS",
    "EVENT",
    "CURRENT_EVENT_SEQUENCE",
    "UNKNOWN_411",
    "UNKNOWN_410",
    "UNKNOWN_380",
    "UNKNOWN_436",
    "UNKNOWN_8",
    "BAD_DATA",
}
# differ on purpose: (request, why)
DIFFERS = {
    "FTP OpenFileRO @PARAM/param.pck": "PX4 serves its parameter file over FTP; the emulator "
    "has no file system and answers NAK, so clients fall back to the parameter protocol",
    "DO_ORBIT": "PX4 flies orbits; the emulator answers UNSUPPORTED",
}

pytestmark = [
    pytest.mark.slow,
    pytest.mark.xdist_group("px4"),  # one PX4 at a time, in one worker (make test: -n 3)
    pytest.mark.timeout(120),
    pytest.mark.skipif(not RUN_SIH.exists(), reason="no ../shared/px4_sih (PX4 SITL bundle)"),
]


class Probe:
    """A pymavlink client on a UDP socket: requests out, replies logged with wall time."""

    def __init__(self, local_port: int, remote: tuple[str, int]) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind((HOST, local_port))
        self.remote = remote
        self.mav = M.MAVLink(self, srcSystem=245, srcComponent=190)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.log: list[M.MAVLink_message] = []

    def write(self, data: bytes) -> None:
        self.sock.sendto(data, self.remote)

    def pump(self, seconds: float) -> list[M.MAVLink_message]:
        start, end = len(self.log), time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            ready, _, _ = select.select([self.sock], [], [], left)
            if ready:
                data, _ = self.sock.recvfrom(65535)
                self.log += [m for m in self.parser.parse_buffer(data) or []]
        return self.log[start:]

    def close(self) -> None:
        self.sock.close()


@dataclass
class Reply:
    """What one request got: reply types, COMMAND_ACK results, MISSION_ACK codes, counts."""

    types: set[str] = field(default_factory=set)
    acks: list[int] = field(default_factory=list)
    mission_acks: list[int] = field(default_factory=list)
    counts: list[int] = field(default_factory=list)
    protocol: tuple[int, int, int] | None = None  # PROTOCOL_VERSION (version, min, max)

    def summary(self) -> str:
        parts = [",".join(sorted(self.types)).replace("UNKNOWN_300", "PROTOCOL_VERSION") or "-"]
        if self.protocol is not None:
            parts.append(f"version {self.protocol}")
        if self.acks:
            parts.append(f"ACK {self.acks}")
        if self.mission_acks:
            parts.append(f"MISSION_ACK {self.mission_acks}")
        if self.counts:
            parts.append(f"count {self.counts}")
        return " ".join(parts)


def ask(p: Probe, send: Callable[[], None]) -> Reply:
    send()
    r = Reply()
    for m in p.pump(REPLY_S):
        kind = m.get_type()
        if kind.startswith("UNKNOWN_"):  # not in pymavlink's dialect (PROTOCOL_VERSION): the
            frame = bytes(m.data)  # header of the raw MAVLink 2 frame names the sender
            source = (frame[5], frame[6]) if len(frame) > 6 and frame[0] == 0xFD else (0, 0)
        else:
            source = (m.get_srcSystem(), m.get_srcComponent())
        if source != (SYSTEM, 1):
            continue
        if kind == "UNKNOWN_300":
            frame = bytes(m.data)
            r.protocol = unpack_protocol_version(frame[10 : 10 + frame[1]])
        if kind in STREAMS:
            continue
        r.types.add(kind)
        if kind == "COMMAND_ACK":
            r.acks.append(int(m.result))
        elif kind == "MISSION_ACK":
            r.mission_acks.append(int(m.type))
        elif kind == "MISSION_COUNT":
            r.counts.append(int(m.count))
    return r


def cmd(p: Probe, command: int, *params: float) -> Callable[[], None]:
    full = list(params) + [NAN] * (7 - len(params))
    return lambda: p.mav.command_long_send(SYSTEM, 1, command, 0, *full)


def sequence(p: Probe) -> list[tuple[str, Callable[[], None]]]:
    """The requests, in order (each answered before the next is sent)."""
    mav = p.mav
    path = b"@PARAM/param.pck"
    ftp_open = bytes([0, 0, 0, 4, len(path), 0, 0, 0, 0, 0, 0, 0]) + path
    return [
        ("REQUEST_MESSAGE PROTOCOL_VERSION", cmd(p, 512, 300)),
        ("REQUEST_PROTOCOL_VERSION (519)", cmd(p, 519, 1)),
        ("REQUEST_MESSAGE AUTOPILOT_VERSION", cmd(p, 512, 148)),
        ("REQUEST_MESSAGE HOME_POSITION", cmd(p, 512, 242)),
        ("REQUEST_MESSAGE GPS_GLOBAL_ORIGIN", cmd(p, 512, 49)),
        ("MISSION_REQUEST_LIST mission", lambda: mav.mission_request_list_send(SYSTEM, 1, 0)),
        ("MISSION_ACK mission download", lambda: mav.mission_ack_send(SYSTEM, 1, 0, 0)),
        ("MISSION_REQUEST_LIST fence", lambda: mav.mission_request_list_send(SYSTEM, 1, 1)),
        ("MISSION_ACK fence download", lambda: mav.mission_ack_send(SYSTEM, 1, 0, 1)),
        ("MISSION_REQUEST_LIST rally", lambda: mav.mission_request_list_send(SYSTEM, 1, 2)),
        ("MISSION_ACK rally download", lambda: mav.mission_ack_send(SYSTEM, 1, 0, 2)),
        ("MISSION_COUNT 1", lambda: mav.mission_count_send(SYSTEM, 1, 1, 0)),
        (
            "MISSION_ITEM_INT frame 99",
            lambda: mav.mission_item_int_send(
                SYSTEM, 1, 0, 99, 16, 0, 1, 0, 0, 0, NAN, 473977431, 85455949, 10.0, 0
            ),
        ),
        ("MISSION_COUNT 0", lambda: mav.mission_count_send(SYSTEM, 1, 0, 0)),
        (
            "FTP OpenFileRO @PARAM/param.pck",
            lambda: mav.file_transfer_protocol_send(0, SYSTEM, 1, list(ftp_open.ljust(251, b"\0"))),
        ),
        ("NAV_TAKEOFF disarmed", cmd(p, 22, *[NAN] * 6, NAN)),
        ("DO_SET_MODE Hold after takeoff", cmd(p, 176, 1, 4, 3)),
        ("DO_SET_MODE Hold", cmd(p, 176, 1, 4, 3)),
        ("DO_SET_MODE Offboard, disarmed, no setpoint", cmd(p, 176, 1, 6, 0)),
        ("ARM in Offboard without setpoints", cmd(p, 400, 1)),
        ("DO_SET_MODE Hold again", cmd(p, 176, 1, 4, 3)),
        ("MISSION_START without a mission, disarmed", cmd(p, 300, 0, 0)),
        ("NAV_RETURN_TO_LAUNCH disarmed", cmd(p, 20)),
        ("DO_SET_MODE Hold after RTL", cmd(p, 176, 1, 4, 3)),
        ("DO_CHANGE_SPEED 3 m/s", cmd(p, 178, 1, 3.0, -1)),
        ("DO_ORBIT", cmd(p, 34, 5.0, 1.0, NAN, NAN, NAN, NAN, NAN)),
        ("unknown command 31999", cmd(p, 31999)),
    ]


def run_sequence(p: Probe) -> dict[str, Reply]:
    p.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)
    p.pump(1.5)  # streams start, the autopilot knows us
    return {name: ask(p, send) for name, send in sequence(p)}


def read_missing(p: Probe, have: dict[str, tuple[int, float]], names: list[str]) -> None:
    """PARAM_REQUEST_READ each of ``names`` not in ``have`` (values a burst lost), as MAVProxy
    does; adds what comes back."""
    for name in names:
        if name in have:
            continue
        p.mav.param_request_read_send(SYSTEM, 1, name.encode(), -1)
        for m in p.pump(0.1):
            if m.get_type() == "PARAM_VALUE":
                got = m.param_id.decode() if isinstance(m.param_id, bytes) else str(m.param_id)
                have[got.rstrip("\0")] = (int(m.param_type), float(m.param_value))


def fetch_params(p: Probe) -> dict[str, tuple[int, float]]:
    """Every PARAM_VALUE of a PARAM_REQUEST_LIST: name -> (type, raw float)."""
    start = len(p.log)
    p.mav.param_request_list_send(SYSTEM, 1)
    quiet_since = time.monotonic()
    seen = 0
    while time.monotonic() - quiet_since < 1.0:
        p.pump(0.2)
        values = [m for m in p.log[start:] if m.get_type() == "PARAM_VALUE"]
        if len(values) > seen:
            seen, quiet_since = len(values), time.monotonic()
    out = {}
    for m in p.log[start:]:
        if m.get_type() == "PARAM_VALUE":
            name = m.param_id.decode() if isinstance(m.param_id, bytes) else str(m.param_id)
            out[name.rstrip("\0")] = (int(m.param_type), float(m.param_value))
    return out


@pytest.fixture
def px4() -> Iterator[None]:
    env = dict(os.environ)
    proc = subprocess.run(
        [str(RUN_SIH), "-i", str(INSTANCE)], capture_output=True, text=True, timeout=70, env=env
    )
    pid = re.search(r"PX4_PID=(\d+)", proc.stdout)
    if pid is None or "PX4_STATE=ready" not in proc.stdout:
        if pid is not None:
            subprocess.run([str(STOP_SIH), pid.group(1)], capture_output=True, timeout=30)
        pytest.fail(f"PX4 did not boot: {proc.stdout[-500:]} {proc.stderr[-500:]}")
    try:
        yield
    finally:
        subprocess.run([str(STOP_SIH), pid.group(1)], capture_output=True, timeout=30)


def as_int(raw: float) -> int:
    return int(struct.unpack("<i", struct.pack("<f", raw))[0])


def test_emulator_answers_like_px4(px4: None, emulator_factory: EmulatorFactory) -> None:
    emu = emulator_factory(lockstep=False, extra=("--system-id", str(SYSTEM)))
    px4_probe = Probe(14540 + INSTANCE, (HOST, 14580 + INSTANCE))
    emu_probe = Probe(0, (HOST, emu.port))
    try:
        px4_replies, emu_replies = run_sequence(px4_probe), run_sequence(emu_probe)
        px4_params, emu_params = fetch_params(px4_probe), fetch_params(emu_probe)
        wanted = [n for n in emu_params if not n.startswith("SIM_")]
        read_missing(px4_probe, px4_params, wanted)
    finally:
        px4_probe.close()
        emu_probe.close()

    rows, mismatched = [], []
    for name in px4_replies:
        a, b = px4_replies[name].summary(), emu_replies[name].summary()
        verdict = "same" if a == b else ("differs on purpose" if name in DIFFERS else "DIFFERS")
        rows.append(f"| {name} | {a} | {b} | {verdict} |")
        if verdict == "DIFFERS":
            mismatched.append(name)
    px4_params.pop("_HASH_CHECK", None)  # both send one; over different parameter sets
    emu_params.pop("_HASH_CHECK", None)
    shared = sorted(set(px4_params) & set(emu_params))
    kind_diff = [n for n in shared if px4_params[n][0] != emu_params[n][0]]
    value_diff = []
    for n in shared:
        (kind, a), (_, b) = px4_params[n], emu_params[n]
        va, vb = (as_int(a), as_int(b)) if kind == M.MAV_PARAM_TYPE_INT32 else (a, b)
        if not (
            va == vb or (kind != M.MAV_PARAM_TYPE_INT32 and math.isclose(va, vb, rel_tol=1e-5))
        ):
            value_diff.append(f"{n}: PX4 {va:g}, emulator {vb:g}")
    print("\n| request | PX4 v1.16 SIH | emulator | verdict |\n|---|---|---|---|")
    print("\n".join(rows))
    print(
        f"\nparameters: PX4 {len(px4_params)}, emulator {len(emu_params)}, shared {len(shared)}"
        f", type differs {kind_diff}, value differs {len(value_diff)}: {value_diff}"
    )
    only_emu = sorted(set(emu_params) - set(px4_params))
    print(f"emulator-only parameters: {only_emu}")
    assert not mismatched, f"replies differ from PX4: {mismatched}"
    assert len(shared) >= 100
    assert not kind_diff
    assert all(n.startswith("SIM_") for n in only_emu)
