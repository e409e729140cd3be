"""The emulator's main loop: physics, autopilot and MAVLink on one clock.

Timing: physics at ``physics_rate_hz`` (400 Hz, 2.5 ms); the autopilot (commander and hold
controller) every 2 physics steps (200 Hz); streams at whole multiples of the physics step;
the control period of the companion is 50 ms = 20 physics steps.

Real-time mode: simulated time follows the wall clock (what MAVSDK, MAVProxy and QGC need).

Lockstep mode, the handshake (documented in README "Lockstep"):
1. At every control boundary (t = k * 50 ms) the emulator sends the streams due at t, then a
   TIMESYNC request with ``tc1 = 0`` and ``ts1 = t`` in nanoseconds, to every client.
2. The controlling client answers with its SET_ATTITUDE_TARGET (if it commands anything) and
   then the TIMESYNC response ``tc1 = its clock, ts1 = the same t``. Any client may answer; the
   first answer for t closes the step.
3. The emulator applies what arrived up to the answer and advances 50 ms, then repeats; what a
   client sends after its answer is read at the next step, so runs do not depend on races.
Before the first answer time stands still (the emulator re-sends the streams and the request
every 0.2 s of wall time so that late clients find it, and sends the request at once to a client
it hears from for the first time). Later waits re-send only the request, every 10 ms of wall
time. If no answer comes within ``lockstep_timeout_s`` of wall time, the emulator falls back to
real-time pace until answers resume, so that a dead companion still meets the offboard-loss
failsafe.

Lost datagrams (a lossy link, or ``--link-loss``): a lost request or a lost answer costs one
re-send interval, never a deadlock. The emulator repeats the request (the same ``ts1``) until an
answer for it arrives; a client that already answered that ``ts1`` answers it again (the
companion's link does), and a repeated or late answer for an older step is ignored. Simulated
time does not move while the handshake repeats, so losses of the handshake itself change nothing
in the flight; lost setpoints and telemetry do, as on a real link. With link faults, datagrams
that flow while time runs (telemetry sent between steps, setpoints received) are held and
delayed in simulated time; what is exchanged while a step is open (the handshake, commands,
acknowledgements, parameters) is lost or duplicated but not delayed, since simulated time
stands still then (see ``sim_autopilot.mavlink.faults``). Delayed datagrams are sent or handled
at the physics step they come due.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.autopilot.commander import Commander
from sim_autopilot.autopilot.estimator import DriftOffset
from sim_autopilot.autopilot.hold import AttitudeThrust, HoldController
from sim_autopilot.config import EmulatorConfig
from sim_autopilot.mavlink.faults import RX, is_setpoint
from sim_autopilot.mavlink.server import MavlinkServer
from sim_autopilot.mavlink.transport import Client, UdpTransport
from sim_autopilot.physics.vehicle import InnerLoopCommand, TruthState, TruthVehicle
from sim_autopilot.recording import TruthRecorder
from sim_autopilot.wind.fields import WindField

log = logging.getLogger(__name__)

CONTROL_PERIOD_S = 0.05
AUTOPILOT_DIVIDER = 2
RECORD_DIVIDER = 8  # 50 Hz at 400 Hz physics
RESEND_S = 0.2  # wall seconds between re-sends before the first answer (with the streams)
RESEND_RUNNING_S = 0.01  # wall seconds between re-sends of the request once time runs
POLL_S = 0.05  # longest wall wait in one poll: how soon a stop request is seen
HANDLER_ERROR = "handler error"


@dataclass(frozen=True, slots=True)
class RunOptions:
    """How the emulator keeps time."""

    lockstep: bool = False
    lockstep_timeout_s: float = 1.0
    physics_rate_hz: int = 400


class Emulator:
    """One emulated vehicle: truth physics + PX4-like autopilot + MAVLink server."""

    def __init__(
        self,
        cfg: EmulatorConfig,
        wind: WindField,
        transport: UdpTransport,
        options: RunOptions,
        seed: int = 0,
        payload_kg: float = 0.0,
        recorder: TruthRecorder | None = None,
    ) -> None:
        rate = options.physics_rate_hz
        if rate % 200 != 0:
            raise ValueError(f"physics_rate_hz = {rate}: must be a multiple of 200 Hz")
        self.options = options
        self.vehicle = TruthVehicle(cfg, wind, np.random.default_rng(seed), dt=1.0 / rate)
        if payload_kg:
            self.vehicle.set_payload(payload_kg)
        hold = HoldController(cfg.thrust, cfg.autopilot.max_tilt)
        self.commander = Commander(cfg.autopilot, cfg.battery, hold)
        self.server = MavlinkServer(transport, self.vehicle, self.commander, rate, options.lockstep)
        self.transport = transport
        server = self.server
        sens = cfg.sensors
        xy = (sens.xy_drift, sens.xy_drift_tau)
        z = (sens.z_drift, sens.z_drift_tau)
        v = (sens.v_drift, sens.v_drift_tau)
        # x, y, z, vx, vy: each a stream of its own, apart from the physics (z's as before)
        self._drift = [
            DriftOffset(
                np.random.default_rng([seed, 0xA17] if axis == 2 else [seed, 0xA17, axis]),
                sigma,
                tau,
                AUTOPILOT_DIVIDER / rate,
            )
            for axis, (sigma, tau) in enumerate((xy, xy, z, v, v))
        ]
        server.estimate = self._estimate([d.offset for d in self._drift])
        self.commander.set_home(server.estimated())  # PX4 sets home at boot, again at arming
        self._waiting = False  # lockstep: a step is open, simulated time stands still
        transport.set_clock(lambda: server.t, self._deferrable if options.lockstep else None)
        self.recorder = recorder
        if recorder is not None:
            server.on_event = recorder.event
        self._control_steps = round(CONTROL_PERIOD_S * rate)
        self._inner = InnerLoopCommand(0.0, 0.0, 0.0, 0.0)
        self._answered_once = False
        self._silent = False

    # --- pieces of a step ---------------------------------------------------------------

    def _deferrable(self, direction: int, data: bytes) -> bool:
        """Lockstep: which datagrams link faults may hold or delay (see the module docstring):
        setpoints received, and what is sent while simulated time runs."""
        if direction == RX:
            return is_setpoint(data)
        return not self._waiting

    def _set_inner(self, cmd: AttitudeThrust) -> None:
        self._inner = InnerLoopCommand(cmd.roll, cmd.pitch, cmd.yaw_rate, cmd.thrust)

    def _estimate(self, offsets: list[float]) -> TruthState:
        """The measured state with the estimator's drift added: ``offsets`` x, y, z [m, ENU]
        and vx, vy [m/s]."""
        s = self.vehicle.measured()
        if not any(offsets):
            return s
        (x, y, z), (vx, vy, vz) = s.p_enu, s.v_enu
        ox, oy, oz, ovx, ovy = offsets
        return replace(s, p_enu=(x + ox, y + oy, z + oz), v_enu=(vx + ovx, vy + ovy, vz))

    def _autopilot(self) -> None:
        server = self.server
        server.estimate = self._estimate([d.step() for d in self._drift])
        dt = AUTOPILOT_DIVIDER / self.options.physics_rate_hz
        self._set_inner(self.commander.update(server.t, dt, server.estimated()))

    def _poll(self, timeout: float, stop: Callable[[], bool] | None = None) -> None:
        self._handle_all(self.transport.poll(timeout, stop))

    def _handle_all(self, messages: Iterator[tuple[Client, mavlink.MAVLink_message]]) -> None:
        got_setpoint = False
        for client, msg in messages:
            try:
                self.server.handle(client, msg)
            except Exception:  # a bug the input found: keep flying, count and report it
                log.exception("handling %s from %s:%d failed", msg.get_type(), *client.address)
                self.transport.reject(client, HANDLER_ERROR, msg.get_type())
                continue
            got_setpoint |= msg.get_type() == "SET_ATTITUDE_TARGET"
        if got_setpoint:
            self._set_inner(self.commander.apply_setpoint_now(self.server.estimated()))

    def _record(self) -> None:
        if self.recorder is None:
            return
        s, cmd = self.vehicle.truth(), self._inner
        self.recorder.row(
            self.server.time_usec * 1000,
            {
                "t": s.t,
                "x": s.p_enu[0],
                "y": s.p_enu[1],
                "z": s.p_enu[2],
                "vx": s.v_enu[0],
                "vy": s.v_enu[1],
                "vz": s.v_enu[2],
                "roll": s.roll,
                "pitch": s.pitch,
                "yaw": s.yaw,
                "roll_cmd": cmd.roll,
                "pitch_cmd": cmd.pitch,
                "yaw_rate_cmd": cmd.yaw_rate,
                "thrust_cmd": cmd.thrust,
                "voltage": s.voltage,
                "ax": s.a_enu[0],
                "ay": s.a_enu[1],
                "az": s.a_enu[2],
                "mass_added": s.payload,
                "wind_x": s.wind_acc[0],
                "wind_y": s.wind_acc[1],
                "mode": self.commander.mode.name,
                "armed": self.commander.armed,
            },
        )

    def _tick(self) -> None:
        self.vehicle.step(self._inner)
        server = self.server
        server.step += 1
        if self.transport.faults is not None:  # delayed datagrams due at this step
            self.transport.flush_due()
            if self.options.lockstep:
                self._handle_all(self.transport.poll_due())
        if server.step % AUTOPILOT_DIVIDER == 0:
            self._autopilot()
        server.send_due_streams()
        if server.step % RECORD_DIVIDER == 0:
            self._record()

    def _wait_for_answer(self, should_stop: Callable[[], bool]) -> None:
        self._waiting = True
        try:
            self._wait(should_stop)
        finally:
            self._waiting = False

    def _wait(self, should_stop: Callable[[], bool]) -> None:
        server = self.server
        server.send_barrier()
        start = last_send = time.monotonic()
        limit = CONTROL_PERIOD_S if self._silent else self.options.lockstep_timeout_s
        while not server.barrier_answered and not should_stop():
            now = time.monotonic()
            if self._answered_once and now - start >= limit:
                if not self._silent:
                    log.warning("lockstep: no answer for %.1f s, pacing in real time", limit)
                self._silent = True
                return
            interval = RESEND_RUNNING_S if self._answered_once else RESEND_S
            if now - last_send >= interval:
                # streams only while time has not started (for clients that join late); once
                # it runs, a repeated stream would reach clients as a duplicate sample
                server.resend_barrier(streams=not self._answered_once)
                last_send = now
            wait = interval - (now - last_send)
            if self._answered_once:
                wait = min(wait, limit - (now - start))
            # stop reading at the answer: later datagrams belong to the next step
            self._poll(min(POLL_S, max(0.0, wait)), lambda: server.barrier_answered)
        if server.barrier_answered:
            self._answered_once = True
            self._silent = False

    # --- loops --------------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool], duration_s: float = math.inf) -> None:
        """Run until ``should_stop()`` or ``duration_s`` of simulated time."""
        self._autopilot()
        self.server.send_due_streams()
        self._record()
        end_step = (
            math.inf if math.isinf(duration_s) else round(duration_s * self.server.steps_per_s)
        )
        if self.options.lockstep:
            self._run_lockstep(should_stop, end_step)
        else:
            self._run_realtime(should_stop, end_step)

    def _run_lockstep(self, should_stop: Callable[[], bool], end_step: float) -> None:
        server = self.server
        while not should_stop() and server.step < end_step:
            if server.step % self._control_steps == 0:
                self._wait_for_answer(should_stop)
            self._tick()

    def _run_realtime(self, should_stop: Callable[[], bool], end_step: float) -> None:
        server = self.server
        dt = 1.0 / self.options.physics_rate_hz
        start = time.monotonic()
        while not should_stop() and server.step < end_step:
            due = start + (server.step + 1) * dt
            now = time.monotonic()
            if due - now > 0:
                self._poll(due - now)
                if time.monotonic() < due:
                    continue
            elif now - due > 0.5:  # fell far behind (machine paused): resynchronise
                start = now - (server.step + 1) * dt
            self._poll(0.0)
            self._tick()
