"""Causes of the mass: a constant payload (the vehicle file's mass is wrong) and a payload
change during a flight (an event: a mass step at an unknown time in each log). The replay is
:func:`..model.inverse_mass`: ``m = m_b + payload``, plus ``dm`` after the log's ``t_change``
(thrust is normalised by the file's mass ``m_b``, as in the emulator)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from companion.config import VehicleParams
from sysid.discrepancy.causes.spec import Cause, DataView, Event, FitView, Hidden, Params, ParamSpec
from sysid.discrepancy.causes.thrust import unexcited_thrust
from sysid.discrepancy.data import Track


def _mass_hidden(vehicle: VehicleParams, rng: np.random.Generator, sg: float) -> Hidden:
    # a payload: the emulator normalises thrust by the body mass, as the vehicle file
    m = vehicle.body.mass
    return Hidden(
        "mass",
        lambda c, s: c,
        (0.002, 0.5) if sg > 0 else (0.002, 0.25),
        True,
        lambda s: {"mass": sg * s * m},
        payload=lambda s, i: ((-1.0, sg * s * m),),
        info={"sign": sg},
    )


MASS = Cause(
    "mass",
    "parameter",
    "acc",
    (ParamSpec("payload", "mass", "kg", -0.5, 3.0, relative_to="body_mass", fd_step=1e-3),),
    "acc_z",
    "thrust acceleration",
    "acceleration residual proportional to the thrust (and a little to the drag): a heavier or "
    "lighter vehicle than the file",
    order=6,
    null=lambda v: {"payload": 0.0},
    generator=_mass_hidden,
    size_channel="acc_z",
    separated_by=(
        (
            "thrust_scale",
            "a hover with a known added mass (sysid's hover-with-weights routine): the hover "
            "command then moves by the mass ratio",
        ),
    ),
    refit=False,  # with a_T and k_D free, a constant mass is not identifiable
    untestable=unexcited_thrust,
    starts=lambda view, P: [{"payload": f * view.prob.ctx.m_body} for f in (-0.2, 0.1, 0.3)],
    # the file's mass is the total; its a_T is rescaled by the mass ratio (extend.base_values)
    vehicle_file=lambda P, m_b: {"thrust.a_T": P["a_T"], "body.mass": m_b + P["payload"]},
)

# -- payload change -------------------------------------------------------------------------------


def change_window(tr: Track) -> tuple[float, float]:
    """Where a payload change may lie in a log [s]: after the first tenth of its airborne time
    (earlier, a step is indistinguishable from a constant mass) up to just past its end (no
    change in this log)."""
    t0 = float(tr.t[tr.segments[0][0]])
    t1 = float(tr.t[tr.segments[-1][1] - 1])
    return t0 + 0.1 * (t1 - t0), t1 + tr.h


def _payload_start(view: FitView, P: Params) -> list[dict[str, float]]:
    """Change time per log from a scan of the vertical residual (a mass step scales the
    thrust acceleration), then the shared step by least squares."""
    ctx = view.prob.ctx
    m0 = ctx.m_body + P["payload"]
    out: dict[str, float] = {}
    num = den = 0.0
    for tr in view.prob.train:
        if not len(tr.win_start):
            out[f"t_change@{tr.index}"] = float(tr.t[-1])
            continue
        meas, pred = view.acc_windows(tr, P)
        r = meas[:, 2] - pred[:, 2]
        g = -view.thrust_windows(tr, P) / m0
        tw = tr.t[tr.win_start]
        # SSE reduction of r = beta g 1[t > tau] for tau at each window start
        rg = np.cumsum((r * g)[::-1])[::-1]
        gg = np.cumsum((g * g)[::-1])[::-1]
        gain = rg * rg / np.maximum(gg, 1e-12)
        gain[tw < change_window(tr)[0]] = 0.0  # a change at the very start is a mass
        i = int(np.argmax(gain))
        out[f"t_change@{tr.index}"] = float(tw[i])
        num += float(rg[i])
        den += float(gg[i])
    dm = num / den if den > 0 else 0.1 * ctx.m_body
    lo, hi = view.bounds["dm"]
    out["dm"] = min(max(dm, lo), hi)
    return [out]


def _adapt(view: FitView, P: Params, tracks: Sequence[Track]) -> dict[str, float]:
    """Change times on logs the step was not fitted on (one scan per log with the fitted step
    held)."""
    Q = dict(P)
    if Q.get("dm", 0.0) == 0.0:
        return Q
    for tr in tracks:
        key = f"t_change@{tr.index}"
        if key in Q and tr in view.prob.train:
            continue
        if not len(tr.win_start):
            Q[key] = float(tr.t[-1])
            continue
        lo, hi = change_window(tr)
        best = (math.inf, hi)
        tw = tr.t[tr.win_start]
        grid = np.concatenate([tw[tw >= lo], [hi]])
        for tc in grid[:: max(1, len(grid) // 200)]:
            Q[key] = float(tc)
            meas, pred = view.acc_windows(tr, Q)
            sse = float(np.sum((meas[:, 2] - pred[:, 2]) ** 2))
            if sse < best[0]:
                best = (sse, float(tc))
        Q[key] = best[1]
    return Q


def _short_logs(data: DataView) -> str | None:
    short = [tr.name for tr in data.train if tr.duration < 10.0]
    if short:
        return f"logs too short to place a mass step ({', '.join(short)} < 10 s airborne)"
    return None


def _payload_hidden(vehicle: VehicleParams, rng: np.random.Generator, sg: float) -> Hidden:
    m = vehicle.body.mass
    fracs = rng.uniform(0.25, 0.75, size=8)
    return Hidden(
        "payload_change",
        lambda c, s: c,
        (0.002, 0.5) if sg > 0 else (0.002, 0.3),
        True,
        lambda s: {"delta_mass": sg * s * m},
        payload=lambda s, i: ((float(fracs[i]), sg * s * m),),  # time: fraction
        info={"sign": sg, "fractions": fracs.tolist()},
    )


def _note(parameters: Mapping[str, float]) -> list[str]:
    dm = parameters["delta_mass"]
    times = {k: v for k, v in parameters.items() if k.startswith("t_change")}
    return [
        f"# payload_change: a mass step of {dm:+.4g} kg in each log ({times}); not a file",
        "# parameter: fly the emulator with --payload or PARAM_SET SIM_PAYLOAD_KG.",
    ]


PAYLOAD_CHANGE = Cause(
    "payload_change",
    "structural",
    "acc",
    (ParamSpec("dm", "delta_mass", "kg", -0.5, 3.0, relative_to="body_mass", fd_step=1e-3),),
    "acc_z",
    "time",
    "vertical acceleration residual that steps at one time in a log and stays (a payload "
    "picked up or dropped)",
    order=14,
    null=lambda v: {"dm": 0.0},
    generator=_payload_hidden,
    size_channel="acc_z",
    untestable=_short_logs,
    starts=_payload_start,
    event=Event(
        "t_change@",
        keys=lambda tracks: tuple(f"t_change@{tr.index}" for tr in tracks),
        window=change_window,
        adapt=_adapt,
        fd_step=lambda h: 0.5 * h,
    ),
    note=_note,
)

CAUSES = (MASS, PAYLOAD_CHANGE)
