"""The truth vehicle: the quadrotor the emulated autopilot flies (thesis eq. 1-6, 1-9, 1-11).

Translational dynamics, world ENU, body FLU, SI::

    m_tot vdot = F R(phi, theta, psi) e3 - m_tot g e3 - k_D v (+ effects),  plus  m_tot * w(x, y)

with ``g = 9.81``, ``m_tot = body.mass + payload``, ``w`` the wind acceleration on v_x, v_y and
the attitude from :mod:`sim_autopilot.physics.attitude` (first order plus delay).

Thrust: the wire carries ``T_c`` in 0..1; the truth inverts eq. 1-11 with its own parameters,
``T_d = (T_c - T_h - b_T (U - U_ref)) / a_T`` [m/s^2], mass-normalised to the body mass
*without* payload, so ``F = body.mass * max(T_d, 0)`` [N] (``T_c = 0`` gives no thrust) and
the acceleration is ``F / m_tot``. ``U`` is the loaded battery terminal voltage of the previous
physics step (breaks the algebraic loop thrust -> current -> voltage -> thrust; 2.5 ms).
Hover with payload therefore needs ``T_d = g m_tot / m_body``; thesis eq. 1-12,
``T_d = g + g (m_tot - m_nom) / m_tot``, is its first-order approximation in
``(m_tot - m_nom) / m_tot`` (:func:`hover_thrust_acc`, :func:`hover_thrust_acc_eq_1_12`).

Integration (one force evaluation per step, second-order accurate): the attitude lag is
advanced exactly for commands held over the step; the thrust direction is taken at the
step's mid attitude (midpoint rule); with that forcing held, the linear-drag velocity and
position are advanced with their exact solution (``v+ = v e^(-c dt) + f (1 - e^(-c dt)) / c``,
``c = k_D / m_tot``). RK4 would cost four force evaluations for a gain far below the sensor
noise at 400 Hz, and would not be exact for the first-order parts as this scheme is.

Ground at z = 0: the vehicle is on the ground when z <= 0 and the net vertical force
(thrust minus weight) is <= 0; then z = 0, v = 0, it does not slide, stands level and does
not yaw, and ``landed`` is true. It takes off when the thrust exceeds the weight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_autopilot.config import EffectsConfig, EmulatorConfig, ThrustTruth
from sim_autopilot.errors import InputError
from sim_autopilot.physics import effects as fx
from sim_autopilot.physics.attitude import AttitudeLoop
from sim_autopilot.physics.battery import Battery
from sim_autopilot.physics.frames import euler_rates_to_body_rates, wrap_angle
from sim_autopilot.wind.fields import NoiseProcess, WindField

G = 9.81  # [m/s^2], as the thesis
MAX_TILT_COMMAND = 1.4  # [rad]; roll and pitch commands are clamped here (the autopilot
# applies its own, tighter max_tilt); beyond it the first-order attitude model means nothing
CONTROL_PERIOD = 0.05  # [s] 20 Hz control; dt must divide it exactly (lockstep)
TELEMETRY_PERIOD = 0.02  # [s] 50 Hz telemetry and sysid grid; dt must divide it exactly

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class InnerLoopCommand:
    """The attitude-thrust setpoint of SET_ATTITUDE_TARGET, in the project's frames.

    ``roll``, ``pitch``: phi_d, theta_d [rad] (Z-X-Y, ENU/FLU), clamped by the vehicle to
    ``+-MAX_TILT_COMMAND``; ``yaw_rate``: psidot_d [rad/s] (ENU, counter-clockwise from above
    positive); ``thrust``: T_c normalised, clamped to 0..1. Non-finite values raise ValueError.
    """

    roll: float
    pitch: float
    yaw_rate: float
    thrust: float

    def __post_init__(self) -> None:
        if not (
            math.isfinite(self.roll)
            and math.isfinite(self.pitch)
            and math.isfinite(self.yaw_rate)
            and math.isfinite(self.thrust)
        ):
            raise ValueError(f"{self!r}: all fields must be finite")


@dataclass(frozen=True, slots=True)
class TruthState:
    """A snapshot of the vehicle (world ENU, body FLU, SI).

    ``t`` [s] simulated time; ``p_enu`` [m], ``v_enu`` [m/s]; ``a_enu`` [m/s^2] the total
    (kinematic) acceleration, mean over the last step; ``roll``, ``pitch``, ``yaw`` [rad]
    (Z-X-Y, yaw in (-pi, pi]); ``rates_flu`` body rates (p, q, r) [rad/s] from the Euler
    rates; ``voltage`` [V] loaded terminal voltage, ``current`` [A], ``soc`` [0..1];
    ``payload`` [kg] added mass; ``landed`` on the ground; ``wind_acc`` (a_x, a_y) [m/s^2] (ENU)
    the wind at the vehicle's position including noise (it does not move a landed vehicle);
    ``thrust`` [N] the total rotor thrust.
    """

    t: float
    p_enu: Vec3
    v_enu: Vec3
    a_enu: Vec3
    roll: float
    pitch: float
    yaw: float
    rates_flu: Vec3
    voltage: float
    current: float
    soc: float
    payload: float
    landed: bool
    wind_acc: tuple[float, float]
    thrust: float


def truth_thrust_acc(T_c: float, U: float, thrust: ThrustTruth, effects: EffectsConfig) -> float:
    """Thrust acceleration ``T_d`` [m/s^2] (per body mass) the truth makes of ``T_c`` (0..1) at
    terminal voltage ``U`` [V]: eq. 1-11 inverted, with ``thrust_curve`` and
    ``voltage_dependence`` when on; never negative, 0 for ``T_c <= 0``.

    (``thrust_lag`` and ``ground_effect`` act on the force afterwards.)
    """
    if T_c <= 0.0:
        return 0.0
    vd = effects.voltage_dependence
    if vd.enabled:
        T_d = (T_c - thrust.T_h) / thrust.a_T * fx.voltage_factor(U, thrust.U_ref, vd.exponent)
    else:
        T_d = (T_c - thrust.T_h - thrust.b_T * (U - thrust.U_ref)) / thrust.a_T
    tc = effects.thrust_curve
    if tc.enabled:
        T_d *= fx.thrust_curve_factor(T_c, tc.curvature, tc.T_c_ref)
    return T_d if T_d > 0.0 else 0.0


def thrust_command_for(T_d: float, U: float, thrust: ThrustTruth) -> float:
    """Eq. 1-11: the ``T_c`` that gives thrust acceleration ``T_d`` [m/s^2] at voltage ``U`` [V]
    in the effect-free map, ``a_T T_d + b_T (U - U_ref) + T_h`` (not clamped)."""
    return thrust.a_T * T_d + thrust.b_T * (U - thrust.U_ref) + thrust.T_h


def hover_thrust_acc(body_mass: float, payload: float = 0.0) -> float:
    """Exact hover thrust acceleration ``T_d = g m_tot / m_body`` [m/s^2] with ``payload`` [kg]."""
    return G * (body_mass + payload) / body_mass


def hover_thrust_acc_eq_1_12(nominal_mass: float, total_mass: float) -> float:
    """Thesis eq. 1-12, ``T_d = g (m_tot - m_nom) / m_tot + g`` [m/s^2]: the first-order
    approximation of :func:`hover_thrust_acc` (1.4 % low for +0.2 kg on 1.5 kg)."""
    return G * (total_mass - nominal_mass) / total_mass + G


def _check_dt(dt: float) -> None:
    if not (isinstance(dt, float | int) and math.isfinite(dt) and 0.0 < dt <= 0.01):
        raise ValueError(f"dt = {dt!r}: must be a number in (0, 0.01] s")
    for period in (CONTROL_PERIOD, TELEMETRY_PERIOD):
        n = round(period / dt)
        if n < 1 or abs(n * dt - period) > 1e-12:
            raise ValueError(
                f"dt = {dt!r} s must divide {period} s exactly (e.g. 0.0025, 0.002, 0.001)"
            )


class TruthVehicle:
    """The simulated quadrotor, advanced in fixed physics steps ``dt`` [s] (400 Hz default).

    ``cfg`` the truth parameters (an emulator file); ``wind`` the field it flies in; ``rng``
    the source of all its randomness (wind noise and sensor noise draw from two streams
    spawned from it, so the wind a flight sees does not depend on how often it is measured);
    ``position`` [m] (ENU, z >= 0) and ``yaw`` [rad] the initial pose, at rest; landed when
    z = 0. ``dt`` must divide 0.02 s and 0.05 s exactly (lockstep telemetry and control).
    """

    __slots__ = (
        "_T_c",
        "_a",
        "_att",
        "_battery",
        "_c_drag",
        "_cfg",
        "_cmd",
        "_decay_v",
        "_dt",
        "_f_lag",
        "_force",
        "_gain_p",
        "_gain_v",
        "_ge_on",
        "_ge_radius",
        "_inv_m",
        "_lag_decay",
        "_lag_on",
        "_landed",
        "_m_body",
        "_noise",
        "_noise_on",
        "_payload",
        "_pitch_c",
        "_qd_coef",
        "_qd_on",
        "_roll_c",
        "_sensor_rng",
        "_steps",
        "_td0",
        "_td_u",
        "_thrust_simple",
        "_vx",
        "_vy",
        "_vz",
        "_wind",
        "_wx",
        "_wy",
        "_x",
        "_y",
        "_yaw_rate_c",
        "_z",
    )

    def __init__(
        self,
        cfg: EmulatorConfig,
        wind: WindField,
        rng: np.random.Generator,
        dt: float = 0.0025,
        *,
        position: tuple[float, float, float] = (0.0, 0.0, 0.0),
        yaw: float = 0.0,
    ) -> None:
        _check_dt(dt)
        x, y, z = (float(v) for v in position)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and z >= 0.0):
            raise ValueError(f"position = {position!r}: must be finite with z >= 0 m")
        if not math.isfinite(yaw):
            raise ValueError(f"yaw = {yaw!r}: must be finite")
        self._cfg = cfg
        self._dt = float(dt)
        self._wind = wind
        wind_rng, sensor_rng = rng.spawn(2)
        self._noise = NoiseProcess(wind.noise, wind_rng)
        self._noise_on = wind.noise.std > 0.0
        self._sensor_rng = sensor_rng
        self._att = AttitudeLoop(cfg.attitude, cfg.effects, self._dt, yaw)
        self._m_body = cfg.body.mass
        self._battery = Battery(cfg.battery, self._m_body * G)
        eff = cfg.effects
        self._lag_on = eff.thrust_lag.enabled
        self._lag_decay = fx.lag_decay(eff.thrust_lag.tau, self._dt) if self._lag_on else 0.0
        self._f_lag = 0.0
        self._ge_on = eff.ground_effect.enabled
        self._ge_radius = eff.ground_effect.rotor_radius
        self._qd_on = eff.quadratic_drag.enabled
        self._qd_coef = eff.quadratic_drag.coefficient
        self._thrust_simple = not (eff.voltage_dependence.enabled or eff.thrust_curve.enabled)
        self._x, self._y, self._z = x, y, z
        self._vx = self._vy = self._vz = 0.0
        self._a: Vec3 = (0.0, 0.0, 0.0)
        self._wx = self._wy = 0.0
        self._force = 0.0
        self._landed = z == 0.0
        self._steps = 0
        self._payload = 0.0
        self._set_mass(0.0)
        self._cmd: InnerLoopCommand | None = None
        self._set_command(InnerLoopCommand(0.0, 0.0, 0.0, 0.0))

    # --- properties -------------------------------------------------------------------------

    @property
    def cfg(self) -> EmulatorConfig:
        """The truth parameters."""
        return self._cfg

    @property
    def dt(self) -> float:
        """The physics step [s]."""
        return self._dt

    @property
    def t(self) -> float:
        """Simulated time [s] (step count times dt)."""
        return self._steps * self._dt

    @property
    def step_count(self) -> int:
        """Physics steps taken."""
        return self._steps

    @property
    def landed(self) -> bool:
        """On the ground (z = 0, at rest)."""
        return self._landed

    @property
    def payload(self) -> float:
        """Added mass [kg] (negative: removed)."""
        return self._payload

    @property
    def total_mass(self) -> float:
        """``body.mass + payload`` [kg]."""
        return self._m_body + self._payload

    @property
    def voltage(self) -> float:
        """Loaded battery terminal voltage [V] the next step's thrust map uses."""
        return self._battery.voltage

    def steps_per(self, period: float) -> int:
        """Physics steps in ``period`` [s]; ValueError unless it is a whole number of steps."""
        n = round(period / self._dt)
        if n < 1 or abs(n * self._dt - period) > 1e-9 * max(1.0, period):
            raise ValueError(f"period {period!r} s is not a whole number of {self._dt} s steps")
        return n

    # --- inputs ------------------------------------------------------------------------------

    def swap_battery(self, soc: float) -> None:
        """Replace the battery by one at state of charge ``soc`` [0..1] (on the ground only:
        what an operator does between flights)."""
        if not (math.isfinite(soc) and 0.0 <= soc <= 1.0):
            raise InputError(f"soc = {soc!r}: allowed range [0, 1]")
        if not self.landed:
            raise InputError("battery swap refused: the vehicle is in the air")
        self._battery.soc = float(soc)
        self._battery.load(0.0)

    def set_payload(self, mass_kg: float) -> None:
        """Set the added mass [kg], from ``-0.5 * body.mass`` up; may change in flight."""
        if not (math.isfinite(mass_kg) and mass_kg >= -0.5 * self._m_body):
            raise InputError(
                f"payload = {mass_kg!r} kg: must be finite and >= {-0.5 * self._m_body} kg"
            )
        self._set_mass(float(mass_kg))

    def _set_mass(self, payload: float) -> None:
        self._payload = payload
        m_tot = self._m_body + payload
        self._inv_m = 1.0 / m_tot
        dt = self._dt
        c = self._cfg.body.drag_kD / m_tot  # [1/s]
        x = c * dt
        self._c_drag = c
        self._decay_v = math.exp(-x)
        if x < 1e-3:  # series of (1 - e^-x)/c and (dt - (1 - e^-x)/c)/c, exact to 1e-13
            self._gain_v = dt * (1.0 - x / 2.0 + x * x / 6.0 - x * x * x / 24.0)
            self._gain_p = dt * dt * (0.5 - x / 6.0 + x * x / 24.0 - x * x * x / 120.0)
        else:
            self._gain_v = -math.expm1(-x) / c
            self._gain_p = (dt - self._gain_v) / c

    def _set_command(self, cmd: InnerLoopCommand) -> None:
        lim = MAX_TILT_COMMAND
        self._roll_c = lim if cmd.roll > lim else -lim if cmd.roll < -lim else cmd.roll
        self._pitch_c = lim if cmd.pitch > lim else -lim if cmd.pitch < -lim else cmd.pitch
        self._yaw_rate_c = cmd.yaw_rate
        T_c = 1.0 if cmd.thrust > 1.0 else 0.0 if cmd.thrust < 0.0 else cmd.thrust
        self._T_c = T_c
        th = self._cfg.thrust
        # nominal map T_d = (T_c - T_h - b_T (U - U_ref)) / a_T = td0 + td_u * U
        self._td0 = (T_c - th.T_h + th.b_T * th.U_ref) / th.a_T
        self._td_u = -th.b_T / th.a_T
        self._cmd = cmd

    # --- dynamics ----------------------------------------------------------------------------

    def step(self, cmd: InnerLoopCommand) -> None:
        """Advance one physics step ``dt`` with ``cmd`` held over it."""
        if cmd is not self._cmd:
            self._set_command(cmd)
        dt = self._dt
        att = self._att
        landed = self._landed
        roll0 = att.roll
        pitch0 = att.pitch
        yaw0 = att.yaw
        att.step(self._roll_c, self._pitch_c, self._yaw_rate_c, landed)

        # thrust [N] from the command and the previous step's terminal voltage
        battery = self._battery
        T_c = self._T_c
        if T_c <= 0.0:
            T_d = 0.0
        elif self._thrust_simple:
            T_d = self._td0 + self._td_u * battery.voltage
            if T_d < 0.0:
                T_d = 0.0
        else:
            T_d = truth_thrust_acc(T_c, battery.voltage, self._cfg.thrust, self._cfg.effects)
        force = self._m_body * T_d
        if self._lag_on:
            force = force + (self._f_lag - force) * self._lag_decay
            self._f_lag = force
        if self._ge_on:
            force *= fx.ground_effect_gain(self._z, self._ge_radius)
        self._force = force
        battery.step(force, dt)

        # wind at the start-of-step position
        t = self._steps * dt
        wx, wy = self._wind.acc(self._x, self._y)
        if self._noise_on:
            nx, ny = self._noise.sample(t)
            wx += nx
            wy += ny
        self._wx = wx
        self._wy = wy
        self._steps += 1

        inv_m = self._inv_m
        if landed:
            if force * inv_m <= G:  # level on the ground: thrust does not exceed the weight
                self._a = (0.0, 0.0, 0.0)
                return
            self._landed = False
            bx = 0.0
            by = 0.0
            bz = 1.0
        else:
            # thrust axis at the mid-step attitude (midpoint rule)
            rm = 0.5 * (roll0 + att.roll)
            pm = 0.5 * (pitch0 + att.pitch)
            ym = yaw0 + 0.5 * dt * att.yaw_rate
            cr = math.cos(rm)
            sr = math.sin(rm)
            cp = math.cos(pm)
            sp = math.sin(pm)
            cy = math.cos(ym)
            sy = math.sin(ym)
            bx = cy * sp + sy * sr * cp
            by = sy * sp - cy * sr * cp
            bz = cr * cp

        # forcing held over the step [m/s^2]; linear drag handled exactly below
        fa = force * inv_m
        fx_ = fa * bx + wx
        fy_ = fa * by + wy
        fz_net = fa * bz - G
        fz_ = fz_net
        vx = self._vx
        vy = self._vy
        vz = self._vz
        if self._qd_on:
            qx, qy, qz = fx.quadratic_drag_force(vx, vy, vz, self._qd_coef)
            fx_ += qx * inv_m
            fy_ += qy * inv_m
            fz_ += qz * inv_m
        e = self._decay_v
        gv = self._gain_v
        gp = self._gain_p
        vx1 = vx * e + fx_ * gv
        vy1 = vy * e + fy_ * gv
        vz1 = vz * e + fz_ * gv
        x1 = self._x + vx * gv + fx_ * gp
        y1 = self._y + vy * gv + fy_ * gp
        z1 = self._z + vz * gv + fz_ * gp

        if z1 <= 0.0:
            z1 = 0.0
            if fz_net <= 0.0:  # touch-down: at rest, level
                self._landed = True
                vx1 = vy1 = vz1 = 0.0
                att.hold_level()
            elif vz1 < 0.0:
                vz1 = 0.0
        inv_dt = 1.0 / dt
        self._a = ((vx1 - vx) * inv_dt, (vy1 - vy) * inv_dt, (vz1 - vz) * inv_dt)
        self._x = x1
        self._y = y1
        self._z = z1
        self._vx = vx1
        self._vy = vy1
        self._vz = vz1

    # --- outputs -----------------------------------------------------------------------------

    def truth(self) -> TruthState:
        """The true state now."""
        att = self._att
        bat = self._battery
        return TruthState(
            t=self._steps * self._dt,
            p_enu=(self._x, self._y, self._z),
            v_enu=(self._vx, self._vy, self._vz),
            a_enu=self._a,
            roll=att.roll,
            pitch=att.pitch,
            yaw=att.yaw,
            rates_flu=euler_rates_to_body_rates(
                att.roll, att.pitch, att.roll_rate, att.pitch_rate, att.yaw_rate
            ),
            voltage=bat.voltage,
            current=bat.current,
            soc=bat.soc,
            payload=self._payload,
            landed=self._landed,
            wind_acc=(self._wx, self._wy),
            thrust=self._force,
        )

    def measured(self) -> TruthState:
        """The state estimate the autopilot streams: truth plus Gaussian noise (cfg.sensors, 1
        sigma) on position, velocity and attitude, drawn from the injected generator."""
        s = self.truth()
        sens = self._cfg.sensors
        if sens.position_noise == 0.0 and sens.velocity_noise == 0.0 and sens.attitude_noise == 0.0:
            return s
        n = self._sensor_rng.standard_normal(9).tolist()
        sp, sv, sa = sens.position_noise, sens.velocity_noise, sens.attitude_noise
        return TruthState(
            t=s.t,
            p_enu=(s.p_enu[0] + sp * n[0], s.p_enu[1] + sp * n[1], s.p_enu[2] + sp * n[2]),
            v_enu=(s.v_enu[0] + sv * n[3], s.v_enu[1] + sv * n[4], s.v_enu[2] + sv * n[5]),
            a_enu=s.a_enu,
            roll=s.roll + sa * n[6],
            pitch=s.pitch + sa * n[7],
            yaw=wrap_angle(s.yaw + sa * n[8]),
            rates_flu=s.rates_flu,
            voltage=s.voltage,
            current=s.current,
            soc=s.soc,
            payload=s.payload,
            landed=s.landed,
            wind_acc=s.wind_acc,
            thrust=s.thrust,
        )
