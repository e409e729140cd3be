"""The companion's MAVLink link: the only companion module that touches pymavlink.

Three layers (as crazyflie-lib has them): :mod:`companion.link.transport` (the UDP socket and
the signed MAVLink 2 codec), :mod:`companion.link.telemetry` (who the autopilot is and what it
reports, in ENU/FLU) and this module, the services: commands and parameters under one
request/retry policy, the lockstep barrier and the setpoint stream.

Commands: COMMAND_LONG with unused params NaN, retried as MAVSDK does (3 tries 0.5 s apart);
in lockstep 8 tries 0.1 s apart, inside the emulator's 1 s lockstep timeout even over a lossy
link. An ACK is not a state change: PX4 acknowledges arming and mode commands before its next
HEARTBEAT shows them, so the flight phases confirm by HEARTBEAT (:mod:`companion.flight.mission`).

Setpoints: SET_ATTITUDE_TARGET from ``u = [phi_d, theta_d, psidot_d, T_d]`` through the
identified thrust map with the measured voltage. Nothing here is emulator-specific except the
lockstep answer (a TIMESYNC response, which a real PX4 treats as time synchronisation). Against
a real-time autopilot the control period is paced by the autopilot's clock (``time_boot_ms``),
so a PX4 SITL run faster than real time (``PX4_SIM_SPEED_FACTOR``) is flown at its own speed.

Lockstep over a lossy link: when the emulator repeats the request of a step already answered
(the answer was lost), the link answers it again; an older request is ignored. The emulator
repeats a request every 10 ms of wall time while it waits, so a step that takes the companion
longer leaves repeats in the socket that crossed the answer on the wire: a repeat read within
``ANSWER_GUARD_S`` (20 ms) of the answer is not answered again (a lost answer then costs at
most one more repeat interval; a busy machine no longer doubles the handshake traffic).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.config import ThrustParams
from companion.link import frames, params
from companion.link.telemetry import DIGESTED_IDS, PX4_MODES, AutopilotTelemetry, Home
from companion.link.thrust import thrust_command
from companion.link.transport import (
    LinkError,
    LinkStats,
    MavCodec,
    SigningKeyError,
    UdpTransport,
    load_signing_key,
)
from companion.state import VehicleState

log = logging.getLogger(__name__)
M = mavlink
T = TypeVar("T")

AUTOPILOT_COMPONENT = 1
TYPE_MASK_ATTITUDE_YAWRATE_THRUST = 1 | 2  # ignore body roll and pitch rates
MAV_RESULT_ACCEPTED = 0
ANSWER_GUARD_S = 0.02  # [s wall] a repeated step request this soon after the answer crossed it
STREAM_INTERVAL_US = 20_000  # LOCAL_POSITION_NED and ATTITUDE_QUATERNION at 50 Hz
DECODED_IDS = DIGESTED_IDS | {
    M.MAVLINK_MSG_ID_COMMAND_ACK,
    M.MAVLINK_MSG_ID_PARAM_VALUE,
    M.MAVLINK_MSG_ID_TIMESYNC,
}
"""What the link decodes; valid frames of other messages are counted and skipped."""


@dataclass(frozen=True, slots=True)
class RequestPolicy:
    """How often and how far apart [s wall] a request is sent until it is answered."""

    tries: int
    timeout_s: float


REAL_TIME_POLICY = RequestPolicy(tries=3, timeout_s=0.5)  # as MAVSDK
LOCKSTEP_POLICY = RequestPolicy(tries=8, timeout_s=0.1)


class MavlinkLink:
    """A link to one PX4-style autopilot. ``open()`` makes the socket; the constructor doesn't.

    ``target_system``: the autopilot's system id, or None to lock on to the first autopilot
    that heartbeats (:mod:`companion.link.telemetry`).
    """

    def __init__(
        self,
        url: str,
        thrust: ThrustParams,
        *,
        lockstep: bool = False,
        control_period_s: float = 0.05,
        stale_timeout_s: float = 0.3,
        signing_key: bytes | None = None,
        target_system: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stats = LinkStats()
        self.transport = UdpTransport(url, self.stats)
        self._signing_key = signing_key
        self.codec = MavCodec(self.stats, signing_key, DECODED_IDS)
        self.telemetry = AutopilotTelemetry(self.stats, target_system=target_system)
        self._clock = clock
        self.thrust = thrust
        self.lockstep = lockstep
        self.control_period_s = control_period_s
        self.stale_timeout_s = stale_timeout_s
        self._acks: dict[int, int] = {}
        self._params: dict[str, tuple[float, int]] = {}
        self._barrier: int | None = None
        self._answered: int | None = None
        self._answered_at = -math.inf
        self._next_tick: float | None = None

    # --- socket -------------------------------------------------------------------------

    def open(self) -> None:
        """Create the socket and, for udpout, greet the autopilot with a HEARTBEAT."""
        self.transport.open()
        self.codec = MavCodec(self.stats, self._signing_key, DECODED_IDS)  # a fresh signing stream
        if self.transport.peer is not None:
            self._send_heartbeat()

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self.transport.close()

    def __enter__(self) -> MavlinkLink:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The (host, port) the link's socket is bound to, once open."""
        return self.transport.local_address

    @property
    def target_system(self) -> int | None:
        """The autopilot's system id (None until its first HEARTBEAT)."""
        return self.telemetry.target_system

    @property
    def statustexts(self) -> deque[tuple[int, str]]:
        """STATUSTEXT (severity, text) of the autopilot not yet taken by the flight loop."""
        return self.telemetry.statustexts

    @property
    def new_samples(self) -> deque[VehicleState]:
        """Every complete state reported since the flight loop last took them."""
        return self.telemetry.new_samples

    @property
    def home(self) -> Home | None:
        return self.telemetry.home

    @property
    def autopilot_version(self) -> str | None:
        """The flight software, from AUTOPILOT_VERSION (e.g. ``PX4 1.16.0 dev (git ...)``)."""
        return self.telemetry.version

    def _send(self, msg: mavlink.MAVLink_message) -> None:
        if self.transport.is_open and self.transport.peer is not None:
            self.transport.send(self.codec.pack(msg))

    def _send_heartbeat(self) -> None:
        self._send(
            M.MAVLink_heartbeat_message(
                M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3
            )
        )

    # --- receiving ----------------------------------------------------------------------

    def poll(self, timeout_s: float) -> None:
        """Receive and digest everything that arrives within ``timeout_s`` [s wall]."""
        for data in self.transport.receive(timeout_s):
            for msg in self.codec.parse(data):
                if self.telemetry.accepts(msg):
                    self._digest(msg)

    def _digest(self, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            if msg.target_system in (0, self.codec.mav.srcSystem):
                self._acks[msg.command] = msg.result
        elif kind == "PARAM_VALUE":
            name = _text(msg.param_id)
            self._params[name] = (params.decode(msg.param_value, msg.param_type), msg.param_type)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0 and self.lockstep:
                self._on_step_request(int(msg.ts1))
        else:
            self.telemetry.digest(msg, self._clock())

    def _on_step_request(self, ts1: int) -> None:
        if self._barrier is not None and ts1 < self._barrier:
            return  # a late or duplicated request of an older step
        if ts1 == self._answered and self._clock() - self._answered_at >= ANSWER_GUARD_S:
            self._answer(ts1)  # repeated: our answer was lost, say it again
            self.stats.answers_resent += 1
        self._barrier = ts1

    @property
    def state(self) -> VehicleState | None:
        """The latest complete state, or None before position, attitude and voltage arrived."""
        return self.telemetry.state() if self.telemetry.complete else None

    def stale(self) -> bool:
        """True when no position or attitude arrived for ``stale_timeout_s`` of wall time."""
        return self._clock() - self.telemetry.last_rx_wall > self.stale_timeout_s

    def set_height_datum(self) -> float:
        """Measure heights from here on from the current local z; returns it [m, ENU]."""
        return self.telemetry.set_height_datum()

    # --- connecting, stepping -----------------------------------------------------------

    def connect(self, timeout_s: float = 15.0) -> VehicleState:
        """Wait for the autopilot and a complete state; ask for 50 Hz position and attitude,
        the flight software version and the home position."""
        deadline = self._clock() + timeout_s
        last_greeting = -math.inf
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
                    self.send_command(M.MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, STREAM_INTERVAL_US])
                self.request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
                self.request_message(M.MAVLINK_MSG_ID_HOME_POSITION)
                return state
        heard = (
            f"heard system {self.target_system} but no complete state"
            if self.target_system is not None
            else "no autopilot answered"
        )
        raise LinkError(f"{heard} on {self.transport.url} within {timeout_s:g} s")

    def wait_step(self, timeout_s: float = 5.0) -> VehicleState:
        """Block until the next control step and return the state to act on.

        Lockstep: until the emulator's TIMESYNC request for the next step arrives. Real time:
        until the autopilot's clock (``time_boot_ms`` of its telemetry) reaches the next
        multiple of the control period. Raises LinkError if the autopilot goes silent for
        ``timeout_s`` [s wall] or its telemetry is stale.
        """
        deadline = self._clock() + timeout_s
        if self.lockstep:
            while self._barrier is None or self._barrier == self._answered:
                if self._clock() > deadline:
                    raise LinkError(f"lockstep: no step request for {timeout_s:g} s")
                self.poll(0.05)
        else:
            self.poll(0.0)
            tel = self.telemetry
            tick = tel.t if self._next_tick is None else self._next_tick
            while tel.t < tick - 1e-6:
                if self._clock() > deadline:
                    raise LinkError(f"no telemetry for {timeout_s:g} s")
                self.poll(min(0.01, self.control_period_s))
            # the next tick on the autopilot's clock; never more than one period behind it
            self._next_tick = max(tick + self.control_period_s, tel.t)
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
        now = self._clock()
        self._answered_at = now
        self._send(M.MAVLink_timesync_message(max(1, int(now * 1e9)), ts1))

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
        return round(max(self.telemetry.t, 0.0) * 1000)

    # --- requests -----------------------------------------------------------------------

    @property
    def policy(self) -> RequestPolicy:
        return LOCKSTEP_POLICY if self.lockstep else REAL_TIME_POLICY

    def _request(
        self,
        send: Callable[[int], None],
        answer: Callable[[], T | None],
        policy: RequestPolicy | None = None,
    ) -> T | None:
        """Send (attempt number given) until ``answer()`` is not None, per the policy.

        The wait polls the socket, so a lockstep step request arriving meanwhile is kept.
        """
        self._hold_step()
        policy = policy or self.policy
        for attempt in range(policy.tries):
            send(attempt)
            deadline = self._clock() + policy.timeout_s
            while self._clock() < deadline:
                self.poll(0.01)
                result = answer()
                if result is not None:
                    return result
        return None

    def _target(self) -> int:
        if self.target_system is None:
            raise LinkError("no autopilot heartbeat yet: connect() first")
        return self.target_system

    def send_command(self, command: int, params_: list[float]) -> int | None:
        """COMMAND_LONG with unused params NaN; returns MAV_RESULT, or None when no ACK came.
        ``confirmation`` counts the retries, as the MAVLink command protocol asks."""
        p = [float(x) for x in params_] + [math.nan] * (7 - len(params_))
        target = self._target()

        def send(attempt: int) -> None:
            if attempt == 0:
                self._acks.pop(command, None)
            self._send(
                M.MAVLink_command_long_message(
                    target, AUTOPILOT_COMPONENT, command, min(attempt, 255), *p
                )
            )

        return self._request(send, lambda: self._acks.pop(command, None))

    def request_message(self, msg_id: int) -> bool:
        """MAV_CMD_REQUEST_MESSAGE: True if the autopilot accepted to send ``msg_id`` once."""
        return self.send_command(M.MAV_CMD_REQUEST_MESSAGE, [msg_id]) == MAV_RESULT_ACCEPTED

    def arm(self) -> bool:
        """ARM_DISARM(1) accepted (the HEARTBEAT confirms it later)."""
        return self.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1]) == MAV_RESULT_ACCEPTED

    def disarm(self) -> bool:
        return self.send_command(M.MAV_CMD_COMPONENT_ARM_DISARM, [0]) == MAV_RESULT_ACCEPTED

    def takeoff(self, altitude_amsl_m: float = math.nan) -> bool:
        """NAV_TAKEOFF to ``altitude_amsl_m`` [m above mean sea level, PX4's definition of
        param 7]; NaN: the autopilot's MIS_TAKEOFF_ALT above home."""
        result = self.send_command(M.MAV_CMD_NAV_TAKEOFF, [math.nan] * 6 + [altitude_amsl_m])
        return result == MAV_RESULT_ACCEPTED

    def land(self) -> bool:
        return self.send_command(M.MAV_CMD_NAV_LAND, []) == MAV_RESULT_ACCEPTED

    def set_mode(self, name: str) -> bool:
        """DO_SET_MODE to a PX4 mode by name (see ``PX4_MODES``); True if accepted."""
        main, sub = _mode(name)
        custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return self.send_command(M.MAV_CMD_DO_SET_MODE, [custom, main, sub]) == MAV_RESULT_ACCEPTED

    def request_mode_nowait(self, name: str) -> None:
        """Send DO_SET_MODE once without waiting for the ACK (for failsafes on a dead link)."""
        main, sub = _mode(name)
        custom = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        p = [float(custom), float(main), float(sub)] + [math.nan] * 4
        if self.target_system is not None:
            self._send(
                M.MAVLink_command_long_message(
                    self.target_system, AUTOPILOT_COMPONENT, M.MAV_CMD_DO_SET_MODE, 0, *p
                )
            )

    def get_param(self, name: str, timeout_s: float = 1.0) -> float | None:
        """PARAM_REQUEST_READ by name; the value (integers decoded), or None if the autopilot
        has no such parameter (3 tries over ``timeout_s``; lockstep: 8 tries 0.1 s apart)."""
        target = self._target()

        def send(attempt: int) -> None:
            if attempt == 0:
                self._params.pop(name, None)
            self._send(
                M.MAVLink_param_request_read_message(target, AUTOPILOT_COMPONENT, name.encode(), -1)
            )

        found = self._request(send, lambda: self._params.get(name), self._param_policy(timeout_s))
        return None if found is None else found[0]

    def set_param(self, name: str, value: float, timeout_s: float = 2.0) -> float | None:
        """PARAM_SET (in the parameter's own type, read first) and wait for the PARAM_VALUE
        echo; returns the value the autopilot holds, or None without an echo."""
        known = self._params.get(name)
        if known is None and self.get_param(name, timeout_s / 2) is not None:
            known = self._params.get(name)
        param_type = known[1] if known is not None else M.MAV_PARAM_TYPE_REAL32
        wire = params.encode(value, param_type)
        target = self._target()

        def send(attempt: int) -> None:
            if attempt == 0:
                self._params.pop(name, None)
            self._send(
                M.MAVLink_param_set_message(
                    target, AUTOPILOT_COMPONENT, name.encode(), wire, param_type
                )
            )

        found = self._request(send, lambda: self._params.get(name), self._param_policy(timeout_s))
        return None if found is None else found[0]

    def _param_policy(self, timeout_s: float) -> RequestPolicy:
        if self.lockstep:
            return LOCKSTEP_POLICY
        return RequestPolicy(REAL_TIME_POLICY.tries, timeout_s / REAL_TIME_POLICY.tries)

    # --- setpoints ----------------------------------------------------------------------

    def send_attitude(self, u: np.ndarray, voltage: float, yaw: float) -> float | None:
        """Send ``u = [phi_d, theta_d, psidot_d, T_d]`` as SET_ATTITUDE_TARGET.

        The quaternion carries (phi_d, theta_d) at the heading setpoint ``yaw`` [rad, ENU]
        (PX4 tracks it: :mod:`companion.flight.heading`); the yaw rate goes in
        ``body_yaw_rate`` as its feed-forward (FRD z is down: ``-psidot_d``); thrust is eq.
        1-11 at the measured ``voltage`` [V], clamped to 0..1. A non-finite input is refused
        before the wire (counted, returns None); otherwise returns the normalised thrust sent.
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
        if self.target_system is None:
            return None
        q = frames.q_ned_frd_from_euler(float(u[0]), float(u[1]), yaw)
        self._send(
            M.MAVLink_set_attitude_target_message(
                self.step_time_ms & 0xFFFFFFFF,
                self.target_system,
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


def _mode(name: str) -> tuple[int, int]:
    if name not in PX4_MODES:
        raise ValueError(f"mode {name!r}: allowed {sorted(PX4_MODES)}")
    return PX4_MODES[name]


def _text(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    return str(raw).rstrip("\x00")


__all__ = [
    "LinkError",
    "LinkStats",
    "MavlinkLink",
    "RequestPolicy",
    "SigningKeyError",
    "load_signing_key",
]
