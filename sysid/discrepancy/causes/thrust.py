"""Causes of the thrust: scale, offset and voltage sensitivity of the thrust map (vehicle-file
values, eq. 1-11); thrust lag, thrust curve and ground effect (emulator effects). The replay is
:func:`..model.thrust_series` and :func:`..model.interval_acc`; the thrust curve, the lag
and the ground effect enter it through their entries' ``thrust_shape``, ``thrust_filter`` and
``thrust_gain``."""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.signal import lfilter

from companion.config import VehicleParams
from sim_autopilot.config import EffectsConfig, GroundEffect, ThrustCurve, ThrustLag
from sysid.discrepancy.causes.spec import (
    Cause,
    DataView,
    Hidden,
    Params,
    ParamSpec,
    from_null,
    hover_command,
)
from sysid.discrepancy.data import FloatArray, Track, window_mean

if TYPE_CHECKING:
    from sysid.discrepancy.model import Context

rep = dataclasses.replace


def _q(x: np.ndarray, lo: float, hi: float) -> float:
    return float(np.quantile(x, hi) - np.quantile(x, lo)) if len(x) else 0.0


def thrust_spread(data: DataView) -> float:
    """5-95 % range of the thrust command over the training windows [-]."""
    tc = np.concatenate([tr.Tc[tr.win_start] for tr in data.train])
    return _q(tc, 0.05, 0.95)


def unexcited_thrust(data: DataView) -> str | None:
    """A slope of the thrust map needs the thrust command to vary."""
    spread = thrust_spread(data)
    if spread < 0.03:
        return (
            f"thrust command hardly varies (5-95 % range {spread:.3f} < 0.03): a slope cannot "
            "be told from an offset; fly thrust steps"
        )
    return None


# -- the thrust map -------------------------------------------------------------------------------


def _scale_hidden(vehicle: VehicleParams, rng: np.random.Generator, sg: float) -> Hidden:
    th = vehicle.thrust
    return Hidden(
        "thrust_scale",
        lambda c, s: rep(c, thrust=rep(c.thrust, a_T=th.a_T * (1 + sg * s))),
        (0.001, 0.25) if sg > 0 else (0.001, 0.2),
        True,
        lambda s: {"a_T": th.a_T * sg * s},
        info={"sign": sg},
    )


THRUST_SCALE = Cause(
    "thrust_scale",
    "parameter",
    "acc",
    (
        ParamSpec(
            "a_T",
            "a_T",
            "1/(m/s^2)",
            0.25,
            4.0,
            relative_to="nominal",
            fd_step=1e-5,
            fd_relative=True,
        ),
    ),
    "acc_z",
    "thrust acceleration",
    "vertical acceleration residual proportional to the thrust acceleration",
    order=3,
    null=lambda v: {"a_T": v.thrust.a_T},
    generator=_scale_hidden,
    size_channel="acc_z",
    starts=from_null,
    untestable=unexcited_thrust,
    vehicle_file=lambda P, m_b: {"thrust.a_T": P["a_T"]},
)

THRUST_OFFSET = Cause(
    "thrust_offset",
    "parameter",
    "acc",
    (ParamSpec("T_h", "T_h", "-", 0.01, 0.99, fd_step=1e-4),),
    "acc_z",
    "constant",
    "constant vertical acceleration residual (hover command off)",
    order=4,
    null=lambda v: {"T_h": v.thrust.T_h},
    generator=lambda v, rng, sg: Hidden(
        "thrust_offset",
        lambda c, s: rep(c, thrust=rep(c.thrust, T_h=v.thrust.T_h + sg * s)),
        (0.0002, 0.05),
        True,
        lambda s: {"T_h": sg * s},
        info={"sign": sg},
    ),
    size_channel="acc_z",
    starts=from_null,
    vehicle_file=lambda P, m_b: {"thrust.T_h": P["T_h"]},
)


def _voltage_untestable(data: DataView) -> str | None:
    bad = [tr for tr in data.train if "voltage" not in tr.measured]
    if bad:
        return f"no battery voltage: {bad[0].why_missing('voltage')}"
    volts = np.concatenate([tr.U[tr.win_start] for tr in data.train])
    u_span = float(np.ptp(volts))
    if u_span < 0.01 * data.U_ref:
        return (
            f"battery voltage hardly varies ({u_span:.3f} V < 1 % of {data.U_ref} V): fly logs "
            "at different charge"
        )
    return None


def _voltage_emulator(e: EffectsConfig) -> dict[str, float]:
    vd = e.voltage_dependence
    return {"volt_exp": vd.exponent} if vd.enabled else {}


