"""The companion's MAVLink link: the only companion module that touches pymavlink.

It discovers the autopilot (HEARTBEAT from system 1 / component 1, autopilot PX4), keeps a
typed, timestamped :class:`~companion.state.VehicleState` in ENU/FLU from LOCAL_POSITION_NED,
ATTITUDE_QUATERNION, SYS_STATUS (voltage), HEARTBEAT (armed, mode) and EXTENDED_SYS_STATE
(landed), sends commands (COMMAND_LONG, retried 3 times at 0.5 s as MAVSDK does; in lockstep
8 times at 0.1 s, inside the emulator's 1 s lockstep timeout even over a lossy link) and streams
SET_ATTITUDE_TARGET from ``u = [phi_d, theta_d, psidot_d, T_d]`` through the identified thrust
map with the measured voltage. Nothing here is emulator-specific except the lockstep answer
(a TIMESYNC response, which a real PX4 simply treats as time synchronisation).

Endpoints use MAVSDK's syntax: ``udpin://HOST:PORT`` listens (PX4 SITL sends to 14540),
``udpout://HOST:PORT`` sends to an autopilot that listens.

Robustness: each datagram is parsed on its own (a truncated frame at its end is dropped, not
joined to the next datagram); every frame dropped is counted in ``stats.by_reason`` (garbage,
bad CRC, wrong length, unknown id, a signature problem, non-finite telemetry); nothing that
arrives raises. Lockstep over a lossy link: when the emulator repeats the request of a step
already answered (the answer was lost), the link answers it again; an older request is ignored.

Signing (``signing_key``): every frame sent is signed (link id 1, the timestamp never behind
the wall clock) and only correctly signed frames are accepted, checked in the order of the
MAVLink spec: the signature first, then the timestamp (strictly newer than the last of the same
(system, component, link id) stream; a new stream at most one minute behind our own, as the C
library and pymavlink check it); a badly signed frame never moves a stream's timestamp
(pymavlink 2.4.50 records the timestamp before it checks the signature, so one forged frame
with a far-future timestamp would lock the autopilot out).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import math
import select
import socket
import stat
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.config import ThrustParams
from companion.errors import CompanionError, UsageError
from companion.link import frames
from companion.link.thrust import thrust_command
from companion.state import VehicleState

log = logging.getLogger(__name__)
M = mavlink

COMPANION_SYSTEM = 1
COMPANION_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
AUTOPILOT_SYSTEM = 1
AUTOPILOT_COMPONENT = 1
TYPE_MASK_ATTITUDE_YAWRATE_THRUST = 1 | 2  # ignore body roll and pitch rates
COMMAND_RETRIES = 3  # real time: as MAVSDK, 3 tries 0.5 s apart
COMMAND_TIMEOUT_S = 0.5
# Lockstep: the emulator is local and answers at once, and it waits for us only
# --lockstep-timeout (1 s) of wall time; over a lossy link, more and faster tries fit in that.
LOCKSTEP_COMMAND_TRIES = 8
LOCKSTEP_COMMAND_TIMEOUT_S = 0.1
PX4_MODES = {  # name -> (main, sub), PX4 px4_custom_mode.h
    "POSCTL": (3, 0),
    "AUTO_TAKEOFF": (4, 2),
    "AUTO_LOITER": (4, 3),
    "AUTO_RTL": (4, 5),
    "AUTO_LAND": (4, 6),
    "OFFBOARD": (6, 0),
}
MAV_RESULT_ACCEPTED = 0
EPOCH_2015_S = 1420070400  # signing timestamps count 10 us from 2015-01-01 UTC
SIGNING_LINK_ID = 1
ONE_MINUTE_TICKS = 6_000_000
_BAD_DATA_REASONS = (
    ("Bad prefix", "bad prefix (garbage)"),
    ("invalid MAVLink prefix", "bad prefix (garbage)"),
    ("invalid MAVLink CRC", "bad CRC"),
    ("invalid MAVLink message length", "bad length"),
    ("invalid incompat_flags", "bad incompat flags"),
    ("Unable to unpack", "undecodable payload"),
    ("Bad message of type", "undecodable payload"),
    ("Unable to instantiate", "undecodable payload"),
)


class LinkError(CompanionError, RuntimeError):
    """The autopilot could not be reached or stopped answering."""


class SigningKeyError(CompanionError, ValueError):
    """A signing key file is malformed or readable by others."""


def parse_url(url: str) -> tuple[str, str, int]:
    """``udpin://HOST:PORT`` or ``udpout://HOST:PORT`` -> (scheme, host, port)."""
    parsed = urlparse(url)
    try:
        port = parsed.port
    except ValueError:
        port = None
    if parsed.scheme not in ("udpin", "udpout") or not parsed.hostname or port is None:
        raise UsageError(
            f"connection URL {url!r}: expected udpin://HOST:PORT or udpout://HOST:PORT"
        )
    return parsed.scheme, parsed.hostname, port


