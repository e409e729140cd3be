"""Flight phases built on the loop: take off, go offboard, follow a reference, land.

The sequence is the one a PX4 offboard companion uses: stream setpoints, arm, take off with
the autopilot's own AUTO_TAKEOFF, switch to OFFBOARD once the stream is fresh, fly, then
NAV_LAND and wait for the autopilot's auto-disarm. PX4's rules, as measured on PX4 1.16 SITL:

- an ACK is not the change: arming and modes are confirmed by the HEARTBEAT (PX4 sends the
  ACK before its next 1 Hz HEARTBEAT shows the new state);
- NAV_TAKEOFF's param 7 is an altitude above mean sea level: home's altitude (HOME_POSITION,
  which PX4 resets at arming) plus the height wanted; without a home, NaN with MIS_TAKEOFF_ALT
  set to the height;
- local z drifts by tenths of a metre on the ground, so heights are measured from the local z
  at arming (the link's height datum).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from companion.control.base import Controller
from companion.flight.loop import FlightError, FlightLoop
from companion.state import VehicleState

STEPS_PER_S = 20
CONFIRM_S = 3.0  # longer than PX4's 1 Hz HEARTBEAT period, with margin for a lost one
OFFBOARD_PRESTREAM_S = 1.0  # setpoints streamed by the controller before OFFBOARD is asked
TAKEOFF_TOLERANCE_M = 0.15


def wait_ready(loop: FlightLoop, max_s: float = 10.0) -> VehicleState:
    """Step until the vehicle reports a full state, then a few more for a fresh stream."""
    state = loop.step()
    for _ in range(5):
        state = loop.step()
    if state.armed:
        loop.event("vehicle already armed")
    return state


def confirm(
    loop: FlightLoop,
    what: str,
    done: Callable[[VehicleState], bool],
    controller: Controller | None = None,
    max_s: float = CONFIRM_S,
) -> VehicleState:
    """Step (streaming ``controller``'s setpoints) until the HEARTBEAT-fed state shows ``done``."""
    return loop.run_until(done, controller, math.ceil(max_s * STEPS_PER_S), what)


def arm(loop: FlightLoop) -> VehicleState:
    """ARM_DISARM, confirmed by HEARTBEAT; then measure heights from here."""
    loop.step()
    if not loop.link.arm():
        raise FlightError("arming refused (see the autopilot's STATUSTEXT in the log)")
    confirm(loop, "arming (HEARTBEAT)", lambda s: s.armed)
    datum = loop.link.set_height_datum()
    loop.event(f"armed; heights from the arming position (local z {datum:+.3f} m)")
    return loop.step()


def takeoff_altitude_amsl(loop: FlightLoop, height_m: float) -> float:
    """PX4's NAV_TAKEOFF param 7 for ``height_m`` above home: home AMSL + height, or NaN
    (MIS_TAKEOFF_ALT set to the height) when the autopilot reports no home."""
    link = loop.link
    link.request_message(242)  # HOME_POSITION: PX4 moves home to where it was armed
    loop.step()
    if link.home is not None:
        return link.home.altitude_amsl_m + height_m
    held = link.set_param("MIS_TAKEOFF_ALT", height_m)
    if held is None or abs(held - height_m) > 0.01:
        raise FlightError(f"no home position and MIS_TAKEOFF_ALT = {height_m:g} not taken")
    loop.event(f"no home position: taking off to MIS_TAKEOFF_ALT = {height_m:g} m")
    return math.nan


def take_off(loop: FlightLoop, altitude_m: float, max_s: float = 30.0) -> VehicleState:
    """Arm and climb with AUTO_TAKEOFF to ``altitude_m`` [m above the arming position];
    returns the state once the autopilot holds there (AUTO_LOITER)."""
    arm(loop)
    amsl = takeoff_altitude_amsl(loop, altitude_m)
    if not loop.link.takeoff(amsl):
        raise FlightError(f"takeoff to {amsl:.2f} m AMSL refused")
    loop.event(f"taking off to {altitude_m:g} m ({amsl:.2f} m AMSL)")
    return loop.run_until(
        lambda s: (
            not s.landed
            and s.p_enu[2] > altitude_m - TAKEOFF_TOLERANCE_M
            and s.mode == "AUTO_LOITER"
        ),
        None,
        int(max_s * STEPS_PER_S),
        "takeoff",
    )


def takeoff_hold_point(state: VehicleState, altitude_m: float) -> tuple[float, float, float]:
    """Where to hold after takeoff: above the current (x, y), at the commanded altitude."""
    return (float(state.p_enu[0]), float(state.p_enu[1]), altitude_m)


def start_offboard(loop: FlightLoop, controller: Controller) -> VehicleState:
    """Stream ``controller`` for a moment, switch to OFFBOARD, confirm it by HEARTBEAT."""
    state = loop.step()
    controller.reset(state)
    for _ in range(math.ceil(OFFBOARD_PRESTREAM_S * STEPS_PER_S)):
        state = loop.step(controller)
    if not loop.link.set_mode("OFFBOARD"):
        raise FlightError("OFFBOARD refused")
    state = confirm(loop, "OFFBOARD (HEARTBEAT)", lambda s: s.mode == "OFFBOARD", controller)
    loop.event("offboard")
    return state


def land(loop: FlightLoop, max_s: float = 60.0) -> VehicleState:
    """NAV_LAND and step until the autopilot disarms after touchdown and the recording holds
    a disarmed sample (a HEARTBEAT read last in a step shows in its state before any sample)."""
    if not loop.link.land():
        raise FlightError("land refused")
    loop.event("landing")
    return loop.run_until(
        lambda s: not s.armed and loop.recorded_disarmed, None, int(max_s * STEPS_PER_S), "landing"
    )


def fly_for(
    loop: FlightLoop, controller: Controller, duration_s: float, mode: str = "OFFBOARD"
) -> list[VehicleState]:
    """Run ``controller`` for ``duration_s`` [s]; FlightError if the vehicle leaves ``mode``."""
    states: list[VehicleState] = []
    steps = math.ceil(duration_s * STEPS_PER_S)
    for _ in range(steps):
        state = loop.step(controller)
        states.append(state)
        if state.mode != mode:
            raise FlightError(f"vehicle left {mode} (now {state.mode})")
    return states
