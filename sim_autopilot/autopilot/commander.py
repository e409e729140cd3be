"""The PX4-like commander: arming, flight modes, offboard handling and failsafes.

Pure logic on simulated time: the MAVLink server feeds it commands and setpoints, the runtime
calls :meth:`Commander.update` once per autopilot tick with the estimated state, and it
returns the inner-loop attitude/thrust command for the physics. Every state change it wants
the operator to know about is queued as a (severity, text) STATUSTEXT event.

Rules, as PX4 v1.16 SITL applies them (measured on ``../shared/px4_sih``, see
docs/reliability.md "PX4 semantics"):
- Offboard is available while the last setpoint is younger than ``offboard_loss_timeout``
  (COM_OF_LOSS_T, PX4's offboardCheck.cpp): one setpoint is enough. Disarmed, DO_SET_MODE
  OFFBOARD is accepted anyway; armed, it is refused without a setpoint, and so is arming in
  OFFBOARD.
- Offboard loss (armed, the user's mode is OFFBOARD, no setpoint for COM_OF_LOSS_T): the
  COM_OBL_RC_ACT fallback (default 0, Position mode). Without RC, Position mode descends at
  MPC_LAND_SPEED where it is, lands and disarms. Setpoints that come back return to OFFBOARD.
  After a disarm the heartbeat shows the user's mode again (OFFBOARD).
- NAV_TAKEOFF to a height (ENU up, local frame; the server converts PX4's AMSL param 7);
  NaN: MIS_TAKEOFF_ALT above home on the ground, above the vehicle in the air. A target not
  above the vehicle: "Already higher than takeoff altitude", accepted, no climb (on the
  ground it sits in Takeoff until the preflight auto-disarm).
- Home is set at arming (the estimated position). NAV_TAKEOFF while disarmed is accepted and
  selects Takeoff mode; arming in Takeoff mode starts the climb (PX4 SIH ACKed it ACCEPTED).
- State of charge below ``soc_critical`` -> Land (COM_LOW_BAT_ACT), once per flight.
- Auto-disarm 2 s after landing (COM_DISARM_LAND; after Land, Takeoff or Return the mode
  becomes Hold) and 10 s after arming without taking off (COM_DISARM_PRFLT; mode kept).
- SET_ATTITUDE_TARGET's quaternion yaw is tracked (MC_YAW_P, PX4's AttitudeControl) and its
  ``body_yaw_rate`` is added as a feed-forward: a setpoint that carries the measured yaw leaves
  the heading without feedback (PX4 SIH, 2026-12-24: it wandered by 40 deg in a lap).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

from sim_autopilot.autopilot.hold import AttitudeThrust, HoldController, wrap_pi
from sim_autopilot.autopilot.modes import Mode
from sim_autopilot.autopilot.navigator import Leg, Navigator
from sim_autopilot.config import AutopilotConfig, BatteryConfig

DISARM_LAND_S = 2.0  # COM_DISARM_LAND
DISARM_PREFLIGHT_S = 10.0  # COM_DISARM_PRFLT
TAKEOFF_SPEED = 1.5  # MPC_TKO_SPEED [m/s]
YAW_P = 2.8  # MC_YAW_P [1/s]: small-error yaw gain (PX4 divides MC_YAW_WEIGHT back out)
IDLE_THRUST = 0.05  # normalised thrust of spinning props on the ground
RAMP_LEAD_M = 1.5  # how far a moving height setpoint may run ahead of the vehicle [m]
# COM_OBL_RC_ACT values the emulator implements -> the fallback mode
OFFBOARD_LOSS_ACTIONS = {0: Mode.POSCTL, 3: Mode.AUTO_RTL, 4: Mode.AUTO_LAND, 5: Mode.AUTO_LOITER}
# modes that descend where the vehicle is (Position mode without RC sticks, as PX4 SIH does)
DESCENDING = (Mode.AUTO_LAND, Mode.POSCTL)
# modes that fly the navigator's route (Hold: after DO_REPOSITION)
ROUTE_MODES = (Mode.AUTO_MISSION, Mode.AUTO_RTL, Mode.AUTO_LOITER)


class Result(enum.IntEnum):
    """MAV_RESULT values used in COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class Severity(enum.IntEnum):
    """MAV_SEVERITY values used in STATUSTEXT."""

    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


