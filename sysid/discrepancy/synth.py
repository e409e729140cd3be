"""Synthetic "measured" flights: the emulator's truth physics flown by a simple controller.

Used by the tests and the bench (:mod:`.bank`) to hide an effect in data and ask diagnose to
find it. No MAVLink: :class:`~sim_autopilot.physics.vehicle.TruthVehicle` is stepped directly
(fast: a 45 s flight takes about a tenth of a second).

The flight: random waypoints in a box, each leg a minimum-jerk move at a random peak speed,
with pauses; one leg descends to a low hover near the ground (ground effect needs it); on top
of the position controller, random attitude steps of random amplitude and random thrust steps
(the additive excitation of the thesis' identification flights, section 1-2-2). The controller
(cascaded PID on position, feed-forward through the *nominal* vehicle's thrust map and attitude
gains, as the companion does) sees the true state; the log records the emulator's measured
state (sensor noise of the emulator file) and the commands, 50 Hz, commands held over each
sample, as the flight log stores them. Logs hold only the required columns (no ground truth).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from companion.config import VehicleParams
from companion.telemetry.flightlog import FlightLog
from sim_autopilot.config import (
    AttitudeTruth,
    AutopilotConfig,
    BatteryConfig,
    BodyTruth,
    EmulatorConfig,
    SensorsConfig,
    ThrustTruth,
    WindRef,
)
from sim_autopilot.physics.vehicle import G, InnerLoopCommand, TruthVehicle
from sim_autopilot.wind.fields import ConstantWindField, WindField

LOG_DT = 0.02  # [s] log and control period (commands change on the log grid)
PHYSICS_DT = 0.0025  # [s] the emulator step the flights use (its delay is a whole number of them)


@dataclass(frozen=True, slots=True)
class FlightSpec:
    """What to fly. Times [s], distances [m], speeds [m/s], angles [rad], thrust [m/s^2].

    ``approach_z`` [m]: the height above the low hover's spot before the final descent to
    ``low_z``; ``payload_events``: (time [s], added mass [kg]) set during the flight;
    ``control_period`` [s] and ``control_phase`` [s]: the controller's clock (its commands
    change there; the log holds them on its 50 Hz grid), a whole number of physics steps.
    """

    duration: float = 45.0
    settle: float = 2.0
    box: float = 4.0
    z_range: tuple[float, float] = (0.8, 2.4)
    speed_range: tuple[float, float] = (0.5, 4.0)
    low_z: tuple[float, float] = (0.15, 0.25)
    approach_z: float = 0.8
    low_hold: float = 3.0
    attitude_step: float = math.radians(10.0)
    thrust_step: float = 2.5
    dwell: tuple[float, float] = (0.2, 1.0)
    center: tuple[float, float] = (0.0, 0.0)
    payload_events: tuple[tuple[float, float], ...] = ()
    control_period: float = LOG_DT
    control_phase: float = 0.0


def truth_from_vehicle(
    vehicle: VehicleParams,
    *,
    soc_initial: float = 1.0,
    position_noise: float = 0.005,
    velocity_noise: float = 0.01,
    attitude_noise: float = 0.003,
) -> EmulatorConfig:
    """An emulator truth equal to ``vehicle`` (no effects), HoverGames battery, given noise."""
    a, t, b = vehicle.attitude, vehicle.thrust, vehicle.body
    return EmulatorConfig(
        attitude=AttitudeTruth(a.k_roll, a.k_pitch, a.tau_roll, a.tau_pitch, a.delay),
        thrust=ThrustTruth(t.a_T, t.b_T, t.T_h, t.U_ref),
        body=BodyTruth(b.mass, b.drag_kD, b.radius),
        battery=BatteryConfig(4, 5.0, 0.03, 1.0, 16.0, soc_initial, 0.05, 0.02),
        sensors=SensorsConfig(position_noise, velocity_noise, attitude_noise),
        autopilot=AutopilotConfig(
            offboard_loss_timeout=1.0, takeoff_altitude=1.0, land_speed=0.7, max_tilt=0.87
        ),
        wind=WindRef("none"),
    )


def _min_jerk(s: float) -> tuple[float, float, float]:
    s = min(max(s, 0.0), 1.0)
    return (
        10 * s**3 - 15 * s**4 + 6 * s**5,
        30 * s**2 - 60 * s**3 + 30 * s**4,
        60 * s - 180 * s**2 + 120 * s**3,
    )


class _Reference:
    """Piecewise minimum-jerk moves between random waypoints, with pauses."""

    def __init__(self, spec: FlightSpec, rng: np.random.Generator, start: np.ndarray) -> None:
        self.legs: list[tuple[float, float, np.ndarray, np.ndarray]] = []
        t = 0.0
        p = start.copy()
        low_leg = int(rng.integers(2, 5))
        i = 0
        cx, cy = spec.center
        while t < spec.duration + spec.settle + 5.0:
            if i == low_leg:  # above the ground spot first
                q = np.array([p[0], p[1], spec.approach_z])
            elif i == low_leg + 1:
                q = np.array([p[0], p[1], rng.uniform(*spec.low_z)])
            elif i == low_leg + 2:
                q = np.array([p[0], p[1], p[2]])  # hold low
            else:
                q = np.array(
                    [
                        cx + rng.uniform(-spec.box, spec.box),
                        cy + rng.uniform(-spec.box, spec.box),
                        rng.uniform(*spec.z_range),
                    ]
                )
            dist = float(np.linalg.norm(q - p))
            if i == low_leg + 2:
                T = spec.low_hold
            else:
                v_peak = rng.uniform(*spec.speed_range)
                if i == low_leg + 1:  # the final descent, slowly
                    v_peak = 0.25
                elif i in (low_leg, low_leg + 3):
                    v_peak = min(v_peak, 1.0)
                T = max(1.875 * dist / v_peak, 1.0)
            self.legs.append((t, T, p.copy(), q.copy()))
            t += T + rng.uniform(0.0, 1.0)
            p = q
            i += 1
        self.quiet = frozenset({low_leg, low_leg + 1, low_leg + 2})
        """The legs without excitation: the approach above the ground spot, the final descent
        and the low hold (the climb out is excited once above :data:`EXCITE_MIN_Z`)."""

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        for k, (t0, T, p0, p1) in enumerate(self.legs):
            nxt = self.legs[k + 1][0] if k + 1 < len(self.legs) else math.inf
            if t0 <= t < nxt:
                s, ds, dds = _min_jerk((t - t0) / T)
                d = p1 - p0
                low = k in self.quiet
                if t > t0 + T:
                    return p1.copy(), np.zeros(3), np.zeros(3), low
                return p0 + d * s, d * ds / T, d * dds / (T * T), low
        t0, T, p0, p1 = self.legs[-1]
        return p1.copy(), np.zeros(3), np.zeros(3), False


class _Steps:
    """Random steps: a new value uniform in [-amp, amp] after a random dwell."""

    def __init__(self, rng: np.random.Generator, amp: float, dwell: tuple[float, float]) -> None:
        self.rng = rng
        self.amp = amp
        self.dwell = dwell
        self.value = 0.0
        self.until = 0.0

    def at(self, t: float) -> float:
        if t >= self.until:
            self.value = float(self.rng.uniform(-self.amp, self.amp))
            self.until = t + float(self.rng.uniform(*self.dwell))
        return self.value


class HoldController:
    """The bank flights' controller: a PID on the position reference of ``spec`` (random
    waypoints, a low hover), feed-forward through the vehicle file, plus random attitude and
    thrust steps away from the ground; ``rng_ref`` draws the reference, ``rng_exc`` the steps.
    :meth:`command` is called at each controller tick."""

    def __init__(
        self,
        spec: FlightSpec,
        vehicle: VehicleParams,
        rng_ref: np.random.Generator,
        rng_exc: np.random.Generator,
        start: np.ndarray,
    ) -> None:
        self.spec = spec
        self.vehicle = vehicle
        self.ref = _Reference(spec, rng_ref, start)
        self.ex_roll = _Steps(rng_exc, spec.attitude_step, spec.dwell)
        self.ex_pitch = _Steps(rng_exc, spec.attitude_step, spec.dwell)
        self.ex_thrust = _Steps(rng_exc, spec.thrust_step, spec.dwell)
        self.integ = np.zeros(3)
        self.kd_m = vehicle.body.drag_kD / vehicle.body.mass

    def command(
        self, t: float, p: np.ndarray, v: np.ndarray, yaw: float, voltage: float
    ) -> tuple[float, float, float, float]:
        """(roll_cmd [rad], pitch_cmd [rad], yaw_rate_cmd [rad/s], thrust_cmd [0..1]) at time
        ``t`` [s] from the position ``p`` [m] and velocity ``v`` [m/s] (ENU), the yaw [rad] and
        the battery voltage [V]."""
        na, th = self.vehicle.attitude, self.vehicle.thrust
        p_ref, v_ref, a_ref, low = self.ref.at(t)
        err = p_ref - p
        self.integ = np.clip(self.integ + err * self.spec.control_period, -2.0, 2.0)
        a_cmd = a_ref + _KP * err + _KD * (v_ref - v) + _KI * self.integ
        a_cmd[:2] = np.clip(a_cmd[:2], -6.0, 6.0)
        a_cmd[2] = float(np.clip(a_cmd[2], -5.0, 6.0))
        f = a_cmd + np.array([0.0, 0.0, G]) + self.kd_m * v
        T_d = float(np.linalg.norm(f))
        bx, by, bz = f / T_d
        cy, sy = math.cos(yaw), math.sin(yaw)
        phi = math.asin(max(-1.0, min(1.0, -(-sy * bx + cy * by))))
        theta = math.atan2(cy * bx + sy * by, bz)
        if not low and p[2] > EXCITE_MIN_Z:
            phi += self.ex_roll.at(t)
            theta += self.ex_pitch.at(t)
            T_d += self.ex_thrust.at(t)
        lim = math.radians(35.0)
        T_c = th.a_T * T_d + th.b_T * (voltage - th.U_ref) + th.T_h
        return (
            max(-lim, min(lim, phi / na.k_roll)),
            max(-lim, min(lim, theta / na.k_pitch)),
            -2.0 * yaw,
            max(0.0, min(1.0, T_c)),
        )


EXCITE_MIN_Z = 0.7
"""[m] the lowest height at which the excitation steps are added (a thrust step of -2.5 m/s^2
sags the position hold by about 0.6 m)."""
_KP = np.array([3.0, 3.0, 4.0])
_KD = np.array([3.5, 3.5, 4.0])
_KI = np.array([0.8, 0.8, 1.5])


def fly(
    truth: EmulatorConfig,
    vehicle: VehicleParams,
    rng: np.random.Generator,
    spec: FlightSpec | None = None,
    wind: WindField | None = None,
    physics_dt: float = PHYSICS_DT,
) -> tuple[FlightLog, dict[str, np.ndarray]]:
    """Fly one synthetic flight. Returns the measured log and the ground truth (true states,
    the wind at the vehicle, the payload) for the caller's own checks."""
    spec = spec or FlightSpec()
    wind = wind or ConstantWindField()
    r_ref, r_veh, r_exc = rng.spawn(3)
    start = np.array([spec.center[0], spec.center[1], 1.2])
    veh = TruthVehicle(truth, wind, r_veh, physics_dt, position=tuple(start))
    ctrl = HoldController(spec, vehicle, r_ref, r_exc, start)
    n_sub = veh.steps_per(LOG_DT)
    n_total = round((spec.duration + spec.settle) / LOG_DT)
    n_skip = round(spec.settle / LOG_DT)
    events = sorted(spec.payload_events)
    rows: list[list[float]] = []
    truth_rows: list[list[float]] = []
    n_ctrl = veh.steps_per(spec.control_period)
    phase = round(spec.control_phase / physics_dt)
    cmd = InnerLoopCommand(0.0, 0.0, 0.0, 0.0)
    for i in range(n_total * n_sub):
        t = i * physics_dt
        log_row = i % n_sub == 0
        if log_row:
            k = i // n_sub
            t = k * LOG_DT
            while events and events[0][0] <= t - spec.settle:
                veh.set_payload(events.pop(0)[1])
            m = veh.measured()
        s = veh.truth()
        if (i - phase) % n_ctrl == 0 or i == 0:
            p, v = np.array(s.p_enu), np.array(s.v_enu)
            cmd = InnerLoopCommand(*ctrl.command(t, p, v, s.yaw, s.voltage))
        if log_row and k >= n_skip:
            rows.append(
                [t - spec.settle, *m.p_enu, *m.v_enu, m.roll, m.pitch, m.yaw, cmd.roll,
                 cmd.pitch, cmd.yaw_rate, cmd.thrust, s.voltage]
            )  # fmt: skip
            truth_rows.append(
                [*s.p_enu, *s.v_enu, s.roll, s.pitch, s.yaw, *s.wind_acc, s.payload, s.thrust]
            )
        veh.step(cmd)
    a = np.array(rows)
    names = "t x y z vx vy vz roll pitch yaw roll_cmd pitch_cmd yaw_rate_cmd thrust_cmd voltage"
    log = FlightLog({n: a[:, i] for i, n in enumerate(names.split(" "))})
    tr = np.array(truth_rows)
    tnames = "x y z vx vy vz roll pitch yaw wind_x wind_y payload thrust"
    return log, {n: tr[:, i] for i, n in enumerate(tnames.split(" "))}


def with_sensors(
    cfg: EmulatorConfig, position: float, velocity: float, attitude: float
) -> EmulatorConfig:
    """``cfg`` with other sensor noise (1 sigma: m, m/s, rad)."""
    return dataclasses.replace(cfg, sensors=SensorsConfig(position, velocity, attitude))
