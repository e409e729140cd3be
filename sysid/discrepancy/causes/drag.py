"""Causes of the drag: linear drag ``-k_D v`` (a vehicle-file value) and quadratic drag
``-c |v| v`` (an emulator effect). The replay is :func:`..model.interval_acc`."""

from __future__ import annotations

import dataclasses

import numpy as np

from sim_autopilot.config import QuadraticDrag
from sysid.discrepancy.causes.spec import Cause, DataView, Hidden, Params, ParamSpec, from_null
from sysid.discrepancy.data import FloatArray, Track, window_mean

rep = dataclasses.replace


def _linear(
    P: Params, ctx: object, v: FloatArray, vv: FloatArray, p: FloatArray, inv_m: FloatArray
) -> FloatArray | None:
    """``-k_D v / m``."""
    kD = P["kD"]
    if kD == 0.0:
        return None
    out: FloatArray = -((kD * inv_m)[:, None] * v)
    return out


def _quadratic(
    P: Params, ctx: object, v: FloatArray, vv: FloatArray, p: FloatArray, inv_m: FloatArray
) -> FloatArray | None:
    """``-c |v| v / m``."""
    c = P["quad_c"]
    if c == 0.0:
        return None
    out: FloatArray = -((c * inv_m)[:, None] * vv)
    return out


def _speed98(data: DataView) -> float:
    sp = np.concatenate([np.linalg.norm(tr.v_mid[tr.win_start], axis=1) for tr in data.train])
    return float(np.quantile(sp, 0.98)) if len(sp) else 0.0


def _linear_untestable(data: DataView) -> str | None:
    if not data.velocity:
        return "velocity not recorded: drag needs it"
    vmax = _speed98(data)
    if vmax < 0.5:
        return f"too slow for drag (98 % speed {vmax:.2f} m/s < 0.5 m/s)"
    return None


def _quadratic_untestable(data: DataView) -> str | None:
    if not data.velocity:
        return "velocity not recorded: drag needs it"
    vmax = _speed98(data)
    if vmax < 1.0:
        return f"too slow to tell quadratic from linear drag (98 % speed {vmax:.2f} m/s < 1.0 m/s)"
    return None


def _velocity_signature(tr: Track, i: int, P: Params, ctx: object) -> FloatArray:
    """The velocity [m/s] along axis ``i`` per window."""
    return window_mean(tr.v_mid[:, i], tr.win_start, tr.window)


LINEAR_DRAG = Cause(
    "linear_drag",
    "parameter",
    "acc",
    (ParamSpec("kD", "drag_kD", "kg/s", 0.0, 10.0, fd_step=1e-3),),
    "acc",
    "velocity",
    "acceleration residual proportional to the velocity, opposing it",
    order=7,
    null=lambda v: {"kD": v.body.drag_kD},
    acc_term=_linear,
    generator=lambda v, rng, sg: Hidden(
        "linear_drag",
        lambda c, s: rep(c, body=rep(c.body, drag_kD=v.body.drag_kD * (1 + sg * s))),
        (0.02, 3.0) if sg > 0 else (0.02, 0.9),
        True,
        lambda s: {"drag_kD": v.body.drag_kD * sg * s},
        info={"sign": sg},
    ),
    size_channel="acc",
    signature_of=_velocity_signature,
    starts=from_null,
    separated_by=(("quadratic_drag", "steady legs at several speeds (1 to 5 m/s)"),),
    untestable=_linear_untestable,
    vehicle_file=lambda P, m_b: {"body.drag_kD": P["kD"]},
)


def _speed_velocity_signature(tr: Track, i: int, P: Params, ctx: object) -> FloatArray:
    """``|v| v`` [m^2/s^2] along axis ``i`` per window."""
    return window_mean(tr.vv_mid[:, i], tr.win_start, tr.window)


QUADRATIC_DRAG = Cause(
    "quadratic_drag",
    "structural",
    "acc",
    (ParamSpec("quad_c", "coefficient", "kg/m", 0.0, 5.0, fd_step=1e-3),),
    "acc",
    "speed times velocity",
    "acceleration residual growing with the square of the speed, opposing the velocity",
    order=9,
    null=lambda v: {"quad_c": 0.0},
    acc_term=_quadratic,
    generator=lambda v, rng, sg: Hidden(
        "quadratic_drag",
        lambda c, s: rep(c, effects=rep(c.effects, quadratic_drag=QuadraticDrag(True, s))),
        (0.001, 0.3),
        True,
        lambda s: {"coefficient": s},
    ),
    size_channel="acc",
    signature_of=_speed_velocity_signature,
    emulator=lambda e: {"quad_c": e.quadratic_drag.coefficient} if e.quadratic_drag.enabled else {},
    untestable=_quadratic_untestable,
    starts=lambda view, P: [{"quad_c": f * view.prob.ctx.m_body} for f in (0.003, 0.02, 0.07, 0.2)],
    emulator_table=lambda P, ctx: ("quadratic_drag", {"coefficient": P["quad_c"]}),
)

CAUSES = (LINEAR_DRAG, QUADRATIC_DRAG)
