"""MAVLink 2 signing: the emulator's checks (unit), the emulator on the wire with pymavlink
clients (lockstep), the companion's spec-correct verification, and a signed companion flight.

The rules (mavlink.io "Message Signing"): signature = first 6 bytes of SHA-256(key + frame up
to the timestamp); timestamps in 10 us since 2015-01-01, strictly increasing per (system,
component, link id) stream, not more than one minute behind the receiver's own timestamp.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.config import load_vehicle
from companion.link.mavlink_link import MavlinkLink
from sim_autopilot.mavlink.signing import (
    BAD_SIGNATURE,
    EPOCH_2015_S,
    ONE_MINUTE,
    REPLAYED,
    TOO_OLD,
    UNSIGNED,
    Signing,
    SigningKeyError,
    UnsignedPolicy,
    frame_signature,
    load_signing_key,
    parse_endpoint_address,
    timestamp_from_unix,
)
from tests.paths import VEHICLE
from tests.test_emulator_wire import HOST, WireClient, _SocketWriter, arm_and_take_off

if TYPE_CHECKING:
    from conftest import EmulatorFactory

M = mavlink
KEY = bytes(range(1, 33))
WRONG = bytes(32)
NOW = 1_800_000_000.0  # a fixed wall clock [Unix s]
ADDR = ("127.0.0.1", 40000)


def signer(key: bytes, system: int = 245, component: int = 190, link_id: int = 2) -> M.MAVLink:
    mav = M.MAVLink(None, system, component)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp_from_unix(NOW)
    return mav


def parsed(data: bytes) -> M.MAVLink_message:
    """Parse a frame the way the emulator's transport does (no key on the parser)."""
    (msg,) = M.MAVLink(None).parse_buffer(data) or []
    return msg


def heartbeat(mav: M.MAVLink) -> bytes:
    data: bytes = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    return data


def checker(policy: UnsignedPolicy | None = None) -> Signing:
    return Signing(KEY, policy, wall_clock=lambda: NOW)


