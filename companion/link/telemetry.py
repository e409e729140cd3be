"""The link's protocol layer for what the autopilot reports: who it is and where it is.

Discovery: the link locks on to the first system that sends a HEARTBEAT from component 1
(MAV_COMP_ID_AUTOPILOT1) with a real autopilot type (not MAV_AUTOPILOT_INVALID), whatever its
system id (PX4 SITL instance N heartbeats as system N + 1), or to ``target_system`` when given.
Frames from any other system or component are counted as ``ignored``.

State: ENU/FLU from LOCAL_POSITION_NED and ATTITUDE_QUATERNION (time from their
``time_boot_ms``), the battery voltage and state of charge from SYS_STATUS, armed and mode
from HEARTBEAT (the only confirmation of arming and mode changes: PX4 acknowledges a command
before its next HEARTBEAT shows the change), landed from EXTENDED_SYS_STATE, home from
HOME_POSITION, the flight software from AUTOPILOT_VERSION. Heights are measured from a datum
(the local z at arming, :meth:`AutopilotTelemetry.set_height_datum`), because PX4's local z
drifts by tenths of a metre on the ground.

Samples (``new_samples``, what the recordings hold): one each time both a position and an
attitude have arrived since the last sample, so that the two belong to the same instant when
the autopilot sends them together, stamped with the later of their times.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from companion.link import frames
from companion.link.transport import LinkStats
from companion.state import VehicleState

M = mavlink
AUTOPILOT_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1
PX4_MODES = {  # name -> (main, sub), PX4 px4_custom_mode.h
    "POSCTL": (3, 0),
    "AUTO_MISSION": (4, 4),
    "AUTO_TAKEOFF": (4, 2),
    "AUTO_LOITER": (4, 3),
    "AUTO_RTL": (4, 5),
    "AUTO_LAND": (4, 6),
    "OFFBOARD": (6, 0),
}
PX4_VERSION_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}
# MAV_LANDED_STATE: UNDEFINED 0, ON_GROUND 1, IN_AIR 2, TAKEOFF 3, LANDING 4
LANDED_STATES = {1: True, 2: False, 3: False, 4: False}


@dataclass(frozen=True, slots=True)
class Home:
    """The autopilot's home: altitude AMSL [m] and local NED position [m]."""

    altitude_amsl_m: float
    p_ned: tuple[float, float, float]


