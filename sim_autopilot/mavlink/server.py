"""The emulator's MAVLink protocol: what PX4 answers and streams, as MAVSDK and pymavlink expect.

- HEARTBEAT at 1 Hz from the system id (default 1; PX4 instance N is N + 1) / component 1,
  autopilot PX4 (12), type quadrotor (2), PX4's base_mode flags and ``custom_mode``. No extra
  heartbeat on a change: the COMMAND_ACK comes first, the next 1 Hz heartbeat shows it (PX4).
- COMMAND_LONG / COMMAND_INT: ARM_DISARM (400), DO_SET_MODE (176), NAV_TAKEOFF (22),
  NAV_LAND (21), NAV_RETURN_TO_LAUNCH (20), DO_REPOSITION (192), DO_CHANGE_SPEED (178),
  MISSION_START (300), DO_SET_MISSION_CURRENT (224), REQUEST_MESSAGE (512),
  SET_MESSAGE_INTERVAL (511), REQUEST_AUTOPILOT_CAPABILITIES (520), REQUEST_PROTOCOL_VERSION
  (519); anything else is UNSUPPORTED. Every command is
  answered with COMMAND_ACK addressed to the sender; NaN params mean "unused". NAV_TAKEOFF's
  param 7 is an altitude AMSL (NaN: MIS_TAKEOFF_ALT), as on PX4.
  REQUEST_MESSAGE serves every streamed message plus AUTOPILOT_VERSION, GPS_GLOBAL_ORIGIN and
  PROTOCOL_VERSION.
- The mission micro-service for mission, fence and rally (:mod:`.mission`); AUTO_MISSION flies
  the mission with the navigator, reporting MISSION_ITEM_REACHED and MISSION_CURRENT.
- MAVLink FTP: every request is answered with a NAK (:mod:`.ftp`).
- SET_ATTITUDE_TARGET per type_mask (quaternion NED->FRD, body yaw rate, thrust 0..1). A
  setpoint with a non-finite or out-of-range value, or one that ignores attitude, yaw rate and
  thrust alike (it carries nothing, so it must not keep the offboard stream alive), is dropped
  and counted (:data:`INVALID_SETPOINT`, :data:`EMPTY_SETPOINT`).
- PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET: PX4's parameters with its names, types
  and defaults plus the emulator's SIM_ ones (:mod:`.params`); a change goes to every client.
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
from dataclasses import replace
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.autopilot.commander import (
    OFFBOARD_LOSS_ACTIONS,
    Commander,
    EstimatedState,
    Result,
    Severity,
)
from sim_autopilot.autopilot.modes import Mode
from sim_autopilot.autopilot.navigator import Leg
from sim_autopilot.mavlink import ftp, wire
from sim_autopilot.mavlink.extra_messages import PROTOCOL_VERSION_ID, ProtocolVersionMessage
from sim_autopilot.mavlink.mission import MISSION, MissionService, Peer
from sim_autopilot.mavlink.params import HASH_NAME, Param, ParamTable, from_wire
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
# what the emulator does implement (PX4 SITL also has FTP, SET_POSITION_TARGET_LOCAL_NED and
# flight termination: 59647)
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
PX4_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0, official
MAVLINK_VERSION = (200, 100, 200)  # PROTOCOL_VERSION: version, min, max
# parameter-list values per physics step: 1200/s at 400 Hz (PX4 SITL sent its 903 in 0.92 s)
PARAMS_PER_STEP = 3
UNIX_EPOCH_US = 1_767_225_600_000_000  # SYSTEM_TIME at boot: 2026-01-01 UTC (deterministic)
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
    # PX4's GCS-link rates (measured on PX4 v1.16 SITL); SYSTEM_TIME at its onboard-link rate
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
}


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
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            M.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            M.MAVLINK_MSG_ID_ALTITUDE: self._altitude,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            PROTOCOL_VERSION_ID: lambda: ProtocolVersionMessage(*MAVLINK_VERSION),
        }
        self.mission = MissionService()
        self._param_queue: dict[tuple[str, int], int] = {}  # client -> next index of its list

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
        """Send every stream whose interval divides the current step, and the next batch of
        any parameter list being fetched."""
        for msg_id, period in self.periods.items():
            if period > 0 and self.step % period == 0:
                self.transport.send(self._builders[msg_id]())
        if self._param_queue:
            self._send_param_batches()
        self.flush_events()

    def flush_events(self) -> None:
        """Send the commander's queued STATUSTEXT events and mission progress."""
        self._report_reached()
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

    def _report_reached(self) -> None:
        """MISSION_ITEM_REACHED for each item the navigator completed, then MISSION_CURRENT."""
        reached = self.commander.navigator.reached
        if not reached:
            return
        count = len(self.mission.lists[MISSION])
        while reached:
            seq = reached.popleft()
            self.transport.send(M.MAVLink_mission_item_reached_message(seq))
            if seq + 1 < count:
                self.mission.current = seq + 1
            else:
                self.mission.done = True
        self.transport.send(self._mission_current())

    def _mission_current(self) -> mavlink.MAVLink_message:
        return self.mission.current_message(self.commander.mode is Mode.AUTO_MISSION)

    def _vfr_hud(self) -> mavlink.MAVLink_message:
        s = self.estimate
        vn, ve, vd = frames.enu_to_ned(s.v_enu)
        speed = math.hypot(vn, ve)
        heading = round(math.degrees(math.pi / 2 - s.yaw)) % 360
        alt = wire.ORIGIN_ALT_M + s.p_enu[2]
        throttle = round(100 * self.commander.inner_command.thrust)
        return M.MAVLink_vfr_hud_message(speed, speed, heading, throttle, alt, -vd)

    def _gps_raw_int(self) -> mavlink.MAVLink_message:
        s = self.estimate
        lat, lon, alt = wire.local_to_global(*s.p_enu)
        vn, ve, _ = frames.enu_to_ned(s.v_enu)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360 * 100) if math.hypot(vn, ve) > 0.1 else 0
        return M.MAVLink_gps_raw_int_message(
            self.time_usec,
            M.GPS_FIX_TYPE_3D_FIX,
            lat,
            lon,
            alt,
            70,  # eph, epv [cm]: HDOP/VDOP-like, as SIH's simulated GPS
            100,
            round(math.hypot(vn, ve) * 100),
            cog,
            10,
            alt,
            500,  # h_acc, v_acc [mm], vel_acc [mm/s], hdg_acc
            800,
            300,
            0,
            0,
        )

    def _altitude(self) -> mavlink.MAVLink_message:
        z = self.estimate.p_enu[2]
        amsl = wire.ORIGIN_ALT_M + z
        return M.MAVLink_altitude_message(
            self.time_usec, amsl, amsl, z, z - self.commander.home[2], math.nan, math.nan
        )

    def _system_time(self) -> mavlink.MAVLink_message:
        return M.MAVLink_system_time_message(UNIX_EPOCH_US + self.time_usec, self.time_boot_ms)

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
            self._on_param_list(client, msg)
        elif kind == "PARAM_REQUEST_READ":
            self._on_param_read(client, msg)
        elif kind == "PARAM_SET":
            self._on_param_set(client, msg)
        elif kind.startswith("MISSION_"):
            self._on_mission(client, msg)
        elif kind == "FILE_TRANSFER_PROTOCOL" and msg.target_system in (0, self.system_id):
            to = (client.system, client.component)
            self.transport.send(ftp.nak_for(msg.payload, to), to=client.address)

    def _on_mission(self, client: Client, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        kind, ms, address = msg.get_type(), self.mission, client.address

        def send(reply: mavlink.MAVLink_message) -> None:
            self.transport.send(reply, to=address)

        peer = Peer(address, (client.system, client.component), send)
        if kind == "MISSION_REQUEST_LIST":
            ms.on_request_list(int(msg.mission_type), peer)
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            ms.on_request(msg, peer)
        elif kind == "MISSION_COUNT":
            ms.on_count(msg, peer)
        elif kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            ms.on_item(msg, peer)
        elif kind == "MISSION_CLEAR_ALL":
            ms.on_clear(int(msg.mission_type), peer)
        elif kind == "MISSION_SET_CURRENT" and ms.set_current(int(msg.seq)):
            if self.commander.mode is Mode.AUTO_MISSION:
                self._start_mission()
            self.transport.send(self._mission_current())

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

    def _ack(self, client: Client, command: int, result: Result, retry: bool = False) -> None:
        """Acknowledge ``command`` to its sender; ``retry``: it answers a re-transmission (a
        wall-clock retry: link faults draw its fate from their re-send domain)."""
        self.transport.send(
            M.MAVLink_command_ack_message(
                command, int(result), 0, 0, client.system, client.component
            ),
            to=client.address,
            resend=retry,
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
        frame = int(msg.frame) if msg.get_type() == "COMMAND_INT" else None
        result = self._execute(client, cmd, params, frame)
        self.flush_events()  # before the ACK: a client that returns on the ACK has the text
        self._ack(client, cmd, result, retry=int(getattr(msg, "confirmation", 0)) > 0)

    def _execute(self, client: Client, cmd: int, p: list[float], frame: int | None) -> Result:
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
            if mode is Mode.AUTO_MISSION:
                return self._start_mission()
            return c.set_mode(t, mode, est)
        if cmd == M.MAV_CMD_MISSION_START:
            return self._start_mission() if c.armed else Result.DENIED
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return c.set_mode(t, Mode.AUTO_RTL, est)
        if cmd == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, frame)
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if not (math.isfinite(p[1]) and 0.0 < p[1] <= 20.0):
                return Result.DENIED if math.isfinite(p[1]) and p[1] > 0 else Result.ACCEPTED
            c.navigator.speed = p[1]
            return Result.ACCEPTED
        if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = math.isfinite(p[0]) and self.mission.set_current(int(p[0]))
            return Result.ACCEPTED if ok else Result.DENIED
        if cmd == M.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self.transport.send(ProtocolVersionMessage(*MAVLINK_VERSION), to=client.address)
            return Result.ACCEPTED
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

    def _start_mission(self) -> Result:
        """Mission mode from the current item; refused without a mission."""
        legs = self.mission.legs(self.commander.home)
        if not legs:
            self.statustext(Severity.CRITICAL, "Mission rejected: no mission uploaded")
            return Result.TEMPORARILY_REJECTED
        self.mission.done = False
        return self.commander.fly_route(Mode.AUTO_MISSION, legs, self.estimated())

    def _reposition(self, p: list[float], frame: int | None) -> Result:
        """DO_REPOSITION: fly to (lat, lon, alt) in Hold; NaN keeps that coordinate. COMMAND_LONG
        carries degrees and AMSL, COMMAND_INT degE7 in its frame (AMSL or relative)."""
        c = self.commander
        scale = 1.0 if frame is None else 1e-7
        lat, lon, alt = p[4] * scale, p[5] * scale, p[6]
        if math.isfinite(lat) and math.isfinite(lon) and (lat or lon):
            x, y = wire.global_to_local(lat, lon)
        else:
            x = y = math.nan
        relative = frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        z = c.home[2] + alt if relative else wire.amsl_to_up(alt)
        if not c.armed:
            return Result.ACCEPTED  # PX4 accepts it on the ground; nothing flies
        legs = [Leg(speed=p[0])] if math.isfinite(p[0]) and p[0] > 0 else []
        legs.append(Leg((x, y, z)))
        return c.fly_route(Mode.AUTO_LOITER, legs, self.estimated())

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

    def _set_obl_action(self, value: float) -> None:
        if int(value) != value or int(value) not in OFFBOARD_LOSS_ACTIONS:
            raise ValueError(f"allowed {sorted(OFFBOARD_LOSS_ACTIONS)}")
        self._set_autopilot(offboard_loss_action=int(value))

    def _set_autopilot(self, **kw: Any) -> None:
        self.commander.config = replace(self.commander.config, **kw)

    def _autopilot_param(self, name: str, key: str, lo: float, hi: float) -> Param:
        """A PX4 REAL32 parameter backed by the emulator's AutopilotConfig field ``key``."""
        c = self.commander
        return Param(
            name,
            M.MAV_PARAM_TYPE_REAL32,
            lambda: float(getattr(c.config, key)),
            lambda v: self._set_autopilot(**{key: v}),
            lo,
            hi,
        )

    def _make_params(self) -> ParamTable:
        c, body_mass = self.commander, self.vehicle.cfg.body.mass
        real, int32 = M.MAV_PARAM_TYPE_REAL32, M.MAV_PARAM_TYPE_INT32
        px4 = [
            self._autopilot_param("COM_OF_LOSS_T", "offboard_loss_timeout", 0.1, 60.0),
            self._autopilot_param("MIS_TAKEOFF_ALT", "takeoff_altitude", 0.2, 100.0),
            self._autopilot_param("MPC_LAND_SPEED", "land_speed", 0.1, 5.0),
            self._autopilot_param("RTL_RETURN_ALT", "rtl_return_alt", 0.0, 500.0),
            self._autopilot_param("MPC_XY_CRUISE", "cruise_speed", 0.5, 20.0),
            self._autopilot_param("NAV_ACC_RAD", "acceptance_radius", 0.05, 200.0),
            Param(
                "COM_OBL_RC_ACT",
                int32,
                lambda: float(c.config.offboard_loss_action),
                self._set_obl_action,
            ),
            Param("MAV_SYS_ID", int32, lambda: float(self.system_id), None),
            Param(  # SIH's vehicle mass: the emulator's body plus payload
                "SIH_MASS",
                real,
                lambda: self.vehicle.total_mass,
                lambda v: self.vehicle.set_payload(v - body_mass),
                0.5 * body_mass,
                6.0 * body_mass,
            ),
        ]
        own = [
            Param(
                "SIM_PAYLOAD_KG",
                real,
                lambda: self.vehicle.payload,
                self.vehicle.set_payload,
                -0.5 * body_mass,
                5.0 * body_mass,
            ),
            Param("SIM_BAT_SOC", real, lambda: self.vehicle.truth().soc, self._swap_battery, 0, 1),
            Param("SIM_LOCKSTEP", real, lambda: 1.0 if self.lockstep else 0.0, None),
        ]
        return ParamTable(own, {p.name: p for p in px4})

    def _on_param_list(self, client: Client, msg: mavlink.MAVLink_message) -> None:
        """Queue the whole list for ``client``; :meth:`send_due_streams` paces it out."""
        if msg.target_system in (0, self.system_id):
            self._param_queue[client.address] = 0

    def _send_param_batches(self) -> None:
        """PARAMS_PER_STEP values to each client fetching the list (PX4 paces its list too:
        sent at once, several hundred datagrams overflow a receiver's socket buffer), then
        ``_HASH_CHECK``."""
        for address, start in list(self._param_queue.items()):
            end = min(start + PARAMS_PER_STEP, len(self.params))
            for index in range(start, end):
                self.transport.send(self.params.value_message(index), to=address)
            if end == len(self.params):
                self.transport.send(self.params.hash_message(), to=address)
                del self._param_queue[address]
            else:
                self._param_queue[address] = end

    def _on_param_read(self, client: Client, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        name = _param_name(msg.param_id)
        if name == HASH_NAME:
            self.transport.send(self.params.hash_message(), to=client.address)
            return
        index = self.params.find(name, int(msg.param_index))
        if index is not None:
            self.transport.send(self.params.value_message(index), to=client.address)

    def _on_param_set(self, client: Client, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        name = _param_name(msg.param_id)
        index = self.params.find(name, -1) if name else None
        if index is None:
            self.statustext(Severity.ERROR, f"Unknown parameter {name[:24]}")
            self.flush_events()
            return
        param = self.params.params[index]
        value = from_wire(param.kind, float(msg.param_value), int(msg.param_type))
        if param.set is None or not (math.isfinite(value) and param.lo <= value <= param.hi):
            self.statustext(Severity.ERROR, f"{name} rejected: range [{param.lo:g}, {param.hi:g}]")
        else:
            try:
                param.set(value)
            except ValueError as exc:  # refused in this state (e.g. a battery swap in the air)
                self.statustext(Severity.ERROR, f"{name} rejected: {exc}"[:50])
            else:
                self.statustext(Severity.INFO, f"{name} set to {value:g}")
        # the new (or kept) value to every client, as PX4 broadcasts it
        self.transport.send(self.params.value_message(index))
        self.flush_events()


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode(errors="replace")
    return str(raw).rstrip("\x00")