@pytest.fixture
def restore_signals() -> Iterator[None]:
    """sim-autopilot's main() installs SIGINT/SIGTERM handlers: give pytest its own back."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


# --- the key file ------------------------------------------------------------------------------


def test_key_file_rules(tmp_path: Path) -> None:
    path = tmp_path / "key"
    path.write_text(KEY.hex() + "\n")
    for mode in (0o644, 0o640, 0o604, 0o660):
        path.chmod(mode)
        with pytest.raises(SigningKeyError, match="readable by others"):
            load_signing_key(path)
    path.chmod(0o600)
    assert load_signing_key(path) == KEY
    for bad in ("abc", KEY.hex()[:-2], KEY.hex() + "00", "zz" * 32, "é" * 64):
        path.write_text(bad)
        with pytest.raises(SigningKeyError, match="64 hex") as info:
            load_signing_key(path)
        assert bad not in str(info.value)
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_signing_key(tmp_path / "missing")


def test_the_key_is_never_in_a_repr() -> None:
    s = checker(UnsignedPolicy(system_ids=frozenset({245})))
    assert KEY.hex() not in repr(s) and repr(KEY) not in repr(s)


def test_allow_unsigned_address_syntax() -> None:
    assert parse_endpoint_address("127.0.0.1:14540") == ("127.0.0.1", 14540)
    for bad in ("127.0.0.1", ":1", "h:0", "h:70000", "h:x"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_endpoint_address(bad)


# --- the checks --------------------------------------------------------------------------------


def test_timestamp_units() -> None:
    assert timestamp_from_unix(EPOCH_2015_S) == 0
    assert timestamp_from_unix(EPOCH_2015_S + 1.0) == 100_000  # 10 us units
    assert ONE_MINUTE == 6_000_000


def test_signature_is_sha256_of_key_and_frame() -> None:
    data = heartbeat(signer(KEY))
    assert data[2] & M.MAVLINK_IFLAG_SIGNED
    assert data[-6:] == frame_signature(KEY, data)


def test_a_correctly_signed_frame_is_accepted() -> None:
    s = checker()
    assert s.check(parsed(heartbeat(signer(KEY))), ADDR) is None
    assert s.stats.accepted_signed == 1


def test_unsigned_is_rejected() -> None:
    s = checker()
    data = heartbeat(M.MAVLink(None, 245, 190))
    assert s.check(parsed(data), ADDR) == UNSIGNED


def test_mavlink1_cannot_be_signed_and_is_rejected() -> None:
    data = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(signer(KEY), force_mavlink1=True)
    assert checker().check(parsed(data), ADDR) == UNSIGNED


def test_wrong_key_is_rejected() -> None:
    assert checker().check(parsed(heartbeat(signer(WRONG))), ADDR) == BAD_SIGNATURE


def test_a_tampered_frame_is_rejected() -> None:
    data = bytearray(heartbeat(signer(KEY)))
    data[-12] ^= 1  # the timestamp is covered by the signature
    assert checker().check(parsed(bytes(data)), ADDR) == BAD_SIGNATURE


def test_replay_and_older_timestamps_are_rejected_per_stream() -> None:
    s = checker()
    mav = signer(KEY)
    first, second = heartbeat(mav), heartbeat(mav)
    assert s.check(parsed(second), ADDR) is None
    assert s.check(parsed(second), ADDR) == REPLAYED  # the same timestamp again
    assert s.check(parsed(first), ADDR) == REPLAYED  # an older one
    other_link = signer(KEY, link_id=5)  # another stream: its own sequence
    other_link.signing.timestamp = mav.signing.timestamp - 10
    assert s.check(parsed(heartbeat(other_link)), ADDR) is None


def test_a_timestamp_more_than_a_minute_old_is_rejected() -> None:
    s = checker()
    stale = signer(KEY)
    stale.signing.timestamp = timestamp_from_unix(NOW) - ONE_MINUTE - 1
    assert s.check(parsed(heartbeat(stale)), ADDR) == TOO_OLD
    almost = signer(KEY, link_id=9)
    almost.signing.timestamp = timestamp_from_unix(NOW) - ONE_MINUTE + 100
    assert s.check(parsed(heartbeat(almost)), ADDR) is None


def test_a_known_stream_may_fall_behind_the_clock() -> None:
    """A conforming sender counts one per frame, so a long flight leaves its timestamps more
    than a minute behind the wall clock: a known stream only has to keep increasing."""
    s = checker()
    mav = signer(KEY)
    assert s.check(parsed(heartbeat(mav)), ADDR) is None
    s._wall = lambda: NOW + 600.0  # ten minutes on: our own timestamp follows the clock
    assert s.timestamp >= timestamp_from_unix(NOW + 600.0)
    assert s.check(parsed(heartbeat(mav)), ADDR) is None
    late = signer(KEY, link_id=4)  # the same lag on a stream never seen before: too old
    assert s.check(parsed(heartbeat(late)), ADDR) == TOO_OLD


def test_a_forged_far_future_timestamp_does_not_lock_the_sender_out() -> None:
    """The spec: a badly signed frame never moves the stream's timestamp (pymavlink 2.4.50 does
    move it, before it checks the signature)."""
    s = checker()
    forger = signer(WRONG)
    forger.signing.timestamp = 2**47
    assert s.check(parsed(heartbeat(forger)), ADDR) == BAD_SIGNATURE
    assert s.check(parsed(heartbeat(signer(KEY))), ADDR) is None


def test_own_timestamp_follows_the_newest_accepted_frame() -> None:
    s = checker()
    ahead = signer(KEY)
    ahead.signing.timestamp = timestamp_from_unix(NOW) + 5 * ONE_MINUTE
    assert s.check(parsed(heartbeat(ahead)), ADDR) is None
    assert s.timestamp >= timestamp_from_unix(NOW) + 5 * ONE_MINUTE
    stale_now = signer(KEY, link_id=3)  # at the wall clock: now more than a minute behind
    assert s.check(parsed(heartbeat(stale_now)), ADDR) == TOO_OLD


def test_unsigned_policy_by_address_and_system_id() -> None:
    policy = UnsignedPolicy(addresses=frozenset({ADDR}), system_ids=frozenset({245}))
    s = checker(policy)
    assert s.check(parsed(heartbeat(M.MAVLink(None, 245, 190))), ("10.0.0.1", 1)) is None
    assert s.check(parsed(heartbeat(M.MAVLink(None, 200, 190))), ADDR) is None
    assert s.check(parsed(heartbeat(M.MAVLink(None, 200, 190))), ("10.0.0.1", 1)) == UNSIGNED
    # allowed unsigned, but a signature that is there must be right
    assert s.check(parsed(heartbeat(signer(WRONG))), ADDR) == BAD_SIGNATURE
    assert s.stats.accepted_unsigned == 2


def test_radio_status_is_always_accepted_unsigned() -> None:
    data = M.MAVLink_radio_status_message(200, 190, 0, 0, 0, 0, 0).pack(M.MAVLink(None, 51, 68))
    assert checker().check(parsed(data), ADDR) is None


def test_outgoing_frames_are_signed_and_never_behind_the_wall_clock() -> None:
    wall = [NOW]
    s = Signing(KEY, wall_clock=lambda: wall[0])
    enc = M.MAVLink(None, 1, 1)
    s.attach(enc)
    stamps = []
    for _ in range(3):
        wall[0] += 10.0
        s.before_send()
        data = heartbeat(enc)
        assert data[-6:] == frame_signature(KEY, data)
        assert data[-13] == 0  # the emulator's link id
        stamps.append(int.from_bytes(data[-12:-6], "little"))
    assert stamps == sorted(set(stamps))
    assert stamps[-1] >= timestamp_from_unix(wall[0])


# --- the emulator on the wire ------------------------------------------------------------------


def write_key(path: Path, key: bytes = KEY) -> Path:
    path.write_text(key.hex())
    path.chmod(0o600)
    return path


class SignedClient(WireClient):
    """A WireClient whose frames are signed with ``key`` (the emulator's checked with it)."""

    def __init__(self, port: int, key: bytes, link_id: int = 2, **kw: int) -> None:
        super().__init__(port, **kw)
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = link_id
        self.mav.signing.timestamp = timestamp_from_unix(time.time())
        self.parser.signing.secret_key = key  # the emulator signs: verify what it sends
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)


