"""Identification flight procedures (thesis section 1-2-2), flown through the companion's loop.

Each routine takes a :class:`~companion.flight.loop.FlightLoop` that is already connected
(the caller opens the session and records the flight) and flies:

- ``attitude``: roll or pitch excitation. The excited channel is the signal plus a small,
  bounded box-keeping correction (a PD on the position along the excited axis), and the
  position PID holds the other axes and the altitude; the identification input is the command
  actually sent (``roll_cmd`` / ``pitch_cmd``), the output the attitude the autopilot reports.
- ``thrust``: a thrust block wave in normalised units (simulation only: refused unless the
  autopilot is a simulator, the windnav emulator or PX4 SIH, see
  :mod:`companion.flight.testbed`), added to the altitude PID's thrust around hover.
- ``hover``: hover at a fixed point until the battery is low: until the autopilot's
  critical-battery failsafe takes over, or (PX4, whose default only warns) until the state of
  charge reaches ``stop_at_battery_pct``, where the routine lands (the hover-with-added-weights
  campaign runs it once per mass).
- ``bank flight``: the discrepancy bank's flight program (:mod:`sysid.discrepancy.synth`:
  random waypoints, minimum-jerk legs, a low hover, additive attitude and thrust steps), the
  flights the analysis' bank flies in its own physics, flown on an autopilot.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.config import ThrustParams, VehicleParams
from companion.control.base import CommandLimits, Reference
from companion.control.pid import PositionPID
from companion.flight import mission
from companion.flight.loop import FlightError, FlightLoop
from companion.flight.testbed import detect
from companion.link.thrust import thrust_acceleration, thrust_command
from companion.model.quadrotor import IU_PITCH, IU_ROLL, IU_THRUST, G, NominalModel
from companion.state import VehicleState
from sysid.discrepancy.synth import FlightSpec, HoldController
from sysid.errors import SysidError

log = logging.getLogger(__name__)

Signal = Callable[[float], float]
AXES = {"roll": IU_ROLL, "pitch": IU_PITCH}


class RoutineError(SysidError, RuntimeError):
    """A routine was refused (e.g. a thrust wave on a real vehicle) or left its safe box."""


@dataclass(frozen=True, slots=True)
class RoutineResult:
    """What was flown: the excitation window in autopilot time [s] and the states seen."""

    name: str
    t_start: float
    t_end: float
    states: tuple[VehicleState, ...]


class AdditiveExcitation:
    """``u = inner(state) + e(t - t0)`` on one input channel (a Controller).

    ``to_input`` maps the signal value to the channel's unit (identity for attitude [rad]).
    """

    def __init__(
        self,
        inner: PositionPID,
        channel: int,
        signal: Signal,
        t0: float,
        to_input: Callable[[float, VehicleState], float] | None = None,
    ) -> None:
        self.inner, self.channel, self.signal, self.t0 = inner, channel, signal, t0
        self.to_input = to_input

    def reset(self, state: VehicleState) -> None:
        self.inner.reset(state)

    def command(self, state: VehicleState) -> np.ndarray:
        u = np.array(self.inner.command(state), dtype=float)
        e = float(self.signal(state.t - self.t0))
        u[self.channel] += e if self.to_input is None else self.to_input(e, state)
        return u


@dataclass(frozen=True, slots=True)
class PayloadHold:
    """Hold a point with the added mass known: the thrust feed-forward ``g dm / m`` (ENU up).

    T_d is normalised to the body mass without payload (DESIGN.md), so hovering with an added
    mass ``dm`` needs ``T_d = g (m + dm) / m``.
    """

    p_enu: tuple[float, float, float]
    yaw: float
    extra_acc: float

    def at(self, t: float) -> Reference:
        return Reference(
            p_enu=np.asarray(self.p_enu), a_enu=np.array([0.0, 0.0, self.extra_acc]), yaw=self.yaw
        )


SEED_S = 2.0  # how long the autopilot's own hover thrust is averaged after takeoff [s]
SEED_MIN_CORRECTION = 0.01  # a smaller hover-thrust error is left alone [-]
ALTITUDE_BAND_M = 1.5  # a routine leaving its altitude by more than this lands [m]
BANK_TAKEOFF_M = 1.2  # [m] where a bank flight starts its program
THRUST_WAVE_ABOVE_M = 8.0  # the thrust block wave climbs up to ~5 m above its start [m]


def seed_hover_thrust(loop: FlightLoop, thrust_acc: float, seconds: float = SEED_S) -> float:
    """Correct the link's thrust offset ``T_h`` to the autopilot's own hover thrust.

    The routines fly with the prior's thrust map, which may be far from the vehicle's (the
    HoverGames prior commands 0.54 where PX4's SIH quadrotor hovers at 0.49, and its T_d floor
    of 5 m/s^2 would then still climb with a lighter payload). While the autopilot holds the
    vehicle after its takeoff (AUTO_LOITER), its thrust setpoint (ATTITUDE_TARGET) is the hover
    thrust; the offset moves so that ``thrust_acc`` [m/s^2] (hover with the payload) maps to it
    at the measured voltage. Identification is unaffected: it fits the commands as sent.
    Returns the correction applied (0 when the autopilot reports no thrust setpoint).
    """
    link = loop.link
    samples: list[tuple[float, float]] = []
    for _ in range(math.ceil(seconds * mission.STEPS_PER_S)):
        state = loop.step()
        thrust = link.telemetry.thrust_setpoint
        if state.mode == "AUTO_LOITER" and math.isfinite(thrust):
            samples.append((thrust, state.voltage))
    if len(samples) < 5:
        return 0.0
    measured = float(np.median([s[0] for s in samples]))
    voltage = float(np.median([s[1] for s in samples]))
    error = measured - thrust_command(link.thrust, thrust_acc, voltage)
    if abs(error) < SEED_MIN_CORRECTION:
        return 0.0
    link.thrust = dataclasses.replace(link.thrust, T_h=link.thrust.T_h + error)
    loop.event(
        f"hover thrust seeded from the autopilot's hold: {measured:.3f} at {voltage:.2f} V "
        f"(thrust offset T_h {error:+.3f})"
    )
    return error


def _hover_pid(
    loop: FlightLoop, vehicle: VehicleParams, altitude_m: float, added_mass_kg: float = 0.0
) -> PositionPID:
    mission.wait_ready(loop)
    hover = mission.take_off(loop, altitude_m)
    model = NominalModel.from_vehicle(vehicle)
    extra = model.g * added_mass_kg / vehicle.body.mass
    seed_hover_thrust(loop, model.g + extra)
    hold = PayloadHold(mission.takeoff_hold_point(hover, altitude_m), float(hover.euler[2]), extra)
    limits = CommandLimits(thrust_max=max(15.0, 1.3 * (model.g + extra)))
    pid = PositionPID(model, hold, limits=limits)
    mission.start_offboard(loop, pid)
    mission.fly_for(loop, pid, 2.0)  # settle
    return pid


def altitude_band(
    altitude_m: float, below_m: float = ALTITUDE_BAND_M, above_m: float = ALTITUDE_BAND_M
) -> tuple[float, float]:
    """The heights [m] a routine at ``altitude_m`` may fly between: from ``below_m`` under it
    (but at least 0.3 m above the ground) to ``above_m`` above it."""
    return max(0.3, altitude_m - below_m), altitude_m + above_m


def _check_altitude(
    loop: FlightLoop, name: str, state: VehicleState, band: tuple[float, float]
) -> None:
    """Land and raise if the vehicle left its height band (a wrong thrust map flies away)."""
    z = float(state.p_enu[2])
    if not band[0] <= z <= band[1]:
        loop.event(f"{name}: {z:.2f} m, outside {band[0]:.2f}..{band[1]:.2f} m: landing")
        mission.land(loop)
        raise RoutineError(
            f"{name}: left its height band ({z:.2f} m, allowed {band[0]:.2f}..{band[1]:.2f} m) "
            f"at t = {state.t:.2f} s; landed"
        )


def _excite(
    loop: FlightLoop,
    name: str,
    controller: AdditiveExcitation | BoxedExcitation,
    duration_s: float,
    box_m: float,
    centre: np.ndarray,
    band: tuple[float, float],
) -> RoutineResult:
    states: list[VehicleState] = []
    for _ in range(math.ceil(duration_s * mission.STEPS_PER_S)):
        state = loop.step(controller)
        states.append(state)
        if state.mode != "OFFBOARD":
            raise RoutineError(f"{name}: the autopilot left OFFBOARD ({state.mode})")
        offset = np.abs(state.p_enu[:2] - centre[:2])
        if np.any(offset > box_m):
            mission.land(loop)
            raise RoutineError(
                f"{name}: left the {box_m:g} m safe box at t = {state.t:.2f} s; landed"
            )
        _check_altitude(loop, name, state, band)
    return RoutineResult(name, states[0].t, states[-1].t, tuple(states))


class BoxedExcitation:
    """Excite one attitude channel while a gentle PD keeps the vehicle in its box (a Controller).

    The excited channel is ``e(t - t0)`` plus a box-keeping correction, a PD on the position
    error along the axis the tilt accelerates (in the yaw frame), limited to ``max_correction``
    [rad] so that the excitation dominates; the position PID flies the other channels for the
    attitude the vehicle actually has (its override interface).
    """

    def __init__(
        self,
        pid: PositionPID,
        axis: str,
        signal: Signal,
        t0: float,
        centre: np.ndarray,
        kp: float = 1.0,
        kv: float = 1.5,
        max_correction: float = math.radians(12.0),
    ) -> None:
        self.pid, self.channel, self.signal, self.t0 = pid, AXES[axis], signal, t0
        self.centre = np.asarray(centre, dtype=float)
        self.kp, self.kv, self.max_correction = kp, kv, max_correction

    def reset(self, state: VehicleState) -> None:
        self.pid.reset(state)

    def correction(self, state: VehicleState) -> float:
        """Box-keeping tilt [rad] on the excited axis."""
        yaw = float(state.euler[2])
        c, s = math.cos(yaw), math.sin(yaw)
        err = self.centre[:2] - state.p_enu[:2]
        v = state.v_enu[:2]
        if self.channel == IU_ROLL:  # roll accelerates along body -y
            a = self.kp * (-s * err[0] + c * err[1]) - self.kv * (-s * v[0] + c * v[1])
            tilt = float(-a / G)
        else:  # pitch accelerates along body +x
            a = self.kp * (c * err[0] + s * err[1]) - self.kv * (c * v[0] + s * v[1])
            tilt = float(a / G)
        return max(-self.max_correction, min(self.max_correction, tilt))

    def command(self, state: VehicleState) -> np.ndarray:
        value = float(self.signal(state.t - self.t0)) + self.correction(state)
        return np.asarray(self.pid.command(state, override={self.channel: value}), dtype=float)


def fly_attitude(
    loop: FlightLoop,
    vehicle: VehicleParams,
    axis: str,
    signal: Signal,
    duration_s: float,
    altitude_m: float = 1.5,
    box_m: float = 4.0,
) -> RoutineResult:
    """Excite ``axis`` ("roll" or "pitch") with ``signal`` [rad] for ``duration_s`` [s]."""
    if axis not in AXES:
        raise ValueError(f"axis {axis!r}: allowed {sorted(AXES)}")
    pid = _hover_pid(loop, vehicle, altitude_m)
    start = loop.require_state()
    exc = BoxedExcitation(pid, axis, signal, start.t + 0.05, start.p_enu)
    result = _excite(loop, axis, exc, duration_s, box_m, start.p_enu, altitude_band(altitude_m))
    mission.fly_for(loop, pid, 2.0)
    mission.land(loop)
    return result


def fly_thrust(
    loop: FlightLoop,
    vehicle: VehicleParams,
    signal: Signal,
    duration_s: float,
    altitude_m: float = 3.0,
    box_m: float = 4.0,
) -> RoutineResult:
    """Thrust block wave ``signal`` (normalised 0..1 levels) around hover, simulation only."""
    if not detect(loop.link).simulated:
        raise RoutineError(
            "thrust block wave refused: the autopilot is not a simulator (neither SIM_LOCKSTEP "
            "nor SIH_MASS answered); thrust steps are only flown in simulation"
        )
    thrust = vehicle.thrust
    g = float(NominalModel.from_vehicle(vehicle).g)

    def to_input(level: float, state: VehicleState) -> float:
        hover_c = thrust_command(thrust, g, state.voltage)
        return thrust_acceleration(thrust, level, state.voltage) - thrust_acceleration(
            thrust, hover_c, state.voltage
        )

    pid = _hover_pid(loop, vehicle, altitude_m)
    start = loop.require_state()
    exc = AdditiveExcitation(pid, IU_THRUST, signal, start.t + 0.05, to_input)
    band = altitude_band(altitude_m, altitude_m, THRUST_WAVE_ABOVE_M)  # it moves metres
    result = _excite(loop, "thrust", exc, duration_s, box_m, start.p_enu, band)
    mission.fly_for(loop, pid, 2.0)
    mission.land(loop)
    return result


def fly_hover_until_low_battery(
    loop: FlightLoop,
    vehicle: VehicleParams,
    added_mass_kg: float = 0.0,
    altitude_m: float = 1.5,
    max_s: float = 3600.0,
    on_step: Callable[[VehicleState], None] | None = None,
    stop_at_battery_pct: float | None = None,
) -> RoutineResult:
    """Hover at a point until the battery is low, then wait for (or fly) the landing.

    Low: the autopilot leaves OFFBOARD (its critical-battery failsafe), or the state of
    charge it reports falls to ``stop_at_battery_pct`` [%]; either way the routine asks to
    land (PX4 returns to OFFBOARD from a failsafe fallback once setpoints flow again, so
    leaving OFFBOARD is not left to end by itself).
    Returns the hover window (OFFBOARD part) as the identification data.
    """
    pid = _hover_pid(loop, vehicle, altitude_m, added_mass_kg)
    telemetry = loop.link.telemetry
    states: list[VehicleState] = []
    for _ in range(int(max_s * mission.STEPS_PER_S)):
        state = loop.step(pid)
        if on_step is not None:
            on_step(state)
        if state.mode != "OFFBOARD":  # a failsafe (battery, offboard loss): land for sure
            loop.event(f"hover ended: autopilot switched to {state.mode}")
            mission.land(loop)
            break
        _check_altitude(loop, "hover", state, altitude_band(altitude_m))
        states.append(state)
        if stop_at_battery_pct is not None and telemetry.battery_remaining_pct <= (
            stop_at_battery_pct
        ):
            loop.event(f"hover ended: battery at {telemetry.battery_remaining_pct:.0f} %")
            mission.land(loop)
            break
    else:
        raise RoutineError(f"hover: battery still not low after {max_s:g} s")
    if not states:
        raise FlightError("hover: no samples in OFFBOARD")
    return RoutineResult("hover", states[0].t, states[-1].t, tuple(states))


class BankFlight:
    """The bank's flight controller (:class:`~sysid.discrepancy.synth.HoldController`) as a
    Controller of the flight loop, flown in the frame of its start: ``origin`` [m] (ENU) the
    origin of x and y, the heading ``yaw0`` [rad] its x axis, heights as the autopilot's. Its
    normalised thrust command goes out as it is (T_d through the link's own map back)."""

    def __init__(
        self,
        spec: FlightSpec,
        vehicle: VehicleParams,
        rng: np.random.Generator,
        start: VehicleState,
        link_thrust: Callable[[], ThrustParams],
    ) -> None:
        self.origin = np.array([start.p_enu[0], start.p_enu[1]])
        self.yaw0 = float(start.euler[2])
        self.t0 = start.t
        self.link_thrust = link_thrust
        r_ref, r_exc = rng.spawn(2)
        local = np.array([0.0, 0.0, float(start.p_enu[2])])
        self.ctrl = HoldController(spec, vehicle, r_ref, r_exc, local)

    def reset(self, state: VehicleState) -> None:
        """Nothing to forget: the program runs on the time since its start."""

    def command(self, state: VehicleState) -> np.ndarray:
        c, s = math.cos(self.yaw0), math.sin(self.yaw0)
        rot = np.array([[c, s], [-s, c]])  # ENU -> the start's frame
        p = np.array([*(rot @ (state.p_enu[:2] - self.origin)), state.p_enu[2]])
        v = np.array([*(rot @ state.v_enu[:2]), state.v_enu[2]])
        yaw = math.remainder(float(state.euler[2]) - self.yaw0, math.tau)
        roll, pitch, yaw_rate, t_c = self.ctrl.command(state.t - self.t0, p, v, yaw, state.voltage)
        t_d = thrust_acceleration(self.link_thrust(), t_c, state.voltage)
        return np.array([roll, pitch, yaw_rate, t_d])


def fly_bank_flight(
    loop: FlightLoop,
    vehicle: VehicleParams,
    spec: FlightSpec,
    rng: np.random.Generator,
    altitude_m: float = BANK_TAKEOFF_M,
) -> RoutineResult:
    """Take off to ``altitude_m`` [m], hold, fly the bank's program ``spec`` for its settle and
    duration [s] (random draws from ``rng``), land. The vehicle must stay within ``spec.box``
    plus 2 m of its start, above half the low hover's height and at most 1.5 m above the
    program's highest waypoint."""
    _hover_pid(loop, vehicle, altitude_m)
    start = loop.require_state()
    prog = BankFlight(spec, vehicle, rng, start, lambda: loop.link.thrust)
    band = (0.5 * spec.low_z[0], spec.z_range[1] + ALTITUDE_BAND_M)
    states: list[VehicleState] = []
    for _ in range(math.ceil((spec.settle + spec.duration) * mission.STEPS_PER_S)):
        state = loop.step(prog)
        states.append(state)
        if state.mode != "OFFBOARD":
            raise RoutineError(f"bank flight: the autopilot left OFFBOARD ({state.mode})")
        if np.any(np.abs(state.p_enu[:2] - prog.origin) > spec.box + 2.0):
            mission.land(loop)
            raise RoutineError(f"bank flight: left its {spec.box + 2.0:g} m box; landed")
        _check_altitude(loop, "bank flight", state, band)
    mission.land(loop)
    return RoutineResult("bank", states[0].t, states[-1].t, tuple(states))
