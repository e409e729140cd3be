"""The emulator's MAVLink protocol: what PX4 answers and streams, as MAVSDK and pymavlink expect.

- HEARTBEAT at 1 Hz from the system id (default 1; PX4 instance N is N + 1) / component 1,
  autopilot PX4 (12), type quadrotor (2), PX4's base_mode flags and ``custom_mode``. No extra
  heartbeat on a change: the COMMAND_ACK comes first, the next 1 Hz heartbeat shows it (PX4).
- COMMAND_LONG / COMMAND_INT: ARM_DISARM (400), DO_SET_MODE (176), NAV_TAKEOFF (22),
  NAV_LAND (21), REQUEST_MESSAGE (512), SET_MESSAGE_INTERVAL (511),
  REQUEST_AUTOPILOT_CAPABILITIES (520); anything else is UNSUPPORTED. Every command is
  answered with COMMAND_ACK addressed to the sender; NaN params mean "unused". NAV_TAKEOFF's
  param 7 is an altitude AMSL (NaN: MIS_TAKEOFF_ALT), as on PX4.
  REQUEST_MESSAGE serves every streamed message plus AUTOPILOT_VERSION and GPS_GLOBAL_ORIGIN.
- SET_ATTITUDE_TARGET per type_mask (quaternion NED->FRD, body yaw rate, thrust 0..1). A
  setpoint with a non-finite or out-of-range value, or one that ignores attitude, yaw rate and
  thrust alike (it carries nothing, so it must not keep the offboard stream alive), is dropped
  and counted (:data:`INVALID_SETPOINT`, :data:`EMPTY_SETPOINT`).
- PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET for the SIM_ and a few PX4 parameters.
- TIMESYNC: requests (tc1 = 0) are answered as PX4 does; responses close a lockstep step
  (see ``sim_autopilot.runtime``).
- Streams at PX4-like default rates, changeable with SET_MESSAGE_INTERVAL; intervals are
  rounded to whole physics steps so that lockstep runs are exact.
- Every STATUSTEXT also goes to ``on_event(t, severity, text)`` if set (the truth recording).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.autopilot.commander import (
    Commander,
    EstimatedState,
    Result,
    Severity,
)
from sim_autopilot.autopilot.modes import Mode
from sim_autopilot.mavlink import wire
from sim_autopilot.mavlink.transport import Client, UdpTransport
from sim_autopilot.physics import frames
from sim_autopilot.physics.vehicle import TruthState, TruthVehicle

log = logging.getLogger(__name__)

M = mavlink
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MODE_FLAG_CUSTOM = 1
SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
)
PREARM_CHECK = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0, official
INVALID_SETPOINT = "invalid setpoint values"
EMPTY_SETPOINT = "setpoint carries nothing"
_IGNORE_ALL = wire.IGNORE_ATTITUDE | wire.IGNORE_YAW_RATE | wire.IGNORE_THRUST

# Default stream rates [Hz] (PX4's "onboard" MAVLink mode, DESIGN.md).
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}


@dataclass
class Param:
    """One parameter exposed over the PARAM protocol (all REAL32)."""

    name: str
    get: Callable[[], float]
    set: Callable[[float], None] | None
    lo: float
    hi: float


class MavlinkServer:
    """Dispatches incoming messages and produces the streams for one emulated vehicle."""

    def __init__(
        self,
        transport: UdpTransport,
        vehicle: TruthVehicle,
        commander: Commander,
        steps_per_s: int,
        lockstep: bool,
    ) -> None:
        self.transport = transport
        self.vehicle = vehicle
        self.commander = commander
        self.steps_per_s = steps_per_s
        self.lockstep = lockstep
        self.system_id = transport.system_id
        self.step = 0
        self.estimate: TruthState = vehicle.measured()
        self.periods: dict[int, int] = {
            msg_id: self._period_steps(rate) for msg_id, rate in DEFAULT_RATES_HZ.items()
        }
        self.barrier_ts: int | None = None
        self.barrier_answered = False
        self.rejected_setpoints = 0
        self.on_event: Callable[[float, int, str], None] | None = None
        self.params = self._make_params()
        self._builders: dict[int, Callable[[], mavlink.MAVLink_message]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
            M.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            M.MAVLINK_MSG_ID_ATTITUDE_TARGET: self._attitude_target,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._gps_global_origin,
        }

    # --- time ---------------------------------------------------------------------------

    @property
    def t(self) -> float:
        """Simulated time since boot [s]."""
        return self.step / self.steps_per_s

    @property
    def time_boot_ms(self) -> int:
        return (self.step * 1000) // self.steps_per_s

    @property
    def time_usec(self) -> int:
        return (self.step * 1_000_000) // self.steps_per_s

    def _period_steps(self, rate_hz: float) -> int:
        return max(1, round(self.steps_per_s / rate_hz))

    # --- state --------------------------------------------------------------------------

    def estimated(self) -> EstimatedState:
        """The commander's view of the latest estimate."""
        s = self.estimate
        return EstimatedState(
            p=(s.p_enu[0], s.p_enu[1], s.p_enu[2]),
            v=(s.v_enu[0], s.v_enu[1], s.v_enu[2]),
            roll=s.roll,
            pitch=s.pitch,
            yaw=s.yaw,
            voltage=s.voltage,
            soc=s.soc,
            landed=s.landed,
            hover_scale=self.vehicle.total_mass / self.vehicle.cfg.body.mass,
        )

    def _q_ned_frd(self) -> tuple[float, float, float, float]:
        s = self.estimate
        return frames.euler_to_q_ned_frd(s.roll, s.pitch, s.yaw)

    def _rates_frd(self) -> tuple[float, float, float]:
        p, q, r = self.estimate.rates_flu
        return p, -q, -r

    # --- streams ------------------------------------------------------------------------

    def send_due_streams(self) -> None:
        """Send every stream whose interval divides the current step."""
        for msg_id, period in self.periods.items():
            if period > 0 and self.step % period == 0:
                self.transport.send(self._builders[msg_id]())
        self.flush_events()

    def flush_events(self) -> None:
        """Send the commander's queued STATUSTEXT events."""
        events = self.commander.events
        while events:
            severity, text = events.popleft()
            log.info("STATUSTEXT %s", text)
            if self.on_event is not None:
                self.on_event(self.t, severity, text)
            self.transport.send(M.MAVLink_statustext_message(severity, text.encode()[:50]))

    def statustext(self, severity: Severity, text: str) -> None:
        """Queue a STATUSTEXT from the server itself."""
        self.commander.events.append((int(severity), text))

    def _heartbeat(self) -> mavlink.MAVLink_message:
        c = self.commander
        status = M.MAV_STATE_ACTIVE if c.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(
            MAV_TYPE_QUADROTOR,
            MAV_AUTOPILOT_PX4,
            c.mode.base_mode(c.armed),
            c.mode.custom_mode,
            status,
            3,
        )

    def _sys_status(self) -> mavlink.MAVLink_message:
        s = self.estimate
        healthy = SENSORS | (PREARM_CHECK if self._prearm_ok() else 0)
        return M.MAVLink_sys_status_message(
            SENSORS | PREARM_CHECK,
            SENSORS | PREARM_CHECK,
            healthy,
            250,
            round(s.voltage * 1000),
            round(s.current * 100),
            round(s.soc * 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _prearm_ok(self) -> bool:
        s = self.estimate
        return bool(s.landed and s.soc > self.commander.battery.soc_critical)

    def _extended_sys_state(self) -> mavlink.MAVLink_message:
        return M.MAVLink_extended_sys_state_message(0, self.commander.landed_state())

    def _attitude(self) -> mavlink.MAVLink_message:
        roll, pitch, yaw = frames.quat_to_euler_zyx(self._q_ned_frd())
        p, q, r = self._rates_frd()
        return M.MAVLink_attitude_message(self.time_boot_ms, roll, pitch, yaw, p, q, r)

    def _attitude_quaternion(self) -> mavlink.MAVLink_message:
        w, x, y, z = self._q_ned_frd()
        p, q, r = self._rates_frd()
        return M.MAVLink_attitude_quaternion_message(
            self.time_boot_ms, w, x, y, z, p, q, r, [0.0, 0.0, 0.0, 0.0]
        )

    def _local_position(self) -> mavlink.MAVLink_message:
        s = self.estimate
        x, y, z = frames.enu_to_ned(s.p_enu)
        vx, vy, vz = frames.enu_to_ned(s.v_enu)
        return M.MAVLink_local_position_ned_message(self.time_boot_ms, x, y, z, vx, vy, vz)

    def _odometry(self) -> mavlink.MAVLink_message:
        s = self.estimate
        x, y, z = frames.enu_to_ned(s.p_enu)
        q = self._q_ned_frd()
        v_frd = frames.flu_to_frd(wire.rotate_to_body(s.roll, s.pitch, s.yaw, s.v_enu))
        p, qr, r = self._rates_frd()
        nan21 = [math.nan] * 21
        return M.MAVLink_odometry_message(
            self.time_usec,
            M.MAV_FRAME_LOCAL_NED,
            M.MAV_FRAME_BODY_FRD,
            x,
            y,
            z,
            list(q),
            *v_frd,
            p,
            qr,
            r,
            nan21,
            nan21,
            0,
            M.MAV_ESTIMATOR_TYPE_MOCAP,
            100,
        )

    def _global_position(self) -> mavlink.MAVLink_message:
        s = self.estimate
        lat, lon, alt = wire.local_to_global(*s.p_enu)
        vn, ve, vd = frames.enu_to_ned(s.v_enu)
        hdg = round(math.degrees(math.pi / 2 - s.yaw) % 360 * 100)
        return M.MAVLink_global_position_int_message(
            self.time_boot_ms,
            lat,
            lon,
            alt,
            round((s.p_enu[2] - self.commander.home[2]) * 1000),
            round(vn * 100),
            round(ve * 100),
            round(vd * 100),
            hdg,
        )

    def _battery_status(self) -> mavlink.MAVLink_message:
        s = self.estimate
        cells = self.commander.battery.cells
        cell_mv = round(s.voltage * 1000 / cells)
        voltages = [cell_mv] * min(cells, 10) + [65535] * (10 - min(cells, 10))
        used_mah = round((1.0 - s.soc) * self.commander.battery.capacity_Ah * 1000)
        return M.MAVLink_battery_status_message(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            32767,
            voltages,
            round(s.current * 100),
            used_mah,
            -1,
            round(s.soc * 100),
            0,
            0,
            [0, 0, 0, 0],
            0,
            0,
        )

    def _attitude_target(self) -> mavlink.MAVLink_message:
        cmd = self.commander.inner_command
        q = frames.euler_to_q_ned_frd(cmd.roll, cmd.pitch, self.estimate.yaw)
        return M.MAVLink_attitude_target_message(
            self.time_boot_ms,
            wire.IGNORE_ROLL_RATE | wire.IGNORE_PITCH_RATE,
            list(q),
            0.0,
            0.0,
            -cmd.yaw_rate,
            cmd.thrust,
        )

    def _home_position(self) -> mavlink.MAVLink_message:
        # home is where the vehicle armed (PX4), in AMSL and in the local frame (NED)
        c = self.commander
        lat, lon, alt = wire.local_to_global(*c.home)
        x, y, z = frames.enu_to_ned(c.home)
        q = frames.euler_to_q_ned_frd(0.0, 0.0, c.home_yaw)
        return M.MAVLink_home_position_message(
            lat, lon, alt, x, y, z, list(q), 0.0, 0.0, 0.0, self.time_usec
        )

    def _gps_global_origin(self) -> mavlink.MAVLink_message:
        # the origin of LOCAL_POSITION_NED (MAVSDK asks for it by REQUEST_MESSAGE for
        # telemetry.get_gps_global_origin)
        lat, lon, alt = wire.local_to_global(0.0, 0.0, 0.0)
        return M.MAVLink_gps_global_origin_message(lat, lon, alt, self.time_usec)

    def _autopilot_version(self) -> mavlink.MAVLink_message:
        zeros8 = [0] * 8
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES,
            PX4_VERSION,
            0,
            0,
            0,
            zeros8,
            zeros8,
            zeros8,
            0,
            0,
            0x57494E444E4156,  # "WINDNAV"
            [0] * 18,
        )

    # --- incoming -----------------------------------------------------------------------

    def handle(self, client: Client, msg: mavlink.MAVLink_message) -> None:
        """Dispatch one message from ``client``."""
        kind = msg.get_type()
        if client.received == 1 and self.barrier_ts is not None and not self.barrier_answered:
            # heard for the first time while lockstep waits: the pending request goes to it at
            # once instead of at the next re-send
            self.transport.send(
                M.MAVLink_timesync_message(0, self.barrier_ts), to=client.address, resend=True
            )
        if kind == "SET_ATTITUDE_TARGET":
            self._on_set_attitude_target(client, msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(client, msg)
        elif kind == "TIMESYNC":
            self._on_timesync(client, msg)
        elif kind == "PARAM_REQUEST_LIST":
            if msg.target_system in (0, self.system_id):
                for index in range(len(self.params)):
                    self._send_param(index, client)
        elif kind == "PARAM_REQUEST_READ":
            self._on_param_read(client, msg)
        elif kind == "PARAM_SET":
            self._on_param_set(client, msg)

    def _on_set_attitude_target(
        self, client: Client, msg: mavlink.MAVLink_set_attitude_target_message
    ) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        if int(msg.type_mask) & _IGNORE_ALL == _IGNORE_ALL:
            self.rejected_setpoints += 1
            self.transport.reject(client, EMPTY_SETPOINT, "SET_ATTITUDE_TARGET")
            return
        try:
            setpoint = wire.setpoint_from_wire(msg)
        except ValueError as exc:
            self.rejected_setpoints += 1
            self.transport.reject(client, INVALID_SETPOINT, "SET_ATTITUDE_TARGET")
            log.debug("setpoint rejected: %s", exc)
            return
        self.commander.on_setpoint(self.t, setpoint)

    def _ack(self, client: Client, command: int, result: Result) -> None:
        self.transport.send(
            M.MAVLink_command_ack_message(
                command, int(result), 0, 0, client.system, client.component
            ),
            to=client.address,
        )

    def _on_command(self, client: Client, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, 1):
            return
        cmd = int(msg.command)
        # COMMAND_INT has param1..4 and x, y (int32, e.g. degE7), z (float) for params 5..7
        params = [float(getattr(msg, f"param{i}")) for i in range(1, 5)]
        if msg.get_type() == "COMMAND_INT":
            params += [float(msg.x), float(msg.y), float(msg.z)]
        else:
            params += [float(msg.param5), float(msg.param6), float(msg.param7)]
        result = self._execute(client, cmd, params)
        self.flush_events()  # before the ACK: a client that returns on the ACK has the text
        self._ack(client, cmd, result)

    def _execute(self, client: Client, cmd: int, p: list[float]) -> Result:
        c, est, t = self.commander, self.estimated(), self.t
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = p[1] == 21196.0
            return c.arm(t, est, force) if p[0] == 1.0 else c.disarm(est, force)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            mode = None
            if math.isfinite(p[0]) and int(p[0]) & MODE_FLAG_CUSTOM:
                main = int(p[1]) if math.isfinite(p[1]) else 0
                sub = int(p[2]) if math.isfinite(p[2]) else 0
                mode = Mode.from_main_sub(main, sub)
            if mode is None:
                self.statustext(Severity.ERROR, "Mode not supported by the emulator")
                return Result.UNSUPPORTED
            return c.set_mode(t, mode, est)
        if cmd == M.MAV_CMD_NAV_TAKEOFF:  # param 7: AMSL [m]
            return c.takeoff(t, est, wire.amsl_to_up(p[6]))
        if cmd == M.MAV_CMD_NAV_LAND:
            return c.land(est)
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            builder = self._builders.get(msg_id)
            if builder is None:
                return Result.UNSUPPORTED
            self.transport.send(builder(), to=client.address)
            return Result.ACCEPTED
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.transport.send(self._autopilot_version(), to=client.address)
            return Result.ACCEPTED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(p[0], p[1])
        return Result.UNSUPPORTED

    def _set_interval(self, msg_id_f: float, interval_us: float) -> Result:
        if not math.isfinite(msg_id_f) or int(msg_id_f) not in self._builders:
            return Result.UNSUPPORTED
        msg_id = int(msg_id_f)
        if not math.isfinite(interval_us) or interval_us == 0:
            rate = DEFAULT_RATES_HZ.get(msg_id)
            self.periods[msg_id] = self._period_steps(rate) if rate else 0
        elif interval_us < 0:
            self.periods[msg_id] = 0
        else:
            self.periods[msg_id] = max(1, round(interval_us * 1e-6 * self.steps_per_s))
        return Result.ACCEPTED

    def _on_timesync(self, client: Client, msg: mavlink.MAVLink_timesync_message) -> None:
        if msg.tc1 == 0:
            reply = M.MAVLink_timesync_message(self.time_usec * 1000, msg.ts1)
            self.transport.send(reply, to=client.address)
        elif self.barrier_ts is not None and msg.ts1 == self.barrier_ts:
            self.barrier_answered = True

    def send_barrier(self) -> None:
        """Lockstep: ask for an answer to the current step (TIMESYNC request, ts1 = t [ns])."""
        self.barrier_ts = self.time_usec * 1000
        self.barrier_answered = False
        self.transport.send(M.MAVLink_timesync_message(0, self.barrier_ts))

    def resend_barrier(self, streams: bool = True) -> None:
        """Repeat the pending TIMESYNC request (lost datagrams) and, with ``streams``, the
        current value of every stream, for clients that joined while lockstep time stands
        still."""
        if streams:
            for msg_id, period in self.periods.items():
                if period > 0:
                    self.transport.send(self._builders[msg_id](), resend=True)
        if self.barrier_ts is not None:
            self.transport.send(M.MAVLink_timesync_message(0, self.barrier_ts), resend=True)

    # --- parameters ---------------------------------------------------------------------

    def _swap_battery(self, soc: float) -> None:
        if self.commander.armed:
            raise ValueError("battery swap refused: armed")
        self.vehicle.swap_battery(soc)

    def _make_params(self) -> list[Param]:
        c = self.commander

        def set_autopilot(**kw: Any) -> None:
            c.config = replace(c.config, **kw)

        return [
            Param(
                "SIM_PAYLOAD_KG",
                lambda: self.vehicle.payload,
                self.vehicle.set_payload,
                -0.5 * self.vehicle.cfg.body.mass,
                5.0 * self.vehicle.cfg.body.mass,
            ),
            Param(
                "SIM_BAT_SOC",
                lambda: self.vehicle.truth().soc,
                self._swap_battery,
                0.0,
                1.0,
            ),
            Param(
                "COM_OF_LOSS_T",
                lambda: c.config.offboard_loss_timeout,
                lambda v: set_autopilot(offboard_loss_timeout=v),
                0.1,
                60.0,
            ),
            Param(
                "MIS_TAKEOFF_ALT",
                lambda: c.config.takeoff_altitude,
                lambda v: set_autopilot(takeoff_altitude=v),
                0.2,
                100.0,
            ),
            Param(
                "MPC_LAND_SPEED",
                lambda: c.config.land_speed,
                lambda v: set_autopilot(land_speed=v),
                0.1,
                5.0,
            ),
            Param("SIM_LOCKSTEP", lambda: 1.0 if self.lockstep else 0.0, None, 0.0, 1.0),
        ]

    def _send_param(self, index: int, client: Client) -> None:
        param = self.params[index]
        self.transport.send(
            M.MAVLink_param_value_message(
                param.name.encode(),
                float(param.get()),
                M.MAV_PARAM_TYPE_REAL32,
                len(self.params),
                index,
            ),
            to=client.address,
        )

    def _find_param(self, name: str, index: int) -> int | None:
        for i, param in enumerate(self.params):
            if param.name == name:
                return i
        return index if 0 <= index < len(self.params) and not name else None

    def _on_param_read(self, client: Client, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        name = _param_name(msg.param_id)
        index = self._find_param(name, int(msg.param_index) if not name else -1)
        if index is not None:
            self._send_param(index, client)

    def _on_param_set(self, client: Client, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        name = _param_name(msg.param_id)
        index = self._find_param(name, -1)
        if index is None:
            self.statustext(Severity.ERROR, f"Unknown parameter {name[:24]}")
            self.flush_events()
            return
        param, value = self.params[index], float(msg.param_value)
        if param.set is None or not (math.isfinite(value) and param.lo <= value <= param.hi):
            self.statustext(Severity.ERROR, f"{name} rejected: range [{param.lo:g}, {param.hi:g}]")
        else:
            try:
                param.set(value)
            except ValueError as exc:  # refused in this state (e.g. a battery swap in the air)
                self.statustext(Severity.ERROR, f"{name} rejected: {exc}"[:50])
            else:
                self.statustext(Severity.INFO, f"{name} set to {value:g}")
        self._send_param(index, client)
        self.flush_events()


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    return str(raw).rstrip("\x00")