def stats_of(emu_stop: int, path: Path) -> dict[str, object]:
    assert emu_stop == 0
    data: dict[str, object] = json.loads(path.read_text())
    return data


def test_signed_emulator_accepts_signed_and_rejects_unsigned_wrong_key_and_replays(
    emulator_factory: EmulatorFactory, tmp_path: Path
) -> None:
    key_file = write_key(tmp_path / "key")
    stats_path = tmp_path / "stats.json"
    emu = emulator_factory(
        lockstep=True, extra=("--signing-key", str(key_file), "--stats-json", str(stats_path))
    )
    c = SignedClient(emu.port, KEY)
    stranger = WireClient(emu.port, system=246, answer=False)  # unsigned
    wrong = SignedClient(emu.port, WRONG, system=247, answer=False)
    captured: list[bytes] = []
    try:
        c.step()
        # the emulator's frames verify with the key (the client's parser checks them)
        hb = c.step_until(lambda m: m.get_type() == "HEARTBEAT", max_steps=25).msg
        assert hb._signed and hb.get_srcSystem() == 1

        # unsigned and wrongly signed commands: no ACK, no effect
        for client in (stranger, wrong):
            client.mav.command_long_send(
                1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[math.nan] * 6
            )
        c.steps(3)
        for client in (stranger, wrong):
            client._receive(0.2)
            assert not client.messages("COMMAND_ACK")
        assert not c.latest("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED

        # nor does their answer to the open step move simulated time
        c.open_step()
        t_open = c.t
        for client in (stranger, wrong):
            client.mav.timesync_send(1, round(t_open * 1e9))
        c._receive(0.3)
        assert c.t == t_open, "a stranger's TIMESYNC answer advanced lockstep time"

        # a signed command is accepted; keep its bytes to replay them
        c.mav.set_send_callback(lambda msg: captured.append(bytes(msg.get_msgbuf())))
        arm = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.mav.set_send_callback(lambda msg: None)
        assert arm.msg.result == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).msg.result == M.MAV_RESULT_ACCEPTED
        c.step_until(
            lambda m: (
                m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            ),
            max_steps=25,
        )
        # replayed from another address: rejected, the vehicle stays disarmed
        replay = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            replay.sendto(captured[0], (HOST, emu.port))
            c.steps(25)
        finally:
            replay.close()
        assert not c.latest("HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        for client in (c, stranger, wrong):
            client.close()
    stats = stats_of(emu.stop(), stats_path)
    rejected = stats["signing"]["rejected"]  # type: ignore[index]
    assert rejected[UNSIGNED] >= 2 and rejected[BAD_SIGNATURE] >= 2 and rejected[REPLAYED] == 1
    assert KEY.hex() not in stats_path.read_text()
    assert KEY.hex() not in emu.stderr()


def test_a_stale_signed_frame_is_rejected_on_the_wire(
    emulator_factory: EmulatorFactory, tmp_path: Path
) -> None:
    stats_path = tmp_path / "stats.json"
    emu = emulator_factory(
        lockstep=True,
        extra=("--signing-key", str(write_key(tmp_path / "key")), "--stats-json", str(stats_path)),
    )
    c = SignedClient(emu.port, KEY)
    try:
        c.step()
        old = signer(KEY, system=200, link_id=9)
        old.signing.timestamp = timestamp_from_unix(time.time() - 120)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(heartbeat(old), (HOST, emu.port))
            c.steps(2)
    finally:
        c.close()
    assert stats_of(emu.stop(), stats_path)["signing"]["rejected"][TOO_OLD] == 1  # type: ignore[index]


def test_allow_unsigned_sysid_lets_that_client_command(
    emulator_factory: EmulatorFactory, tmp_path: Path
) -> None:
    emu = emulator_factory(
        lockstep=True,
        extra=("--signing-key", str(write_key(tmp_path / "key")), "--allow-unsigned-sysid", "245"),
    )
    c = WireClient(emu.port)  # unsigned, system 245 (as MAVSDK)
    c.parser.signing.secret_key = KEY
    try:
        c.step()
        arm_and_take_off(c)  # every command answered, lockstep stepped by its answers
        assert -c.latest("LOCAL_POSITION_NED").z == pytest.approx(2.5, abs=0.1)  # MIS_TAKEOFF_ALT
    finally:
        c.close()


class BoundClient(WireClient):
    """An unsigned WireClient (system 200) on an already bound socket (a known port)."""

    def __init__(self, port: int, sock: socket.socket) -> None:
        self.sock = sock
        self.sock.connect((HOST, port))
        self.mav = M.MAVLink(_SocketWriter(sock), srcSystem=200, srcComponent=190)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self.answer = True
        self.target = 1
        self.log = []
        self.t = 0.0
        self.on_step = None
        self._open = None
        self._last_ts = -1
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)