def _voltage_signature(tr: Track, i: int, P: Params, ctx: object) -> FloatArray:
    """The battery voltage [V] per window."""
    return window_mean(tr.U, tr.win_start, tr.window)


THRUST_VOLTAGE = Cause(
    "thrust_voltage",
    "parameter",
    "acc",
    (ParamSpec("b_T", "b_T", "1/V", -1.0, 1.0, fd_step=1e-4),),
    "acc_z",
    "battery voltage",
    "vertical acceleration residual that follows the battery voltage",
    order=5,
    null=lambda v: {"b_T": v.thrust.b_T, "volt_exp": 0.0},
    generator=lambda v, rng, sg: Hidden(
        "thrust_voltage",
        lambda c, s: rep(c, thrust=rep(c.thrust, b_T=v.thrust.b_T + sg * s)),
        (0.0005, 0.04),
        True,
        lambda s: {"b_T": sg * s},
        info={"sign": sg},
    ),
    size_channel="acc_z",
    signature_of=_voltage_signature,
    starts=from_null,
    # the emulator's power-law voltage map (effects.voltage_dependence): (U / U_ref)^exponent
    alt_params=(ParamSpec("volt_exp", "exponent", "-", 0.0, 6.0, fd_step=1e-3),),
    emulator=_voltage_emulator,
    context=lambda ctx, e: rep(ctx, voltage_power=e.voltage_dependence.enabled),
    untestable=_voltage_untestable,
    keys=lambda view: ("volt_exp",) if view.prob.ctx.voltage_power else ("b_T",),
    vehicle_file=lambda P, m_b: {"thrust.b_T": P["b_T"]},
    emulator_table=lambda P, ctx: (
        ("voltage_dependence", {"exponent": P["volt_exp"]}) if ctx.voltage_power else None
    ),
)

# -- thrust lag -----------------------------------------------------------------------------------


def lag_interval_mean(F: FloatArray, tau: float, h: float) -> FloatArray:
    """Mean over each interval of a first-order lag of the held input ``F`` (starts settled)."""
    if tau <= 0.0 or len(F) == 0:
        return F
    a = math.exp(-h / tau)
    L0 = float(F[0])
    L_next = lfilter([1.0 - a], [1.0, -a], F, zi=[a * L0])[0]  # state at each interval's end
    L_start = np.concatenate([[L0], L_next[:-1]])
    out: FloatArray = F + (L_start - F) * (tau * (1.0 - a) / h)
    return out


def _lag(Td: FloatArray, P: Params, h: float) -> FloatArray | None:
    tau = P["lag_tau"]
    return lag_interval_mean(Td, tau, h) if tau > 0.0 else None


def _lag_untestable(data: DataView) -> str | None:
    dtc = np.concatenate([np.diff(tr.Tc)[tr.interval_ok[1:]] for tr in data.train])
    if len(dtc) == 0 or float(np.std(dtc)) < 2e-4:
        return "the thrust command does not change quickly enough to see a lag"
    return None


THRUST_LAG = Cause(
    "thrust_lag",
    "structural",
    "acc",
    (ParamSpec("lag_tau", "tau", "s", 0.0, 1.0, timing=True, fd_step=1e-3),),
    "acc_z",
    "thrust command rate",
    "vertical acceleration residual opposite to the rate of the thrust command (the thrust "
    "arrives late)",
    order=8,
    null=lambda v: {"lag_tau": 0.0},
    thrust_filter=_lag,
    generator=lambda v, rng, sg: Hidden(
        "thrust_lag",
        lambda c, s: rep(c, effects=rep(c.effects, thrust_lag=ThrustLag(True, s))),
        (0.002, 0.2),
        True,
        lambda s: {"tau": s},
    ),
    size_channel="acc_z",
    emulator=lambda e: {"lag_tau": e.thrust_lag.tau} if e.thrust_lag.enabled else {},
    untestable=_lag_untestable,
    starts=lambda view, P: [{"lag_tau": v} for v in (0.01, 0.03, 0.08, 0.2)],
    emulator_table=lambda P, ctx: ("thrust_lag", {"tau": P["lag_tau"]}),
)

# -- thrust curve ---------------------------------------------------------------------------------


def _curve(Td: FloatArray, Tc: FloatArray, P: Params, ctx: Context) -> FloatArray | None:
    """``T_d (1 + curvature (T_c - T_c_ref))``."""
    kappa = P["curvature"]
    if kappa == 0.0:
        return None
    out: FloatArray = Td * (1.0 + kappa * (Tc - ctx.T_c_ref))
    return out


def _curve_untestable(data: DataView) -> str | None:
    spread = thrust_spread(data)
    if spread < 0.03:
        return unexcited_thrust(data)
    if spread < 0.06:
        return f"thrust command range {spread:.3f} < 0.06: too narrow to see a curvature"
    return None