def load_signing_key(path: Path) -> bytes:
    """Read a 32-byte MAVLink 2 signing key stored as 64 hex characters.

    Refuses a file that group or others can read (the key is a secret).
    """
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningKeyError(f"{path}: readable by others (mode {oct(mode & 0o777)}); chmod 600")
    text = path.read_text().strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise SigningKeyError(f"{path}: expected 64 hex characters (a 32-byte key)")
    return key


@dataclass
class LinkStats:
    """Counters for the link's health: datagrams read (``foreign``: from an address other than
    the autopilot's), frames accepted (``received``), dropped (``rejected``, by reason) and
    valid but not from the autopilot (``ignored``)."""

    received: int = 0
    rejected: int = 0
    setpoints_sent: int = 0
    setpoints_refused: int = 0
    steps: int = 0
    datagrams: int = 0
    foreign: int = 0
    ignored: int = 0
    answers_resent: int = 0
    by_reason: dict[str, int] = field(default_factory=dict)


def _wall_timestamp() -> int:
    """A signing timestamp [10 us since 2015-01-01] from the wall clock."""
    return int((time.time() - EPOCH_2015_S) * 1e5)


class _Parser(mavlink.MAVLink):  # type: ignore[misc]
    """pymavlink's parser with the spec's order of signature checks (see the module docstring).

    ``failure`` names why the last signed frame was refused.
    """

    failure = ""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        frame = bytes(msgbuf)
        if key is None or len(frame) < 25:
            self.failure = "bad signature"
            return False
        if not hmac.compare_digest(hashlib.sha256(key + frame[:-6]).digest()[:6], frame[-6:]):
            self.failure = "bad signature"
            return False
        stream = (frame[-13], srcSystem, srcComponent)
        ts = int.from_bytes(frame[-12:-6], "little")
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and ts <= last:
            self.failure = "replayed timestamp"
            return False
        if last is None and ts + ONE_MINUTE_TICKS < self.signing.timestamp:
            self.failure = "timestamp more than 1 min old"
            return False
        self.signing.stream_timestamps[stream] = ts
        self.signing.timestamp = max(self.signing.timestamp, ts)
        return True


def _new_parser() -> _Parser:
    mav = _Parser(None, COMPANION_SYSTEM, COMPANION_COMPONENT)
    mav.robust_parsing = True
    return mav


@dataclass
class _Telemetry:
    t_pos: float = -1.0
    t_att: float = -1.0
    p_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    euler: np.ndarray = field(default_factory=lambda: np.zeros(3))
    voltage: float = math.nan
    armed: bool = False
    mode: str = "UNKNOWN"
    landed: bool = True
    last_rx_wall: float = -math.inf