def test_allow_unsigned_address(emulator_factory: EmulatorFactory, tmp_path: Path) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((HOST, 0))
    allowed = f"{HOST}:{sock.getsockname()[1]}"
    emu = emulator_factory(
        lockstep=True,
        extra=("--signing-key", str(write_key(tmp_path / "key")), "--allow-unsigned", allowed),
    )
    c = BoundClient(emu.port, sock)
    other = WireClient(emu.port, system=200, answer=False)  # same system id, other address
    try:
        c.step()
        other.mav.command_long_send(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, *[math.nan] * 7)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).msg.result == M.MAV_RESULT_ACCEPTED
        c.steps(2)
        other._receive(0.2)
        assert not other.messages("COMMAND_ACK")
        c.step_until(
            lambda m: (
                m.get_type() == "EXTENDED_SYS_STATE"
                and m.landed_state == M.MAV_LANDED_STATE_ON_GROUND
            ),
            max_steps=25,
        )  # the stranger's takeoff did nothing
    finally:
        c.close()
        other.close()


def test_signing_options_are_validated(tmp_path: Path) -> None:
    from sim_autopilot.cli import main

    key = tmp_path / "key"
    key.write_text(KEY.hex())
    key.chmod(0o644)
    assert main(["--signing-key", str(key), "--listen", "udpin://127.0.0.1:0"]) == 2
    key.chmod(0o600)
    assert main(["--allow-unsigned-sysid", "245", "--listen", "udpin://127.0.0.1:0"]) == 2
    assert main(["--signing-key", str(key), "--allow-unsigned", "nohostport", "--listen", "x"]) == 2
    assert main(["--signing-key", str(key), "--allow-unsigned-sysid", "0"]) == 2


