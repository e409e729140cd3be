"""The 20 Hz control loop: one step = wait for the step, command, record, answer.

In lockstep the step is the emulator's (simulated time, deterministic, as fast as both sides
compute); otherwise the wall clock's. Any :class:`~companion.control.base.Controller` plugs
in: the PID, the GP-MPCC and the sysid routines. Without a controller (while the autopilot
flies its own modes) the loop streams a level hover setpoint, which keeps the offboard stream
fresh the way PX4 wants before OFFBOARD is requested.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.control.base import Controller, finite_or
from companion.errors import CompanionError
from companion.flight.heading import HeadingSetpoint
from companion.link.mavlink_link import LinkError, MavlinkLink
from companion.state import VehicleState
from companion.telemetry.sink import TelemetrySink

log = logging.getLogger(__name__)

G = 9.81
SEVERITY_LEVEL = {0: "error", 1: "error", 2: "error", 3: "error", 4: "warning", 5: "info"}


class FlightError(CompanionError, RuntimeError):
    """A flight phase did not complete (timeout, refusal)."""


def hover_input(state: VehicleState | None = None) -> np.ndarray:
    """Level attitude, no yaw rate, thrust equal to gravity: ``[0, 0, 0, g]``."""
    return np.array([0.0, 0.0, 0.0, G])


@dataclass
class LoopStats:
    """What a flight cost and how fast it ran."""

    steps: int = 0
    fallbacks: int = 0
    wall_s: float = 0.0
    sim_start: float | None = None
    sim_end: float = 0.0

    @property
    def sim_s(self) -> float:
        return 0.0 if self.sim_start is None else self.sim_end - self.sim_start

    @property
    def speedup(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")


class FlightLoop:
    """Runs control steps over a link and feeds every state and setpoint to a sink."""

    def __init__(self, link: MavlinkLink, sink: TelemetrySink) -> None:
        self.link = link
        self.sink = sink
        self.stats = LoopStats()
        self._wall_start = time.monotonic()
        self.last_state: VehicleState | None = None
        self.last_command: NDArray[np.float64] | None = None
        """The input (4,) sent at the last step: roll, pitch [rad], yaw rate [rad/s], T_d."""
        self.heading = HeadingSetpoint()
        """The yaw sent in the quaternion: the commanded yaw rate integrated while a controller
        flies, the measured yaw otherwise (PX4 holds the quaternion's heading)."""
        self.halted = False
        self._mode = ""
        self._armed: bool | None = None

    def _flush_telemetry(self, t: float) -> None:
        samples, texts = self.link.new_samples, self.link.statustexts
        while samples:
            sample = samples.popleft()
            self._heartbeat_events(sample)
            self.sink.state(sample)
        while texts:
            severity, text = texts.popleft()
            self.sink.event(t, text, level=SEVERITY_LEVEL.get(severity, "info"), kind="autopilot")

    @property
    def recorded_disarmed(self) -> bool:
        """Whether the last telemetry sample handed to the sink showed the vehicle disarmed
        (the state a step returns may already show a HEARTBEAT that no sample carried yet)."""
        return self._armed is False

    def _heartbeat_events(self, sample: VehicleState) -> None:
        """``Mode: X``, ``Armed`` and ``Disarmed`` events (kind ``heartbeat``) at each change
        the HEARTBEAT shows: PX4 reports its mode nowhere else, and once disarmed it shows the
        mode the user last chose (OFFBOARD after an offboard flight) while on the ground."""
        t = sample.t
        if sample.armed != self._armed:
            self._armed = sample.armed
            self.sink.event(t, "Armed" if sample.armed else "Disarmed", kind="heartbeat")
            self._mode = ""  # the mode starts a new span
        if sample.mode != self._mode:
            self._mode = sample.mode
            self.sink.event(t, f"Mode: {sample.mode}", kind="heartbeat")

    def step(self, controller: Controller | None = None) -> VehicleState:
        """One control period: returns the state the command was computed from.

        On telemetry loss the loop stops commanding aggressively: it streams a level
        hover-thrust setpoint, asks the autopilot for HOLD (AUTO_LOITER), and raises
        FlightError; it stays halted (every step raises) until :meth:`resume` is called.
        """
        if self.halted:
            raise FlightError("flight loop halted after telemetry loss; call resume() to fly on")
        try:
            state = self.link.wait_step()
        except LinkError as exc:
            self._on_link_loss(str(exc))
            raise FlightError(f"telemetry lost: level hover sent, HOLD requested ({exc})") from exc
        self._flush_telemetry(state.t)
        fallback = hover_input(state)
        yaw = float(state.euler[2])
        if controller is None:
            u = fallback
            heading = self.heading.anchor(yaw, state.t)
        else:
            raw = np.asarray(controller.command(state), dtype=float)
            u = finite_or(raw, fallback)
            if u is not raw:
                self.stats.fallbacks += 1
                self.sink.event(state.t, "controller output not finite: hover", kind="fallback")
            heading = self.heading.advance(yaw, float(u[2]), state.t)
        self.last_command = u
        thrust_cmd = self.link.send_attitude(u, state.voltage, heading)
        if thrust_cmd is not None:  # logged at the time it takes effect
            self.sink.setpoint(self.link.step_time_ms / 1000.0, u, thrust_cmd)
        self.link.end_step()
        stats = self.stats
        stats.steps += 1
        if stats.sim_start is None:
            stats.sim_start = state.t
        stats.sim_end = state.t
        stats.wall_s = time.monotonic() - self._wall_start
        self.last_state = state
        return state

    def _on_link_loss(self, why: str) -> None:
        self.halted = True
        last = self.last_state
        t = last.t if last is not None else 0.0
        log.error("telemetry lost (%s): level hover, requesting HOLD", why)
        self.sink.event(
            t, f"telemetry lost: {why}; level hover, HOLD requested", level="error", kind="failsafe"
        )
        if last is not None:
            heading = self.heading.advance(float(last.euler[2]), 0.0, last.t)
            self.link.send_attitude(hover_input(last), last.voltage, heading)
        self.link.request_mode_nowait("AUTO_LOITER")

    def resume(self) -> None:
        """Allow stepping again after a telemetry loss (an operator's decision)."""
        self.halted = False

    def run_until(
        self,
        done: Callable[[VehicleState], bool],
        controller: Controller | None,
        max_steps: int,
        what: str,
        on_step: Callable[[VehicleState], None] | None = None,
    ) -> VehicleState:
        """Step until ``done(state)``; FlightError after ``max_steps`` steps."""
        for _ in range(max_steps):
            state = self.step(controller)
            if on_step is not None:
                on_step(state)
            if done(state):
                return state
        raise FlightError(f"{what}: not done after {max_steps} steps ({max_steps * 0.05:g} s)")

    def require_state(self) -> VehicleState:
        """The state of the last step; FlightError before the first step."""
        if self.last_state is None:
            raise FlightError("no step flown yet")
        return self.last_state

    def event(self, text: str) -> None:
        """Record a companion-side event at the current time."""
        t = self.last_state.t if self.last_state is not None else 0.0
        log.info("%s", text)
        self.sink.event(t, text, kind="companion")