def mode_name(custom_mode: int) -> str:
    """A PX4 ``custom_mode`` as a mode name of :data:`PX4_MODES` (or ``PX4(main,sub)``)."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    for name, value in PX4_MODES.items():
        if value == (main, sub):
            return name
    return f"PX4({main},{sub})"


def px4_version_string(msg: mavlink.MAVLink_message) -> str:
    """AUTOPILOT_VERSION as PX4 prints it: ``PX4 1.16.0 dev (git b67c65bf)``."""
    v = int(msg.flight_sw_version)
    major, minor, patch, kind = (v >> 24) & 0xFF, (v >> 16) & 0xFF, (v >> 8) & 0xFF, v & 0xFF
    text = f"{major}.{minor}.{patch} {PX4_VERSION_TYPES.get(kind, str(kind))}"
    custom = bytes(int(b) & 0xFF for b in msg.flight_custom_version)
    git = custom[::-1].rstrip(b"\x00").hex()[:8]  # PX4 stores the hash's first bytes reversed
    return f"PX4 {text}" + (f" (git {git})" if git else "")


@dataclass
class AutopilotTelemetry:
    """The latest report of one autopilot (see the module docstring)."""

    stats: LinkStats
    target_system: int | None = None
    t_pos: float = -1.0
    t_att: float = -1.0
    p_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_enu: np.ndarray = field(default_factory=lambda: np.zeros(3))
    euler: np.ndarray = field(default_factory=lambda: np.zeros(3))
    voltage: float = math.nan
    battery_remaining_pct: float = math.nan
    armed: bool = False
    mode: str = "UNKNOWN"
    landed: bool = True
    heartbeats: int = 0
    home: Home | None = None
    version: str | None = None
    height_datum_m: float = 0.0
    thrust_setpoint: float = math.nan
    last_rx_wall: float = -math.inf
    statustexts: deque[tuple[int, str]] = field(default_factory=lambda: deque(maxlen=200))
    new_samples: deque[VehicleState] = field(default_factory=lambda: deque(maxlen=100))
    _fresh: set[str] = field(default_factory=set)
    """Which of "position" and "attitude" arrived since the last sample."""

    def accepts(self, msg: mavlink.MAVLink_message) -> bool:
        """True for frames of the autopilot; locks on to the first autopilot HEARTBEAT."""
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        if (
            self.target_system is None
            and component == AUTOPILOT_COMPONENT
            and msg.get_type() == "HEARTBEAT"
            and msg.autopilot != M.MAV_AUTOPILOT_INVALID
        ):
            self.target_system = system
        if system != self.target_system or component != AUTOPILOT_COMPONENT:
            self.stats.ignored += 1
            return False
        return True

    def digest(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        """Take one message of the autopilot into the state."""
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        if handler is not None:
            handler(self, msg, wall_now)

    # --- handlers -----------------------------------------------------------------------

    def _local_position(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        p = np.array([msg.x, msg.y, msg.z], dtype=float)
        v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        if np.all(np.isfinite(p)) and np.all(np.isfinite(v)):
            self.p_enu, self.v_enu = frames.ned_to_enu(p), frames.ned_to_enu(v)
            self.t_pos = msg.time_boot_ms / 1000.0
            self.last_rx_wall = wall_now
            self._arrived("position")
        else:
            self.stats.reject("non-finite telemetry")

    def _attitude_quaternion(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
        norm = float(np.linalg.norm(q))
        if np.all(np.isfinite(q)) and abs(norm - 1.0) < 0.01:
            self.euler = frames.euler_from_q_ned_frd(q)
            self.t_att = msg.time_boot_ms / 1000.0
            self.last_rx_wall = wall_now
            self._arrived("attitude")
        else:
            self.stats.reject("non-finite telemetry")

    def _arrived(self, part: str) -> None:
        """A sample once both position and attitude are new since the last one: a sample taken
        at every attitude paired it with the position of the stream period before (the
        emulator sends both at each step, attitude first; PX4 stamps them apart)."""
        self._fresh.add(part)
        if len(self._fresh) == 2 and self.complete:
            self.new_samples.append(self.state())
            self._fresh.clear()

    def _sys_status(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        if 0 < msg.voltage_battery < 65535:
            self.voltage = msg.voltage_battery / 1000.0
        if 0 <= msg.battery_remaining <= 100:  # -1: unknown
            self.battery_remaining_pct = float(msg.battery_remaining)

    def _heartbeat(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        if msg.autopilot == M.MAV_AUTOPILOT_INVALID:
            return
        self.heartbeats += 1
        self.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        self.mode = mode_name(msg.custom_mode)

    def _extended_sys_state(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        landed = LANDED_STATES.get(int(msg.landed_state))
        if landed is not None:  # UNDEFINED says nothing: keep the last known state
            self.landed = landed

    def _home_position(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        self.home = Home(msg.altitude / 1000.0, (float(msg.x), float(msg.y), float(msg.z)))

    def _autopilot_version(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        self.version = px4_version_string(msg)

    def _attitude_target(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        if math.isfinite(msg.thrust):
            self.thrust_setpoint = float(msg.thrust)

    def _statustext(self, msg: mavlink.MAVLink_message, wall_now: float) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        self.statustexts.append((msg.severity, text.rstrip("\x00")))

    # --- the state ----------------------------------------------------------------------

    @property
    def complete(self) -> bool:
        """Position, attitude and voltage have all arrived."""
        return self.t_pos >= 0 and self.t_att >= 0 and math.isfinite(self.voltage)

    @property
    def t(self) -> float:
        """The autopilot time of the latest position or attitude [s since boot]."""
        return max(self.t_pos, self.t_att)

    def set_height_datum(self) -> float:
        """Measure heights from the current local z from now on; returns that z [m, ENU]."""
        self.height_datum_m = float(self.p_enu[2])
        return self.height_datum_m

    def state(self) -> VehicleState:
        """The latest report as a VehicleState, z from the height datum."""
        p = self.p_enu.copy()
        p[2] -= self.height_datum_m
        return VehicleState(
            t=self.t,
            p_enu=p,
            v_enu=self.v_enu.copy(),
            euler=self.euler.copy(),
            voltage=self.voltage,
            armed=self.armed,
            mode=self.mode,
            landed=self.landed,
        )


_HANDLERS = {
    "LOCAL_POSITION_NED": AutopilotTelemetry._local_position,
    "ATTITUDE_QUATERNION": AutopilotTelemetry._attitude_quaternion,
    "SYS_STATUS": AutopilotTelemetry._sys_status,
    "HEARTBEAT": AutopilotTelemetry._heartbeat,
    "EXTENDED_SYS_STATE": AutopilotTelemetry._extended_sys_state,
    "HOME_POSITION": AutopilotTelemetry._home_position,
    "AUTOPILOT_VERSION": AutopilotTelemetry._autopilot_version,
    "ATTITUDE_TARGET": AutopilotTelemetry._attitude_target,
    "STATUSTEXT": AutopilotTelemetry._statustext,
}
DIGESTED_IDS = frozenset(getattr(M, f"MAVLINK_MSG_ID_{name}") for name in _HANDLERS)
"""The message ids :meth:`AutopilotTelemetry.digest` takes (HEARTBEAT among them)."""
