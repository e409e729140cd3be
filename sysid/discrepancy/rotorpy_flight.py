"""The RotorPy bridge: RotorPy's ``Multirotor`` flown with our command abstraction, logged.

RotorPy (PyPI ``rotorpy``) is an independent physics engine: rigid body with quaternion
attitude, first-order motor speed dynamics (``tau_m``), thrust ``k_eta w^2`` per rotor, rotor
drag ``-w k_d v_local`` per hub (the H force; ``k_z`` on the body z axis), parasitic drag
``-|v| C_D v`` (body axes), wind as the air's velocity in the airspeed, and a geometric (SO(3))
PD attitude loop ``M = J (-kp_att e_R - kd_att w) + w x J w`` behind its ``cmd_ctatt``
abstraction (collective thrust [N] + attitude quaternion). None of it is first order plus delay.

What the bridge adds (our side of the wire, as an autopilot would):

- **thrust**: ``T_c`` in 0..1 is mapped linearly onto the collective thrust,
  ``F = T_c * full_thrust`` [N] (a linearised ESC/thrust model, PX4 ``THR_MDL_FAC``
  tuned; PX4 SIH too maps thrust linearly with ``T_h = 0``). No battery: the log's voltage
  is a constant ``U_REF``.
- **attitude**: roll and pitch setpoints (Z-X-Y, ENU/FLU as the project) and the integrated
  yaw-rate setpoint make the ``cmd_ctatt`` quaternion. The *autopilot* (the mixer and the
  attitude gains, a second ``Multirotor`` that only computes motor speed commands) may differ
  from the *body* (the physics): a propeller with another ``k_eta`` than the mixer assumes,
  other attitude gains.
- **integration**: fixed-step RK4 of RotorPy's own state derivative (``Multirotor._s_dot_fn``)
  at :data:`PHYSICS_DT`, motor commands held over each step, quaternion renormalised (what
  ``Multirotor.step`` does with an adaptive RK45, 10 times slower here).
- **sensors**: the log records position, velocity and Z-X-Y angles with white noise
  (:data:`NOISE`), 50 Hz, the commands held, as :mod:`.synth` does.

The controller that flies it is :mod:`.synth`'s (the same waypoints, minimum-jerk legs, low
hover, random attitude and thrust steps, feed-forward through the vehicle file it is given).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import VehicleParams
from companion.telemetry.flightlog import FlightLog
from sysid.discrepancy.synth import LOG_DT, FlightSpec, HoldController

PHYSICS_DT = 0.005  # [s] RK4 step (200 Hz; divides the 50 Hz log and the 20 Hz control)
U_REF = 14.5  # [V] the constant voltage written to the logs (RotorPy has no battery)
G = 9.81  # [m/s^2] RotorPy's gravity
NOISE = {"position": 0.005, "velocity": 0.01, "attitude": 0.003}
"""Sensor noise, 1 sigma [m, m/s, rad] (the bank's)."""
FULL_SCALE = 2.5
"""Full-scale collective thrust of the nominal vehicle over its weight [-] (hover at 0.4)."""

WindVelocity = Callable[[float, float], tuple[float, float]]
"""The air's horizontal velocity [m/s] (ENU) at a position x, y [m]."""


def nominal_params() -> dict[str, Any]:
    """RotorPy's AscTec Hummingbird (``rotorpy.vehicles.hummingbird_params``) with the aero
    terms our model class has no base parameter for removed or made isotropic: parasitic drag
    ``C_D`` 0 (hidden as ``quadratic_drag``), translational lift ``k_h`` 0 (no catalog cause),
    the inflow drag ``k_z`` equal to the rotor drag ``k_d`` (the vehicle file's drag is one
    ``k_D`` on all axes). Everything else (mass 0.5 kg, inertia, ``k_eta``, ``tau_m`` 5 ms,
    ``kp_att`` 544, ``kd_att`` 46.64: a critically damped loop at 23 rad/s) is RotorPy's."""
    from rotorpy.vehicles.hummingbird_params import quad_params

    p: dict[str, Any] = copy.deepcopy(quad_params)
    p.update(c_Dx=0.0, c_Dy=0.0, c_Dz=0.0, k_h=0.0, k_z=p["k_d"])
    return p


@dataclass(frozen=True)
class RotorpyTruth:
    """One RotorPy vehicle as flown: ``body`` the physics' parameters (RotorPy's
    ``quad_params`` keys), ``autopilot`` the mixer's and attitude loop's (the same keys; only
    ``k_eta``, ``k_m``, inertia, ``kp_att``, ``kd_att`` and the rotor geometry matter),
    ``full_thrust`` [N] the collective thrust at ``T_c = 1``, ``wind`` the air's velocity
    field (None: still air)."""

    body: Mapping[str, Any]
    autopilot: Mapping[str, Any]
    full_thrust: float
    wind: WindVelocity | None = None
    info: dict[str, Any] = field(default_factory=dict)


def nominal_truth() -> RotorpyTruth:
    """The nominal vehicle: :func:`nominal_params` for body and autopilot, full scale
    :data:`FULL_SCALE` times its weight."""
    p = nominal_params()
    return RotorpyTruth(p, copy.deepcopy(p), FULL_SCALE * p["mass"] * G)


def euler_zxy(q_xyzw: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a unit scalar-last quaternion, ``R = Rz(yaw) Rx(roll)
    Ry(pitch)`` (closed form: scipy's ``Rotation`` costs 60 us a call, once per step here)."""
    x, y, z, w = (float(c) for c in q_xyzw)
    r21 = 2.0 * (y * z + x * w)
    roll = math.asin(max(-1.0, min(1.0, r21)))
    pitch = math.atan2(-2.0 * (x * z - y * w), 1.0 - 2.0 * (x * x + y * y))
    yaw = math.atan2(-2.0 * (x * y - z * w), 1.0 - 2.0 * (x * x + z * z))
    return roll, pitch, yaw


def quat_zxy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Scalar-last quaternion of ``R = Rz(yaw) Rx(roll) Ry(pitch)`` [rad]."""
    cz, sz = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cx, sx = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cy, sy = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    # (cz + sz k)(cx + sx i)(cy + sy j)
    w = cz * cx * cy - sz * sx * sy
    x = cz * sx * cy - sz * cx * sy
    y = cz * cx * sy + sz * sx * cy
    z = sz * cx * cy + cz * sx * sy
    return np.array([x, y, z, w])


class Bridge:
    """RotorPy stepped with our command abstraction (module docstring).

    ``position`` [m] (ENU) at rest, level, rotors at hover speed. :meth:`step` advances
    ``PHYSICS_DT`` with a command held; :meth:`set_payload` adds mass [kg] at the centre of
    mass (inertia unchanged)."""

    def __init__(self, truth: RotorpyTruth, position: tuple[float, float, float]) -> None:
        from rotorpy.vehicles.multirotor import Multirotor

        self.truth = truth
        self.body = Multirotor(dict(truth.body), control_abstraction="cmd_ctatt")
        self.autopilot = Multirotor(dict(truth.autopilot), control_abstraction="cmd_ctatt")
        self.m_body = float(truth.body["mass"])
        w_h = math.sqrt(self.m_body * G / (4.0 * float(truth.body["k_eta"])))
        self.state: dict[str, np.ndarray] = {
            "x": np.array(position, dtype=float),
            "v": np.zeros(3),
            "q": np.array([0.0, 0.0, 0.0, 1.0]),
            "w": np.zeros(3),
            "wind": np.zeros(3),
            "rotor_speeds": np.full(4, w_h),
        }
        self.yaw_sp = 0.0
        self.payload = 0.0

    def set_payload(self, mass: float) -> None:
        """Carry ``mass`` [kg] on top of the body (RotorPy's mass and weight)."""
        self.payload = mass
        self.body.mass = self.m_body + mass
        self.body.weight = np.array([0.0, 0.0, -self.body.mass * self.body.g])

    def wind_at(self, x: float, y: float) -> tuple[float, float]:
        """The air's velocity [m/s] (ENU) at x, y [m]."""
        return (0.0, 0.0) if self.truth.wind is None else self.truth.wind(x, y)

    def step(self, roll: float, pitch: float, yaw_rate: float, thrust: float) -> None:
        """Advance :data:`PHYSICS_DT` [s] with the setpoint held: angles [rad], yaw rate
        [rad/s], normalised thrust ``T_c`` [0..1]."""
        from rotorpy.vehicles.multirotor import Multirotor

        self.yaw_sp += yaw_rate * PHYSICS_DT
        s = self.state
        wx, wy = self.wind_at(float(s["x"][0]), float(s["x"][1]))
        s["wind"] = np.array([wx, wy, 0.0])
        control = {
            "cmd_thrust": min(max(thrust, 0.0), 1.0) * self.truth.full_thrust,
            "cmd_q": quat_zxy(roll, pitch, self.yaw_sp),
        }
        cmd = self.autopilot.get_cmd_motor_speeds(s, control)
        cmd = np.clip(cmd, self.body.rotor_speed_min, self.body.rotor_speed_max)
        y = Multirotor._pack_state(s)
        h = PHYSICS_DT

        def f(y: np.ndarray) -> np.ndarray:
            return np.asarray(self.body._s_dot_fn(0.0, y, cmd), dtype=float)

        k1 = f(y)
        k2 = f(y + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * k2)
        k4 = f(y + h * k3)
        y = y + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        out = Multirotor._unpack_state(y)
        out["q"] = out["q"] / np.linalg.norm(out["q"])
        out["wind"] = s["wind"]
        self.state = out

    def thrust_acc_of(self, s: Mapping[str, np.ndarray]) -> float:
        """Collective thrust over the body mass [m/s^2] at the state's rotor speeds."""
        k = float(self.truth.body["k_eta"])
        return float(k * np.sum(np.asarray(s["rotor_speeds"]) ** 2) / self.m_body)


def fly(
    truth: RotorpyTruth,
    vehicle: VehicleParams,
    rng: np.random.Generator,
    spec: FlightSpec | None = None,
    noise: bool = True,
) -> tuple[FlightLog, dict[str, np.ndarray]]:
    """Fly one flight of ``spec`` with RotorPy as the truth and :mod:`.synth`'s controller
    (feed-forward through ``vehicle``, the vehicle file). Returns the measured log (exact 50 Hz
    grid, commands held) and the ground truth per row (``x y z vx vy vz roll pitch yaw``,
    ``wind_acc`` [m/s^2] the rotor-drag force of the wind over the mass, ``payload`` [kg])."""
    spec = spec or FlightSpec()
    r_ref, r_sens, r_exc = rng.spawn(3)
    start = np.array([spec.center[0], spec.center[1], 1.2])
    br = Bridge(truth, (float(start[0]), float(start[1]), float(start[2])))
    ctrl = HoldController(spec, vehicle, r_ref, r_exc, start)
    n_sub = round(LOG_DT / PHYSICS_DT)
    n_ctrl = round(spec.control_period / PHYSICS_DT)
    phase = round(spec.control_phase / PHYSICS_DT)
    n_total = round((spec.duration + spec.settle) / LOG_DT)
    n_skip = round(spec.settle / LOG_DT)
    events = sorted(spec.payload_events)
    nz = NOISE if noise else dict.fromkeys(NOISE, 0.0)
    k_d = float(truth.body.get("k_d", 0.0))
    rows: list[list[float]] = []
    truth_rows: list[list[float]] = []
    cmd = (0.0, 0.0, 0.0, 0.0)
    for i in range(n_total * n_sub):
        t = i * PHYSICS_DT
        s = br.state
        p, v = np.asarray(s["x"]), np.asarray(s["v"])
        roll, pitch, yaw = euler_zxy(np.asarray(s["q"]))
        log_row = i % n_sub == 0
        if log_row:
            while events and events[0][0] <= t - spec.settle:
                br.set_payload(events.pop(0)[1])
        if (i - phase) % n_ctrl == 0 or i == 0:
            cmd = ctrl.command(t, p, v, yaw, U_REF)
        if log_row and i // n_sub >= n_skip:
            m_p = p + r_sens.normal(0.0, nz["position"], 3)
            m_v = v + r_sens.normal(0.0, nz["velocity"], 3)
            m_a = np.array([roll, pitch, yaw]) + r_sens.normal(0.0, nz["attitude"], 3)
            rows.append([t - spec.settle, *m_p, *m_v, *m_a, *cmd, U_REF])
            wx, wy = br.wind_at(float(p[0]), float(p[1]))
            w_acc = k_d * float(np.sum(s["rotor_speeds"])) * math.hypot(wx, wy) / br.body.mass
            truth_rows.append([*p, *v, roll, pitch, yaw, w_acc, br.payload])
        br.step(*cmd)
    a = np.array(rows)
    names = "t x y z vx vy vz roll pitch yaw roll_cmd pitch_cmd yaw_rate_cmd thrust_cmd voltage"
    log = FlightLog({n: a[:, j] for j, n in enumerate(names.split(" "))})
    tr = np.array(truth_rows)
    tnames = "x y z vx vy vz roll pitch yaw wind_acc payload"
    return log, {n: tr[:, j] for j, n in enumerate(tnames.split(" "))}
