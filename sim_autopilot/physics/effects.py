"""Physical discrepancy effects of the truth (``[effects.*]`` of an emulator file).

Each effect is off by default; switched off, the truth is exactly the nominal model of
thesis eq. 1-6 / 1-9 / 1-11 (no extra floating-point operation is done). Each also has a null
value at which, switched on, it changes nothing, listed below; the tests hold both.

- ``thrust_lag`` (motor spin-up): the rotor thrust follows its command with a first-order lag
  ``Fdot = (F_cmd - F) / tau``, advanced exactly for a command held over the step. Null: tau = 0.
- ``quadratic_drag``: extra aerodynamic (parasitic) drag ``F = -c |v| v`` [N], ``c`` [kg/m]
  (``c = rho C_D A / 2``), on top of the linear rotor drag ``-k_D v``. Null: c = 0.
- ``ground_effect``: Cheeseman-Bennett thrust gain ``1 / (1 - (R / 4z)^2)`` with rotor radius R
  and rotor height z; z is clamped to ``>= R / 2`` so that the gain never exceeds 4/3 (the
  formula diverges at z = R/4; measured quadrotor gains near the ground stay around 1.2-1.4).
  The rotor height is taken as the vehicle's z. Null: R = 0.
- ``attitude_bias``: a constant offset of the attained roll and pitch (mis-calibrated IMU, CG
  offset): the attitude lag's target becomes ``k phi_d + bias``. Null: bias 0.
- ``rate_limit``: the inner loop cannot tilt faster than ``max_rate`` [rad/s] on roll and pitch.
  Null: any limit above the fastest rate flown.
- ``thrust_curve``: nonlinear thrust curve ``T_d = T_d_lin * (1 + curvature (T_c - T_c_ref))``
  (propeller/ESC nonlinearity; e.g. new propellers). Null: curvature = 0.
- ``voltage_dependence``: thrust scales with the battery voltage as ``(U / U_ref)^exponent``
  instead of the linear ``b_T (U - U_ref)`` term of eq. 1-11:
  ``T_d = (T_c - T_h) / a_T * (U / U_ref)^exponent``. Rotor thrust ~ omega^2 and omega ~ U
  suggest exponent 2; matched to the thesis' b_T at hover it is
  ``-b_T U_ref / (a_T g) = 2.05`` (:func:`equivalent_voltage_exponent`). Null: exponent 0 when
  the truth's b_T is 0 (the map then has no voltage term, either way).
- ``attitude_response``: roll and pitch follow a second-order loop
  ``y'' = omega_n^2 (k phi_d + bias - y) - 2 zeta omega_n y'`` (natural frequency omega_n
  [rad/s], damping zeta) after the same delay, in place of the first-order lag, advanced
  exactly for a command held over the step (:func:`second_order_step`); with ``rate_limit``
  the rate ``y'`` is clipped after each step. A real PX4's attitude loop (P on the angle
  feeding a PID on the rate) is of this kind. Null: none at finite omega_n (as omega_n grows
  with ``2 zeta / omega_n = tau`` held, it tends to the first-order lag).

The functions are plain-float helpers the vehicle calls per physics step only for the
effects that are on.
"""

from __future__ import annotations

import math

from sim_autopilot.config import EffectsConfig, ThrustTruth


def enabled_effects(effects: EffectsConfig) -> tuple[str, ...]:
    """Names of the effects that are switched on, in catalog order."""
    names = (
        "thrust_lag",
        "quadratic_drag",
        "ground_effect",
        "attitude_bias",
        "rate_limit",
        "thrust_curve",
        "voltage_dependence",
        "attitude_response",
    )
    return tuple(n for n in names if getattr(effects, n).enabled)


def lag_decay(tau: float, dt: float) -> float:
    """Per-step decay ``exp(-dt / tau)`` of a first-order lag (tau [s], dt [s]); 0 for tau = 0."""
    if tau < 0.0 or dt <= 0.0:
        raise ValueError(f"tau = {tau!r} s, dt = {dt!r} s: need tau >= 0 and dt > 0")
    return 0.0 if tau == 0.0 else math.exp(-dt / tau)