def _curve_hidden(vehicle: VehicleParams, rng: np.random.Generator, sg: float) -> Hidden:
    ref = hover_command(vehicle)
    return Hidden(
        "thrust_curve",
        lambda c, s: rep(c, effects=rep(c.effects, thrust_curve=ThrustCurve(True, sg * s, ref))),
        (0.01, 2.5),
        True,
        lambda s: {"curvature": sg * s},
        info={"sign": sg},
    )


def _command_signature(tr: Track, i: int, P: Params, ctx: object) -> FloatArray:
    """The thrust command [-] per window."""
    return window_mean(tr.Tc, tr.win_start, tr.window)


THRUST_CURVE = Cause(
    "thrust_curve",
    "structural",
    "acc",
    (ParamSpec("curvature", "curvature", "-", -3.0, 3.0, fd_step=1e-3),),
    "acc_z",
    "thrust command",
    "vertical acceleration residual that grows with the distance of the command from hover "
    "(nonlinear thrust curve)",
    order=13,
    null=lambda v: {"curvature": 0.0},
    thrust_shape=_curve,
    generator=_curve_hidden,
    size_channel="acc_z",
    signature_of=_command_signature,
    emulator=lambda e: {"curvature": e.thrust_curve.curvature} if e.thrust_curve.enabled else {},
    context=lambda ctx, e: (
        rep(ctx, T_c_ref=e.thrust_curve.T_c_ref) if e.thrust_curve.enabled else ctx
    ),
    untestable=_curve_untestable,
    starts=lambda view, P: [{"curvature": v} for v in (-1.0, -0.3, 0.3, 1.0)],
    emulator_table=lambda P, ctx: (
        "thrust_curve",
        {"curvature": P["curvature"], "T_c_ref": ctx.T_c_ref},
    ),
)

# -- ground effect --------------------------------------------------------------------------------


def ground_gain(z: FloatArray, R2: float) -> FloatArray:
    """Cheeseman-Bennett gain at rotor height ``z`` [m] for ``R2`` = rotor radius squared [m^2],
    with ``z`` clamped to ``R / 2`` as the emulator does."""
    if R2 <= 0.0:
        return np.ones_like(z)
    R = math.sqrt(R2)
    zc = np.maximum(z, 0.5 * R)
    out: FloatArray = 1.0 / (1.0 - R2 / (16.0 * zc * zc))
    return out


def _ground(z: FloatArray, P: Params) -> FloatArray | None:
    R2 = P["ge_R2"]
    return ground_gain(z, R2) if R2 > 0.0 else None


def _ground_untestable(data: DataView) -> str | None:
    z = np.concatenate([tr.p_mid[tr.win_start, 2] for tr in data.train])
    low = int(np.sum(z < data.radius))
    if low < 20:
        return (
            f"not enough flight near the ground ({low} windows of 0.1 s below "
            f"{data.radius:.2f} m, need 20)"
        )
    return None


def _altitude_signature(tr: Track, i: int, P: Params, ctx: object) -> FloatArray:
    """The altitude [m] per window."""
    return window_mean(tr.p_mid[:, 2], tr.win_start, tr.window)


GROUND_EFFECT = Cause(
    "ground_effect",
    "structural",
    "acc",
    (ParamSpec("ge_R2", "rotor_radius", "m", 0.0, 1.0, transform="sqrt", fd_step=1e-4),),
    "acc_z",
    "altitude",
    "upward vertical acceleration residual near the ground only (z of a few rotor radii)",
    order=10,
    null=lambda v: {"ge_R2": 0.0},
    thrust_gain=_ground,
    generator=lambda v, rng, sg: Hidden(
        "ground_effect",
        lambda c, s: rep(c, effects=rep(c.effects, ground_effect=GroundEffect(True, s))),
        (0.01, 0.3),
        True,
        lambda s: {"rotor_radius": s},
    ),
    size_channel="acc_z",
    signature_of=_altitude_signature,
    emulator=lambda e: (
        {"ge_R2": e.ground_effect.rotor_radius**2} if e.ground_effect.enabled else {}
    ),
    untestable=_ground_untestable,
    starts=lambda view, P: [{"ge_R2": (f * view.prob.radius) ** 2} for f in (0.1, 0.25, 0.5, 1.0)],
    emulator_table=lambda P, ctx: (
        "ground_effect",
        {"rotor_radius": math.sqrt(max(P["ge_R2"], 0.0))},
    ),
)

CAUSES = (THRUST_SCALE, THRUST_OFFSET, THRUST_VOLTAGE, THRUST_LAG, THRUST_CURVE, GROUND_EFFECT)