@dataclass(frozen=True, slots=True)
class OffboardSetpoint:
    """A decoded SET_ATTITUDE_TARGET in the emulator's frames (ENU/FLU, Z-X-Y Euler).

    ``None`` marks a field ignored by the type_mask: attitude (roll, pitch, yaw), yaw rate
    [rad/s, about ENU up] and normalised thrust.
    """

    roll: float | None
    pitch: float | None
    yaw: float | None
    yaw_rate: float | None
    thrust: float | None


@dataclass(frozen=True, slots=True)
class EstimatedState:
    """What the commander sees of the vehicle: ENU position/velocity, Euler, battery."""

    p: tuple[float, float, float]
    v: tuple[float, float, float]
    roll: float
    pitch: float
    yaw: float
    voltage: float
    soc: float
    landed: bool
    hover_scale: float = 1.0  # hover thrust / hover thrust without payload (see HoldController)


class Commander:
    """Mode machine and failsafes; see the module docstring for the rules."""

    def __init__(self, cfg: AutopilotConfig, battery: BatteryConfig, hold: HoldController) -> None:
        self.config = cfg
        self.battery = battery
        self._hold = hold
        self.mode = Mode.AUTO_LOITER  # what runs (PX4's nav_state)
        self._intent = Mode.AUTO_LOITER  # what the user asked for
        self.armed = False
        self.events: deque[tuple[int, str]] = deque()
        self.home: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ENU [m], local frame
        self.home_yaw = 0.0
        self._last_setpoint_t = -math.inf
        self._setpoint: OffboardSetpoint | None = None
        self._last: AttitudeThrust = AttitudeThrust(0.0, 0.0, 0.0, 0.0)
        self._target = (0.0, 0.0, 0.0)
        self._target_yaw = 0.0
        self._climb = False  # Takeoff: a climb is under way
        self._pending_takeoff: float | None = None  # asked for while disarmed [m, up]
        self._ramp_z = 0.0  # height setpoint moving at the climb / descent rate [m, up]
        self._armed_at = 0.0
        self._landed_since: float | None = None
        self._took_off = False
        self._failsafe = False
        self._battery_warned = False
        self._battery_landing = False
        self._last_state: EstimatedState | None = None
        self.navigator = Navigator()

    # --- inputs -------------------------------------------------------------------------

    def _say(self, severity: Severity, text: str) -> None:
        self.events.append((int(severity), text))

    def set_home(self, state: EstimatedState) -> None:
        """Home at the estimated position (at boot and at arming, as PX4)."""
        self.home = state.p
        self.home_yaw = state.yaw

    def offboard_available(self, t: float) -> bool:
        """True while the last setpoint is younger than COM_OF_LOSS_T."""
        return t - self._last_setpoint_t < self.config.offboard_loss_timeout

    def on_setpoint(self, t: float, setpoint: OffboardSetpoint) -> None:
        """A SET_ATTITUDE_TARGET arrived at simulated time ``t``."""
        self._last_setpoint_t = t
        self._setpoint = setpoint

    def apply_setpoint_now(self, state: EstimatedState) -> AttitudeThrust:
        """In OFFBOARD, make the latest setpoint the inner-loop command at once (PX4 runs its
        attitude loop far faster than the setpoint stream)."""
        if self.armed and self.mode is Mode.OFFBOARD:
            self._last = self._offboard_command(state)
        return self._last

    def _preflight_failure(self, state: EstimatedState) -> str | None:
        if not state.landed:
            return "Arming denied: not landed"
        if state.soc <= self.battery.soc_critical:
            return "Arming denied: battery critically low"
        if not all(math.isfinite(c) for c in state.p):
            return "Arming denied: no valid position estimate"
        return None

    def arm(self, t: float, state: EstimatedState, force: bool = False) -> Result:
        """MAV_CMD_COMPONENT_ARM_DISARM with param1 = 1."""
        if self.armed:
            return Result.ACCEPTED
        failure = None if force else self._preflight_failure(state)
        if failure is None and self.mode is Mode.OFFBOARD and not self.offboard_available(t):
            failure = "Arming denied: offboard setpoints not streaming"
        if failure is not None:
            self._say(Severity.CRITICAL, failure)
            return Result.TEMPORARILY_REJECTED
        self.armed = True
        self._armed_at = t
        self._took_off = False
        self._landed_since = None
        self._battery_landing = False
        self._hold.reset()
        self._set_hold_target(state)
        self.set_home(state)
        self._say(Severity.INFO, "Armed by external command")
        if self.mode is Mode.AUTO_TAKEOFF:  # armed in Takeoff: climb (NaN: MIS_TAKEOFF_ALT)
            pending, self._pending_takeoff = self._pending_takeoff, None
            self.takeoff(t, state, math.nan if pending is None else pending)
        return Result.ACCEPTED

    def disarm(self, state: EstimatedState, force: bool = False) -> Result:
        """MAV_CMD_COMPONENT_ARM_DISARM with param1 = 0; refused in the air unless forced."""
        if not self.armed:
            return Result.ACCEPTED
        if not state.landed and not force:
            self._say(Severity.CRITICAL, "Disarming denied: not landed")
            return Result.TEMPORARILY_REJECTED
        self._disarm("Disarmed by external command")
        return Result.ACCEPTED

    def _disarm(self, text: str) -> None:
        self.armed = False
        if self._failsafe:  # the fallback ends; the heartbeat shows the user's mode again
            self._failsafe = False
            self.mode = self._intent
        self._say(Severity.INFO, text)

    def set_mode(self, t: float, mode: Mode, state: EstimatedState) -> Result:
        """DO_SET_MODE to ``mode``; armed, OFFBOARD needs a setpoint within COM_OF_LOSS_T."""
        if mode is Mode.OFFBOARD and self.armed and not self.offboard_available(t):
            self._say(Severity.CRITICAL, "Switching to Offboard is currently not available")
            return Result.TEMPORARILY_REJECTED
        if mode is Mode.AUTO_TAKEOFF:
            return self.takeoff(t, state, math.nan)
        self._enter(mode, state)
        return Result.ACCEPTED

    def takeoff(self, t: float, state: EstimatedState, altitude: float) -> Result:
        """MAV_CMD_NAV_TAKEOFF to ``altitude`` [m, ENU up in the local frame]; NaN:
        MIS_TAKEOFF_ALT above home (on the ground) or above the vehicle (in the air)."""
        if not self.armed:  # PX4: accepted, Takeoff mode; the climb starts at arming
            self._enter(Mode.AUTO_TAKEOFF, state)
            self._climb = False
            self._pending_takeoff = altitude
            return Result.ACCEPTED
        if not math.isfinite(altitude):
            base = self.home[2] if state.landed else state.p[2]
            altitude = base + self.config.takeoff_altitude
        if altitude <= state.p[2]:
            self._say(Severity.WARNING, "Already higher than takeoff altitude")
            if state.landed:
                self._enter(Mode.AUTO_TAKEOFF, state)
                self._climb = False
            return Result.ACCEPTED
        self._enter(Mode.AUTO_TAKEOFF, state)
        self._target = (state.p[0], state.p[1], altitude)
        self._climb = True
        return Result.ACCEPTED

    def fly_route(self, mode: Mode, legs: list[Leg], state: EstimatedState) -> Result:
        """Enter ``mode`` (Mission, Return, or Hold for DO_REPOSITION) flying ``legs``."""
        self._enter(mode, state)
        self.navigator.start(legs, state.p)
        return Result.ACCEPTED

    def return_legs(self, state: EstimatedState) -> list[Leg]:
        """Return: climb to RTL_RETURN_ALT above home (unless higher), fly home, land."""
        hx, hy, hz = self.home
        z = max(state.p[2], hz + self.config.rtl_return_alt)
        nan = math.nan
        return [Leg((nan, nan, z)), Leg((hx, hy, z)), Leg((hx, hy, nan), land=True)]

    def land(self, state: EstimatedState) -> Result:
        """MAV_CMD_NAV_LAND: descend at MPC_LAND_SPEED where the vehicle is."""
        self._enter(Mode.AUTO_LAND, state)
        return Result.ACCEPTED

    def _set_hold_target(self, state: EstimatedState) -> None:
        self._target = state.p
        self._target_yaw = state.yaw
        self._ramp_z = state.p[2]

    def _enter(self, mode: Mode, state: EstimatedState, failsafe: bool = False) -> None:
        """Switch to ``mode``; a user's choice unless ``failsafe`` (a fallback)."""
        if mode is not self.mode:
            self._say(Severity.INFO, f"Mode: {mode.name}")
        if not failsafe:
            self._intent = mode
        self._failsafe = failsafe
        self.mode = mode
        self.navigator.clear()
        if mode is Mode.AUTO_RTL:
            self.navigator.start(self.return_legs(state), state.p)
        if mode is not Mode.OFFBOARD:
            self._hold.reset()
            self._set_hold_target(state)

    # --- the tick -----------------------------------------------------------------------

    def update(self, t: float, dt: float, state: EstimatedState) -> AttitudeThrust:
        """Advance the mode machine to time ``t`` and return the inner-loop command."""
        self._last_state = state
        if not self.armed:
            self._last = AttitudeThrust(0.0, 0.0, 0.0, 0.0)
            return self._last
        self._check_landing(t, state)
        if not self.armed:
            self._last = AttitudeThrust(0.0, 0.0, 0.0, 0.0)
            return self._last
        self._check_failsafes(t, state)
        if self.mode is Mode.OFFBOARD:
            self._last = self._offboard_command(state)
        else:
            self._last = self._auto_command(dt, state)
        return self._last

    def _check_landing(self, t: float, state: EstimatedState) -> None:
        if not state.landed:
            self._took_off = True
            self._landed_since = None
            return
        if not self._took_off:
            if t - self._armed_at > DISARM_PREFLIGHT_S and self.mode is not Mode.OFFBOARD:
                self._disarm("Disarmed: no takeoff within 10 s of arming")
            return
        if self._landed_since is None:
            self._landed_since = t
            self._say(Severity.INFO, "Landing detected")
        elif t - self._landed_since > DISARM_LAND_S:
            if self.mode in (Mode.AUTO_LAND, Mode.AUTO_TAKEOFF, Mode.AUTO_RTL, Mode.AUTO_MISSION):
                self.mode = self._intent = Mode.AUTO_LOITER
            self._disarm("Disarmed by landing")

    def _check_failsafes(self, t: float, state: EstimatedState) -> None:
        soc = state.soc
        if soc < self.battery.soc_low and not self._battery_warned:
            self._battery_warned = True
            self._say(Severity.WARNING, f"Low battery: {soc * 100:.0f}% remaining")
        if soc < self.battery.soc_critical and not self._battery_landing and self._took_off:
            self._battery_landing = True
            self._say(Severity.CRITICAL, "Critical battery: landing")
            self._enter(Mode.AUTO_LAND, state)
        if self._intent is not Mode.OFFBOARD:
            return
        available = self.offboard_available(t)
        if self.mode is Mode.OFFBOARD and not available:
            fallback = OFFBOARD_LOSS_ACTIONS[self.config.offboard_loss_action]
            self._say(Severity.CRITICAL, f"Failsafe activated: offboard lost, {fallback.name}")
            self._enter(fallback, state, failsafe=True)
        elif self._failsafe and available:
            self._say(Severity.INFO, "Failsafe cleared: offboard back")
            self._enter(Mode.OFFBOARD, state)

    def _offboard_command(self, state: EstimatedState) -> AttitudeThrust:
        sp, last = self._setpoint, self._last
        if sp is None:
            return last
        roll = sp.roll if sp.roll is not None else last.roll
        pitch = sp.pitch if sp.pitch is not None else last.pitch
        yaw_rate = sp.yaw_rate if sp.yaw_rate is not None else 0.0
        if sp.yaw is not None:
            yaw_rate += YAW_P * wrap_pi(sp.yaw - state.yaw)
        thrust = sp.thrust if sp.thrust is not None else last.thrust
        tilt = self.config.max_tilt
        return AttitudeThrust(
            max(-tilt, min(tilt, roll)), max(-tilt, min(tilt, pitch)), yaw_rate, thrust
        )

    def _route_command(self, dt: float, state: EstimatedState) -> AttitudeThrust | None:
        """The navigator's setpoint tracked by the hold controller; None when no route."""
        nav = self.navigator
        if self.mode not in ROUTE_MODES or not nav.active:
            if nav.last_goal is not None:  # the route has ended: hold at its last goal
                self._target, nav.last_goal = nav.last_goal, None
            return None
        cfg = self.config
        sp = nav.step(
            dt, state.p, state.landed, cfg.cruise_speed, cfg.land_speed, cfg.acceptance_radius
        )
        if sp is None:  # done (a speed leg was last): hold at the last goal
            self._target = nav.last_goal if nav.last_goal is not None else state.p
            nav.last_goal = None
            return None
        if sp.landing and state.landed:
            self._hold.reset()
            return AttitudeThrust(0.0, 0.0, 0.0, IDLE_THRUST)
        return self._track(dt, state, sp.target, sp.v_ff)

    def _track(
        self,
        dt: float,
        state: EstimatedState,
        target: tuple[float, float, float],
        v_ff: tuple[float, float, float],
    ) -> AttitudeThrust:
        """The hold controller toward ``target`` (ENU [m]) with velocity feedforward."""
        return self._hold.update(
            dt,
            state.p,
            state.v,
            state.yaw,
            state.voltage,
            target,
            self._target_yaw,
            v_ff,
            state.hover_scale,
        )

    def _auto_command(self, dt: float, state: EstimatedState) -> AttitudeThrust:
        routed = self._route_command(dt, state)
        if routed is not None:
            return routed
        target = self._target
        v_ff = (0.0, 0.0, 0.0)
        descending = self.mode in DESCENDING
        if self.mode is Mode.AUTO_TAKEOFF and self._climb:
            to_go = target[2] - state.p[2]
            if to_go <= 0.05 or (to_go < 0.15 and state.v[2] < 0.3):
                self._say(Severity.INFO, "Takeoff complete")
                self._enter(Mode.AUTO_LOITER, state)
                target = self._target = (target[0], target[1], target[2])
            else:  # climb at MPC_TKO_SPEED, slowing down over the last metre
                rate = min(TAKEOFF_SPEED, 1.2 * to_go)
                v_ff = (0.0, 0.0, rate)
                target = (target[0], target[1], self._ramp(state, rate * dt, target[2]))
        elif descending:  # at MPC_LAND_SPEED
            speed = self.config.land_speed
            v_ff = (0.0, 0.0, -speed)
            target = (target[0], target[1], self._ramp(state, -speed * dt, math.inf))
        if state.landed and (descending or self._target[2] <= state.p[2] + 0.05):
            self._hold.reset()
            return AttitudeThrust(0.0, 0.0, 0.0, IDLE_THRUST)
        return self._track(dt, state, target, v_ff)

    def _ramp(self, state: EstimatedState, dz: float, limit: float) -> float:
        """Move the height setpoint by ``dz`` [m], at most RAMP_LEAD_M from the vehicle and not
        past ``limit``: a position setpoint moving at the commanded rate, as PX4's."""
        z = state.p[2]
        self._ramp_z = min(limit, max(z - RAMP_LEAD_M, min(z + RAMP_LEAD_M, self._ramp_z + dz)))
        return self._ramp_z

    @property
    def inner_command(self) -> AttitudeThrust:
        """The last inner-loop command (streamed as ATTITUDE_TARGET)."""
        return self._last

    def landed_state(self) -> int:
        """MAV_LANDED_STATE: 1 on ground, 2 in air, 3 taking off, 4 landing."""
        state = self._last_state
        if state is None or state.landed:
            return 1
        if self.mode is Mode.AUTO_TAKEOFF:
            return 3
        if self.mode is Mode.AUTO_LAND:
            return 4
        return 2
