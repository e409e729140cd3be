"""A wind field: a horizontal force that depends on the position. Fitted here as a smooth map
(Gaussian radial basis over x, y plus a constant, :class:`..model.WindBasis`; the replay is
:func:`..model.wind_acc`) only to show that it is there: model it with the GP disturbance map
(companion.gp). Its coefficients enter linearly and are solved by least squares."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np

from companion.config import VehicleParams
from sim_autopilot.wind.fields import Fan, WindField, rasterise_fans
from sysid.discrepancy.causes.spec import Cause, DataView, FitView, Hidden, Params, ParamSpec
from sysid.discrepancy.data import FloatArray, Track, window_mean

if TYPE_CHECKING:
    from sysid.discrepancy.model import Context
    from sysid.discrepancy.selection import Problem

LIMIT = 50.0
"""Bound of a wind-map coefficient [m/s^2]."""


def wind_acc(x: FloatArray, y: FloatArray, P: Params, ctx: Context) -> FloatArray | None:
    """The wind map's acceleration (n, 2) [m/s^2] at positions, or None when it is off."""
    if "wind_x@0" not in P:
        return None
    k = ctx.wind.size
    cx = np.array([P[f"wind_x@{i}"] for i in range(k)])
    cy = np.array([P[f"wind_y@{i}"] for i in range(k)])
    Phi = ctx.wind.features(x, y)
    out: FloatArray = np.column_stack([Phi @ cx, Phi @ cy])
    return out


def _term(
    P: Params, ctx: Context, v: FloatArray, vv: FloatArray, p: FloatArray, inv_m: FloatArray
) -> FloatArray | None:
    w = wind_acc(p[:, 0], p[:, 1], P, ctx)
    if w is None:
        return None
    out: FloatArray = np.column_stack([w, np.zeros(len(w))])
    return out


def _keys(view: FitView) -> tuple[str, ...]:
    k = view.prob.ctx.wind.size
    return tuple(f"wind_x@{i}" for i in range(k)) + tuple(f"wind_y@{i}" for i in range(k))


def _bounds(prob: Problem) -> dict[str, tuple[float, float]]:
    size = prob.ctx.wind.size
    out: dict[str, tuple[float, float]] = {}
    for i in range(size):
        out[f"wind_x@{i}"] = (-LIMIT, LIMIT)
        out[f"wind_y@{i}"] = (-LIMIT, LIMIT)
    return out


def _features(view: FitView, tracks: Sequence[Track]) -> FloatArray:
    rows = []
    for tr in tracks:
        if not len(tr.win_start):
            continue
        phi = view.prob.ctx.wind.features(tr.p_mid[:, 0], tr.p_mid[:, 1])
        rows.append(window_mean(phi, tr.win_start, tr.window))
    out: FloatArray = np.concatenate(rows) if rows else np.zeros((0, view.prob.ctx.wind.size))
    return out


def _solve(view: FitView, P: Params) -> dict[str, float]:
    """Wind coefficients by ridge least squares on the horizontal residual."""
    ctx = view.prob.ctx
    Phi = _features(view, view.prob.train)
    res = view.train_residuals(P, ("acc_x", "acc_y"))
    out: dict[str, float] = {}
    A = Phi.T @ Phi + 1e-6 * len(Phi) * np.eye(Phi.shape[1])
    for axis in ("x", "y"):
        r = res.cat(f"acc_{axis}")
        base = np.array([P.get(f"wind_{axis}@{i}", 0.0) for i in range(ctx.wind.size)])
        coef = np.linalg.solve(A, Phi.T @ r) + base
        for i, v in enumerate(coef.tolist()):
            out[f"wind_{axis}@{i}"] = float(np.clip(v, -LIMIT, LIMIT))
    return out


def _q(x: FloatArray, lo: float, hi: float) -> float:
    return float(np.quantile(x, hi) - np.quantile(x, lo)) if len(x) else 0.0


def _untestable(data: DataView) -> str | None:
    if "acc_x" not in data.acc_channels:
        return f"needs the horizontal acceleration channels ({data.no_horizontal})"
    px = np.concatenate([tr.p_mid[tr.win_start, 0] for tr in data.train])
    py = np.concatenate([tr.p_mid[tr.win_start, 1] for tr in data.train])
    span = max(_q(px, 0.02, 0.98), _q(py, 0.02, 0.98))
    if span < 1.0:
        return f"the flight covers too little ground ({span:.2f} m < 1 m)"
    return None


def draw_fan(rng: np.random.Generator) -> tuple[float, float, float, float, float]:
    """A bank fan's shape: its position ``fx, fy`` [m] 4.5-6 m from the field's centre, the
    direction it blows [rad] (towards the centre, +-0.4 rad), its spread [rad] and decay
    length [m]; the strength is the hidden magnitude."""
    ang = rng.uniform(0.0, 2.0 * math.pi)
    dist = rng.uniform(4.5, 6.0)
    fx, fy = dist * math.cos(ang), dist * math.sin(ang)
    direction = ang + math.pi + rng.uniform(-0.4, 0.4)
    spread = math.radians(rng.uniform(10.0, 25.0))
    decay = rng.uniform(6.0, 14.0)
    return fx, fy, direction, spread, decay


def fan_field(fan: tuple[float, float, float, float, float], strength: float) -> WindField:
    """The wind field of a fan of :func:`draw_fan` at ``strength`` [m/s]."""
    fx, fy, direction, spread, decay = fan
    return rasterise_fans([Fan(fx, fy, direction, strength, spread, decay, 1.5)])


def _hidden(vehicle: VehicleParams, rng: np.random.Generator, sg: float) -> Hidden:
    fan = draw_fan(rng)

    def field_(s: float) -> WindField:
        return fan_field(fan, s)

    def along_path(truths: Sequence[Mapping[str, FloatArray]]) -> dict[str, float]:
        w = np.concatenate([np.hypot(t["wind_x"], t["wind_y"]) for t in truths])
        return {"rms_acc": float(np.sqrt(np.mean(w * w)))}

    return Hidden(
        "wind",
        lambda c, s: c,
        (0.01, 8.0),
        True,
        lambda s: {"rms_acc": s},  # replaced by the RMS along the flights
        wind=field_,
        info={"fan": fan},
        expected_from_truth=along_path,
    )


def _note(parameters: Mapping[str, float]) -> list[str]:
    return [
        f"# wind: a position-dependent horizontal force, RMS {parameters['rms_acc']:.3g}"
        " m/s^2 along the flown path;",
        "# hand it over to the GP disturbance map (companion gp), not to this file.",
    ]


WIND = Cause(
    "wind",
    "structural",
    "acc",
    (ParamSpec("wind_rms", "rms_acc", "m/s^2", 0.0, LIMIT),),
    "acc_xy",
    "position",
    "horizontal acceleration residual that depends on where the vehicle is, not on how it "
    "flies: a wind field (hand it over to the GP disturbance map)",
    order=15,
    null=lambda v: {},
    acc_term=_term,
    generator=_hidden,
    size_channel="acc_xy",
    untestable=_untestable,
    keys=_keys,
    bounds=_bounds,
    fd_step=lambda key, h: 1e-3 if key.startswith(("wind_x@", "wind_y@")) else None,
    solve=_solve,
    note=_note,
)

CAUSES = (WIND,)