# --- the companion's side ----------------------------------------------------------------------


class FakeAutopilot:
    """A signing autopilot on a loopback socket (as tests/test_link.py's, plus a key)."""

    def __init__(self, key: bytes | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, 0))
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, 1, 1)
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = timestamp_from_unix(time.time())
        self.peer: tuple[str, int] | None = None

    def greeted(self) -> None:
        self.sock.settimeout(2.0)
        _, self.peer = self.sock.recvfrom(65535)

    def send(self, msg: M.MAVLink_message, mav: M.MAVLink | None = None) -> None:
        assert self.peer is not None
        mav = mav or self.mav
        self.sock.sendto(msg.pack(mav), self.peer)
        mav.seq = (mav.seq + 1) % 256

    def position(self, t_ms: int, x: float, mav: M.MAVLink | None = None) -> None:
        self.send(M.MAVLink_local_position_ned_message(t_ms, x, 0.0, -1.0, 0, 0, 0), mav)


def _link(ap: FakeAutopilot, key: bytes | None) -> MavlinkLink:
    thrust = load_vehicle(VEHICLE).thrust
    link = MavlinkLink(f"udpout://{HOST}:{ap.port}", thrust, signing_key=key, target_system=1)
    link.open()
    ap.greeted()
    return link


def _x(link: MavlinkLink) -> float:
    return float(link.telemetry.p_enu[1])  # NED x is ENU y


def test_signed_companion_rejects_unsigned_forged_and_replayed_telemetry() -> None:
    ap = FakeAutopilot(KEY)
    link = _link(ap, KEY)
    try:
        ap.position(100, 1.0)
        link.poll(0.5)
        assert _x(link) == pytest.approx(1.0)
        ap.position(200, 50.0, M.MAVLink(None, 1, 1))  # unsigned "autopilot"
        forger = signer(WRONG, system=1, component=1, link_id=0)
        forger.signing.timestamp = 2**47  # far future: would poison pymavlink's stream table
        ap.position(300, 60.0, forger)
        link.poll(0.3)
        assert _x(link) == pytest.approx(1.0)
        assert link.stats.by_reason == {"unsigned": 1, "bad signature": 1}
        # the real autopilot is not locked out by the forged far-future timestamp
        ap.position(400, 2.0)
        link.poll(0.5)
        assert _x(link) == pytest.approx(2.0)
        # a replay of an accepted frame is refused
        replay = M.MAVLink(None, 1, 1)
        replay.signing.secret_key = KEY
        replay.signing.sign_outgoing = True
        replay.signing.timestamp = ap.mav.signing.timestamp - 1
        ap.position(500, 70.0, replay)
        link.poll(0.3)
        assert _x(link) == pytest.approx(2.0)
        assert link.stats.by_reason["replayed timestamp"] == 1
    finally:
        link.close()
        ap.sock.close()


def test_signed_companion_timestamps_follow_the_wall_clock() -> None:
    ap = FakeAutopilot(None)
    link = _link(ap, KEY)
    try:
        before = timestamp_from_unix(time.time())
        link.request_mode_nowait("AUTO_LOITER")
        data, _ = ap.sock.recvfrom(65535)
        assert data[-6:] == frame_signature(KEY, data)
        assert int.from_bytes(data[-12:-6], "little") >= before
    finally:
        link.close()
        ap.sock.close()