def ground_effect_gain(z: float, rotor_radius: float) -> float:
    """Cheeseman-Bennett thrust gain [-] at rotor height ``z`` [m] for rotor radius [m].

    ``1 / (1 - (R / 4z)^2)`` with ``z >= R / 2``, hence within [1, 4/3]; 1 for R = 0.
    """
    if rotor_radius <= 0.0:
        return 1.0
    z_min = 0.5 * rotor_radius
    ratio = rotor_radius / (4.0 * (z if z > z_min else z_min))
    return 1.0 / (1.0 - ratio * ratio)


def quadratic_drag_force(
    vx: float, vy: float, vz: float, coefficient: float
) -> tuple[float, float, float]:
    """Quadratic drag ``-c |v| v`` [N] (ENU) at velocity ``v`` [m/s] (ENU), c [kg/m]."""
    k = -coefficient * math.sqrt(vx * vx + vy * vy + vz * vz)
    return k * vx, k * vy, k * vz


def rate_limit_step(max_rate: float, dt: float) -> float:
    """The largest attitude change [rad] allowed in one step ``dt`` [s] at ``max_rate`` [rad/s]."""
    if max_rate <= 0.0:
        raise ValueError(f"max_rate = {max_rate!r} rad/s: must be > 0")
    return max_rate * dt


def thrust_curve_factor(T_c: float, curvature: float, T_c_ref: float) -> float:
    """Gain ``1 + curvature (T_c - T_c_ref)`` [-] of the nonlinear thrust curve (T_c in 0..1)."""
    return 1.0 + curvature * (T_c - T_c_ref)


def voltage_factor(U: float, U_ref: float, exponent: float) -> float:
    """Thrust scale ``(U / U_ref)^exponent`` [-] at terminal voltage ``U`` [V] (0 for U <= 0)."""
    if exponent == 0.0:
        return 1.0
    return (U / U_ref) ** exponent if U > 0.0 else 0.0


def equivalent_voltage_exponent(thrust: ThrustTruth, T_d: float = 9.81) -> float:
    """The exponent of ``voltage_dependence`` whose slope dT_d/dU at ``U_ref`` equals the linear
    map's ``-b_T / a_T`` at thrust acceleration ``T_d`` [m/s^2] (hover by default)."""
    return -thrust.b_T * thrust.U_ref / (thrust.a_T * T_d)


Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def _mat_mul(a: Matrix3, b: Matrix3) -> Matrix3:
    return tuple(  # type: ignore[return-value]
        tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)) for i in range(3)
    )


def _expm3(m: Matrix3) -> Matrix3:
    """``exp(m)`` of a 3 x 3 matrix: scaling and squaring of a 20-term Taylor series."""
    norm = max(sum(abs(x) for x in row) for row in m)
    sq = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    scale = 0.5**sq
    a = tuple(tuple(x * scale for x in row) for row in m)
    eye: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    out = [list(r) for r in eye]
    term: Matrix3 = eye
    for n in range(1, 21):
        term = _mat_mul(term, a)  # type: ignore[arg-type]
        term = tuple(tuple(x / n for x in row) for row in term)  # type: ignore[assignment]
        for i in range(3):
            for j in range(3):
                out[i][j] += term[i][j]
    res: Matrix3 = tuple(tuple(r) for r in out)  # type: ignore[assignment]
    for _ in range(sq):
        res = _mat_mul(res, res)
    return res


def second_order_step(
    omega_n: float, zeta: float, dt: float
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """One exact step ``dt`` [s] of ``y'' = omega_n^2 (u - y) - 2 zeta omega_n y'`` with ``u``
    held: rows ``(Phi_11, Phi_12, Gamma_1)``, ``(Phi_21, Phi_22, Gamma_2)`` so that
    ``y+ = Phi_11 y + Phi_12 y' + Gamma_1 u`` and ``y'+ = Phi_21 y + Phi_22 y' + Gamma_2 u``."""
    if omega_n <= 0.0 or zeta <= 0.0 or dt <= 0.0:
        raise ValueError(
            f"omega_n = {omega_n!r} rad/s, zeta = {zeta!r}, dt = {dt!r} s: all must be > 0"
        )
    w2 = omega_n * omega_n
    m: Matrix3 = (
        (0.0, dt, 0.0),
        (-w2 * dt, -2.0 * zeta * omega_n * dt, w2 * dt),
        (0.0, 0.0, 0.0),
    )
    e = _expm3(m)
    return (e[0][0], e[0][1], e[0][2]), (e[1][0], e[1][1], e[1][2])