class MavlinkLink:
    """A link to one PX4-style autopilot. ``open()`` makes the socket; the constructor doesn't."""

    def __init__(
        self,
        url: str,
        thrust: ThrustParams,
        *,
        lockstep: bool = False,
        control_period_s: float = 0.05,
        stale_timeout_s: float = 0.3,
        signing_key: bytes | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.scheme, self.host, self.port = parse_url(url)
        self._clock = clock
        self.thrust = thrust
        self.lockstep = lockstep
        self.control_period_s = control_period_s
        self.stale_timeout_s = stale_timeout_s
        self._signing_key = signing_key
        self._sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._mav = _new_parser()
        self._tel = _Telemetry()
        self._acks: dict[int, int] = {}
        self._params: dict[str, float] = {}
        self._barrier: int | None = None
        self._answered: int | None = None
        self._next_tick = 0.0
        self.statustexts: deque[tuple[int, str]] = deque(maxlen=200)
        self.stats = LinkStats()
        self.new_samples: deque[VehicleState] = deque(maxlen=100)

    # --- socket -------------------------------------------------------------------------

    def open(self) -> None:
        """Create the socket and, for udpout, greet the autopilot with a HEARTBEAT."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if self.scheme == "udpin":
            sock.bind((self.host, self.port))
        else:
            sock.bind(("0.0.0.0", 0))
            self._peer = (socket.gethostbyname(self.host), self.port)
        sock.setblocking(False)
        self._sock = sock
        if self._signing_key is not None:
            self._mav.signing.secret_key = self._signing_key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.link_id = SIGNING_LINK_ID
            self._mav.signing.timestamp = _wall_timestamp()
        if self._peer is not None:
            self._send_heartbeat()

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> MavlinkLink:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The (host, port) the link's socket is bound to, once open."""
        if self._sock is None:
            return None
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        if self._sock is None or self._peer is None:
            return
        if self._mav.signing.sign_outgoing:  # never behind the wall clock (spec)
            self._mav.signing.timestamp = max(self._mav.signing.timestamp, _wall_timestamp())
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        try:
            self._sock.sendto(data, self._peer)
        except OSError as exc:
            log.debug("send failed: %s", exc)

    def _send_heartbeat(self) -> None:
        self._send(
            M.MAVLink_heartbeat_message(
                M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3
            )
        )

    # --- receiving ----------------------------------------------------------------------

    def poll(self, timeout_s: float) -> None:
        """Receive and digest everything that arrives within ``timeout_s`` [s wall]."""
        sock = self._sock
        if sock is None:
            raise LinkError("link is not open")
        ready, _, _ = select.select([sock], [], [], max(0.0, timeout_s))
        if not ready:
            return
        while True:
            try:
                data, address = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            if self._peer is None:
                self._peer = (address[0], address[1])
            self.stats.datagrams += 1
            if (address[0], address[1]) != self._peer:
                self.stats.foreign += 1
            self._parse(data)

    def _parse(self, data: bytes) -> None:
        """Digest one datagram's frames; count each one dropped by reason."""
        try:
            messages = self._mav.parse_buffer(data) or []
        except Exception as exc:  # robust parsing returns BAD_DATA; anything else lands here
            self._reject(f"parser error: {type(exc).__name__}")
            self._mav = self._fresh_parser()
            return
        mav = self._mav
        if mav.buf_len() > 0:  # a frame cut at the end of the datagram: never join the next
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            self._reject("truncated frame")
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self._reject(self._bad_data_reason(msg))
            elif kind.startswith("UNKNOWN_"):
                self._reject("unknown message id")
            else:
                self.stats.received += 1
                self._digest(msg)

    def _bad_data_reason(self, msg: mavlink.MAVLink_message) -> str:
        reason = str(getattr(msg, "reason", ""))
        if reason.startswith("Invalid signature"):
            frame = bytes(msg.get_msgbuf())
            signed = len(frame) > 2 and frame[0] == 0xFD and frame[2] & M.MAVLINK_IFLAG_SIGNED
            return (self._mav.failure or "bad signature") if signed else "unsigned"
        for prefix, name in _BAD_DATA_REASONS:
            if reason.startswith(prefix):
                return name
        return "malformed"

    def _reject(self, reason: str) -> None:
        self.stats.rejected += 1
        self.stats.by_reason[reason] = self.stats.by_reason.get(reason, 0) + 1

    def _fresh_parser(self) -> _Parser:
        mav = _new_parser()
        mav.seq = self._mav.seq
        mav.signing = self._mav.signing
        return mav

    def _digest(self, msg: mavlink.MAVLink_message) -> None:
        if msg.get_srcSystem() != AUTOPILOT_SYSTEM or msg.get_srcComponent() != AUTOPILOT_COMPONENT:
            self.stats.ignored += 1
            return
        tel = self._tel
        kind = msg.get_type()
        if kind == "LOCAL_POSITION_NED":
            p = np.array([msg.x, msg.y, msg.z], dtype=float)
            v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            if np.all(np.isfinite(p)) and np.all(np.isfinite(v)):
                tel.p_enu, tel.v_enu = frames.ned_to_enu(p), frames.ned_to_enu(v)
                tel.t_pos = msg.time_boot_ms / 1000.0
                tel.last_rx_wall = self._clock()
            else:
                self._reject("non-finite telemetry")
        elif kind == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
            norm = float(np.linalg.norm(q))
            if np.all(np.isfinite(q)) and abs(norm - 1.0) < 0.01:
                tel.euler = frames.euler_from_q_ned_frd(q)
                tel.t_att = msg.time_boot_ms / 1000.0
                tel.last_rx_wall = self._clock()
                if tel.t_pos >= 0 and math.isfinite(tel.voltage):
                    self.new_samples.append(self._make_state())
            else:
                self._reject("non-finite telemetry")
        elif kind == "SYS_STATUS":
            if 0 < msg.voltage_battery < 65535:
                tel.voltage = msg.voltage_battery / 1000.0
        elif kind == "HEARTBEAT":
            if msg.autopilot == M.MAV_AUTOPILOT_PX4:
                tel.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                tel.mode = _mode_name(msg.custom_mode)
        elif kind == "EXTENDED_SYS_STATE":
            tel.landed = msg.landed_state in (0, 1)
        elif kind == "COMMAND_ACK":
            if msg.target_system in (0, COMPANION_SYSTEM):
                self._acks[msg.command] = msg.result
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            self.statustexts.append((msg.severity, text.rstrip("\x00")))
        elif kind == "PARAM_VALUE":
            self._params[_text(msg.param_id)] = float(msg.param_value)
        elif kind == "TIMESYNC" and msg.tc1 == 0 and self.lockstep:
            ts1 = int(msg.ts1)
            if self._barrier is not None and ts1 < self._barrier:
                return  # a late or duplicated request of an older step
            if ts1 == self._answered:  # repeated: our answer was lost, say it again
                self._answer(ts1)
                self.stats.answers_resent += 1
            self._barrier = ts1

    def _make_state(self) -> VehicleState:
        tel = self._tel
        return VehicleState(
            t=max(tel.t_pos, tel.t_att),
            p_enu=tel.p_enu.copy(),
            v_enu=tel.v_enu.copy(),
            euler=tel.euler.copy(),
            voltage=tel.voltage,
            armed=tel.armed,
            mode=tel.mode,
            landed=tel.landed,
        )

    @property
    def state(self) -> VehicleState | None:
        """The latest complete state, or None before position, attitude and voltage arrived."""
        tel = self._tel
        if tel.t_pos < 0 or tel.t_att < 0 or not math.isfinite(tel.voltage):
            return None
        return self._make_state()

    def stale(self) -> bool:
        """True when no position or attitude arrived for ``stale_timeout_s`` of wall time."""
        return self._clock() - self._tel.last_rx_wall > self.stale_timeout_s

    # --- connecting, stepping -----------------------------------------------------------

    def connect(self, timeout_s: float = 15.0) -> VehicleState:
        """Wait for the autopilot and a complete state; ask for 50 Hz position and attitude."""
        deadline = self._clock() + timeout_s
        last_greeting = 0.0
        while self._clock() < deadline:
            if self._clock() - last_greeting > 0.5:
                self._send_heartbeat()
                last_greeting = self._clock()
            self.poll(0.05)
            state = self.state
            if state is not None:
                for msg_id in (
                    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                ):
                    self.send_command(M.MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, 20_000])
                return state
        raise LinkError(
            f"no autopilot answered on {self.scheme}://{self.host}:{self.port} "
            f"within {timeout_s:g} s"
        )

    def wait_step(self, timeout_s: float = 5.0) -> VehicleState:
        """Block until the next control step and return the state to act on.

        Lockstep: until the emulator's TIMESYNC request for the next step arrives. Real time:
        until the next multiple of the control period on the wall clock. Raises LinkError if
        the autopilot goes silent for ``timeout_s``.
        """
        deadline = self._clock() + timeout_s
        if self.lockstep:
            while self._barrier is None or self._barrier == self._answered:
                if self._clock() > deadline:
                    raise LinkError(f"lockstep: no step request for {timeout_s:g} s")
                self.poll(0.05)
        else:
            now = self._clock()
            self._next_tick = max(self._next_tick + self.control_period_s, now)
            while (remaining := self._next_tick - self._clock()) > 0:
                self.poll(remaining)
            self.poll(0.0)
        state = self.state
        if state is None or (not self.lockstep and self.stale()):
            raise LinkError("telemetry lost")
        self.stats.steps += 1
        return state

    def end_step(self) -> None:
        """Lockstep: answer the current step (after this step's setpoint went out)."""
        if self.lockstep and self._barrier is not None:
            self._answer(self._barrier)
            self._answered = self._barrier

    def _answer(self, ts1: int) -> None:
        """The lockstep answer for the step requested with ``ts1``: a TIMESYNC response."""
        self._send(M.MAVLink_timesync_message(max(1, int(self._clock() * 1e9)), ts1))

    def _hold_step(self, timeout_s: float = 5.0) -> None:
        """Lockstep: make sure a step is open (requested, not yet answered) so that what we
        send now is handled at a deterministic simulated time, before the step advances."""
        if not self.lockstep or self._barrier is None:
            return
        deadline = self._clock() + timeout_s
        while self._barrier == self._answered:
            if self._clock() > deadline:
                raise LinkError(f"lockstep: no step request for {timeout_s:g} s")
            self.poll(0.05)

    @property
    def step_time_ms(self) -> int:
        """The autopilot time of the current step [ms]."""
        if self.lockstep and self._barrier is not None:
            return self._barrier // 1_000_000
        return round(max(self._tel.t_pos, self._tel.t_att, 0.0) * 1000)

    # --- commands -----------------------------------------------------------------------

    def _tries(self) -> tuple[int, float]:
        """How often and how far apart [s wall] a request is sent until it is answered."""
        if self.lockstep:
            return LOCKSTEP_COMMAND_TRIES, LOCKSTEP_COMMAND_TIMEOUT_S
        return COMMAND_RETRIES, COMMAND_TIMEOUT_S

    def send_command(self, command: int, params: list[float]) -> int | None:
        """COMMAND_LONG with unused params NaN; returns MAV_RESULT, or None when no ACK came
        (3 tries 0.5 s apart; in lockstep 8 tries 0.1 s apart). ``confirmation`` counts the
        retries, as the MAVLink command protocol asks.

        The wait polls the socket, so a lockstep step request arriving meanwhile is kept.
        """
        p = [float(x) for x in params] + [math.nan] * (7 - len(params))
        self._hold_step()
        tries, timeout_s = self._tries()
        for attempt in range(tries):
            self._acks.pop(command, None)
            self._send(
                M.MAVLink_command_long_message(
                    AUTOPILOT_SYSTEM, AUTOPILOT_COMPONENT, command, min(attempt, 255), *p
                )
            )
            deadline = self._clock() + timeout_s
            while self._clock() < deadline:
                self.poll(0.01)
                if command in self._acks:
                    return self._acks.pop(command)
        return None

    def arm(self) -> bool:
        return self.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1]) == MAV_RESULT_ACCEPTED

    def disarm(self) -> bool:
        return self.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, [0]) == MAV_RESULT_ACCEPTED

    def takeoff(self, altitude_m: float = math.nan) -> bool:
        """NAV_TAKEOFF to ``altitude_m`` above home (NaN: the autopilot's default)."""
        result = self.send_command(M.MAV_CMD_NAV_TAKEOFF, [math.nan] * 6 + [altitude_m])
        return result == MAV_RESULT_ACCEPTED

    def land(self) -> bool:
        return self.send_command(M.MAV_CMD_NAV_LAND, []) == MAV_RESULT_ACCEPTED

    def set_mode(self, name: str) -> bool:
        """DO_SET_MODE to a PX4 mode by name (see ``PX4_MODES``)."""
        if name not in PX4_MODES:
            raise ValueError(f"mode {name!r}: allowed {sorted(PX4_MODES)}")
        main, sub = PX4_MODES[name]
        custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return self.send_command(M.MAV_CMD_DO_SET_MODE, [custom, main, sub]) == MAV_RESULT_ACCEPTED

    def request_mode_nowait(self, name: str) -> None:
        """Send DO_SET_MODE once without waiting for the ACK (for failsafes on a dead link)."""
        main, sub = PX4_MODES[name]
        custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        p = [float(custom), float(main), float(sub)] + [math.nan] * 4
        self._send(
            M.MAVLink_command_long_message(
                AUTOPILOT_SYSTEM, AUTOPILOT_COMPONENT, M.MAV_CMD_DO_SET_MODE, 0, *p
            )
        )

    def set_param(self, name: str, value: float, timeout_s: float = 2.0) -> float | None:
        """PARAM_SET and wait for the PARAM_VALUE echo; returns the value the autopilot holds,
        or None without an echo (3 tries over ``timeout_s``; lockstep: 8 tries 0.1 s apart)."""
        self._hold_step()
        self._params.pop(name, None)
        tries, wait_s = self._tries()
        if not self.lockstep:
            wait_s = timeout_s / tries
        for _attempt in range(tries):
            self._send(
                M.MAVLink_param_set_message(
                    AUTOPILOT_SYSTEM,
                    AUTOPILOT_COMPONENT,
                    name.encode(),
                    float(value),
                    M.MAV_PARAM_TYPE_REAL32,
                )
            )
            deadline = self._clock() + wait_s
            while self._clock() < deadline:
                self.poll(0.01)
                if name in self._params:
                    return self._params[name]
        return None

    def get_param(self, name: str, timeout_s: float = 1.0) -> float | None:
        """PARAM_REQUEST_READ by name; the value, or None if the autopilot has no such param."""
        self._hold_step()
        self._params.pop(name, None)
        tries, wait_s = self._tries()
        if not self.lockstep:
            wait_s = timeout_s / tries
        for _attempt in range(tries):
            self._send(
                M.MAVLink_param_request_read_message(
                    AUTOPILOT_SYSTEM, AUTOPILOT_COMPONENT, name.encode(), -1
                )
            )
            deadline = self._clock() + wait_s
            while self._clock() < deadline:
                self.poll(0.01)
                if name in self._params:
                    return self._params[name]
        return None

    # --- setpoints ----------------------------------------------------------------------

    def send_attitude(self, u: np.ndarray, voltage: float, yaw: float) -> float | None:
        """Send ``u = [phi_d, theta_d, psidot_d, T_d]`` as SET_ATTITUDE_TARGET.

        The quaternion carries (phi_d, theta_d) at the current yaw ``yaw`` [rad]; the yaw rate
        goes in ``body_yaw_rate`` (FRD z is down: ``-psidot_d``); thrust is eq. 1-11 at the
        measured ``voltage`` [V], clamped to 0..1. A non-finite input is refused before the
        wire (counted, returns None); otherwise returns the normalised thrust sent.
        """
        u = np.asarray(u, dtype=float)
        if u.shape != (4,) or not np.all(np.isfinite(u)) or not math.isfinite(yaw):
            self.stats.setpoints_refused += 1
            log.warning("setpoint refused before the wire: u = %s, yaw = %s", u, yaw)
            return None
        try:
            t_c = thrust_command(self.thrust, float(u[3]), voltage)
        except ValueError:
            self.stats.setpoints_refused += 1
            return None
        q = frames.q_ned_frd_from_euler(float(u[0]), float(u[1]), yaw)
        self._send(
            M.MAVLink_set_attitude_target_message(
                self.step_time_ms & 0xFFFFFFFF,
                AUTOPILOT_SYSTEM,
                AUTOPILOT_COMPONENT,
                TYPE_MASK_ATTITUDE_YAWRATE_THRUST,
                [float(c) for c in q],
                0.0,
                0.0,
                -float(u[2]),
                t_c,
            )
        )
        self.stats.setpoints_sent += 1
        return t_c


def _text(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    return str(raw).rstrip("\x00")


def _mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    for name, value in PX4_MODES.items():
        if value == (main, sub):
            return name
    return f"PX4({main},{sub})"


__all__ = [
    "LinkError",
    "LinkStats",
    "MavlinkLink",
    "SigningKeyError",
    "load_signing_key",
]