@pytest.mark.slow
def test_a_signed_companion_flies_a_signed_emulator(tmp_path: Path) -> None:
    """The full lockstep flight with a key on both ends (the embedded emulator gets the key
    from the session); the emulator accepts only signed frames and rejects none."""
    from companion.modes.fly import FlyOptions, run_fly
    from companion.modes.session import SessionOptions

    stats_path = tmp_path / "stats.json"
    session = SessionOptions(
        vehicle=load_vehicle(VEHICLE),
        seed=2,
        record=tmp_path / "signed.mcap",
        zenoh=False,
        signing_key=write_key(tmp_path / "key"),
        emulator_args=("--stats-json", str(stats_path)),
    )
    result = run_fly(FlyOptions(session=session, progress=False))
    assert float(result["contour_rmse_m"]) < 0.25  # type: ignore[arg-type]
    assert result["frames_rejected"] == 0
    stats = json.loads(stats_path.read_text())
    assert stats["frames_rejected"] == 0
    assert stats["signing"]["accepted_signed"] > 1000
    assert stats["signing"]["accepted_unsigned"] == 0
    recorded = (tmp_path / "signed.mcap").read_bytes()
    assert KEY not in recorded and KEY.hex().encode() not in recorded


# --- MAVSDK (cannot sign): only when allowed ---------------------------------------------------


async def _mavsdk_arms(grpc_port: int) -> None:
    from mavsdk_grpc import System

    from tests.test_emulator_mavsdk import bounded, first

    drone = System(mavsdk_server_address="127.0.0.1", port=grpc_port)
    await bounded(drone.connect(), "connect to mavsdk_server")
    await first(drone.core.connection_state(), lambda s: s.is_connected, "connected")
    await first(drone.telemetry.health(), lambda h: h.is_armable, "armable")
    await bounded(drone.action.arm(), "arm")
    await first(drone.telemetry.armed(), bool, "armed")
    await bounded(drone.action.disarm(), "disarm")


@pytest.mark.slow
def test_mavsdk_flies_a_signed_emulator_only_when_allowed(
    emulator_factory: EmulatorFactory, tmp_path: Path
) -> None:
    import asyncio
    import queue

    from tests.test_emulator_mavsdk import MavsdkServer, bounded

    key = str(write_key(tmp_path / "key"))
    stats_path = tmp_path / "refused.json"
    refused = emulator_factory(
        lockstep=False, extra=("--signing-key", key, "--stats-json", str(stats_path))
    )
    server = MavsdkServer(refused.port)
    try:
        # MAVSDK's frames are unsigned: the emulator takes it for no client and sends it
        # nothing, so MAVSDK never discovers a system (a negative result needs a time bound)
        with pytest.raises(queue.Empty):
            server._ports.get(timeout=4.0)
    finally:
        server.stop()
    assert refused.stop() == 0
    stats = json.loads(stats_path.read_text())
    mavsdk = [c for c in stats["clients"] if c["system"] == 0 and c["datagrams"] > 0]
    assert mavsdk and all(c["received"] == 0 for c in mavsdk)
    assert stats["signing"]["rejected"][UNSIGNED] >= 2

    allowed = emulator_factory(
        lockstep=False, extra=("--signing-key", key, "--allow-unsigned-sysid", "245")
    )
    server = MavsdkServer(allowed.port)
    try:
        grpc_port = server.grpc_port()
        asyncio.run(bounded(_mavsdk_arms(grpc_port), "MAVSDK arms and disarms", 60.0))
    finally:
        server.stop()


@pytest.mark.usefixtures("restore_signals")
def test_the_key_is_in_no_log_line_or_output(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    from sim_autopilot.cli import main

    key, stats = write_key(tmp_path / "key"), tmp_path / "stats.json"
    caplog.set_level("DEBUG")
    args = ["-v", "--signing-key", str(key), "--listen", "udpin://127.0.0.1:0"]
    assert main([*args, "--duration", "0.05", "--stats-json", str(stats)]) == 0
    out = capsys.readouterr()
    text = "\n".join(r.getMessage() for r in caplog.records) + out.out + out.err
    text += stats.read_text()
    assert "signing on" in text
    for form in (KEY.hex(), KEY.hex().upper(), repr(KEY)):
        assert form not in text
