"""Which causes the data can test, and why the others cannot (too short, unexcited, missing).

Every rule names the cause and the reason with the measured value and the requirement, so
that a bad log reads as an instruction: what to fly or log next time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sysid.discrepancy.catalog import CATALOG, CAUSE_NAMES
from sysid.discrepancy.data import Track

MIN_VALIDATE_S = 2.0
"""Airborne validation time [s] below which nothing is tested (the bootstrap of the validation
gain needs two of its 1 s blocks). How much *training* data a cause needs is not a fixed time:
it depends on the effect the data show (:func:`.checks.resolvable`, applied by diagnose)."""
MIN_CMD_STD_DEG = 0.5
"""Attitude command spread [deg] below which an axis is unexcited."""
MIN_WINDOWS = 10
"""Acceleration windows (0.1 s each) below which the translational model cannot be fitted."""


@dataclass(frozen=True, slots=True)
class Testability:
    """What can be tested: attitude axes, acceleration channels, causes, and why not."""

    axes: tuple[str, ...]
    acc_channels: tuple[str, ...]
    testable: tuple[str, ...]
    untestable: tuple[tuple[str, str], ...]
    notes: tuple[str, ...]


def _q(x: np.ndarray, lo: float, hi: float) -> float:
    return float(np.quantile(x, hi) - np.quantile(x, lo)) if len(x) else 0.0


def assess(
    train: Sequence[Track], validate: Sequence[Track], radius: float, U_ref: float
) -> Testability:
    """Decide per cause (see the module docstring). ``radius`` [m] is the vehicle's radius."""
    why: dict[str, str] = {}
    notes: list[str] = []
    t_val = sum(tr.duration for tr in validate)
    if not train:
        return _none("no usable training log (none airborne)")
    if not validate:
        return _none("no usable validation log (none airborne): the gates need one")
    if t_val < MIN_VALIDATE_S:
        return _none(f"validation data too short: {t_val:.1f} s airborne < {MIN_VALIDATE_S:.0f} s")

    # attitude axes
    axes: list[str] = []
    axis_why: dict[str, str] = {}
    for ax in ("roll", "pitch"):
        bad = [tr for tr in train if ax not in tr.measured]
        if bad:
            axis_why[ax] = f"no measured {ax} angle: {bad[0].why_missing(ax)}"
            continue
        bad = [tr for tr in train if f"{ax}_cmd" not in tr.measured]
        if bad:
            axis_why[ax] = f"no {ax} command: {bad[0].why_missing(ax + '_cmd')}"
            continue
        cmd = np.concatenate([tr.cols[f"{ax}_cmd"][tr.att_mask] for tr in train])
        sd = math.degrees(float(np.std(cmd))) if len(cmd) else 0.0
        if sd < MIN_CMD_STD_DEG:
            axis_why[ax] = f"{ax} command unexcited (std {sd:.2f} deg < {MIN_CMD_STD_DEG} deg)"
            continue
        if not all(ax in tr.measured for tr in validate):
            axis_why[ax] = f"{ax} angle not measured on the validation logs"
            continue
        axes.append(ax)
    att_causes = [c for c in CAUSE_NAMES if CATALOG[c].group == "attitude"]
    if not axes:
        reason = "; ".join(axis_why[a] for a in ("roll", "pitch"))
        for c in att_causes:
            why[c] = reason
    else:
        for r in axis_why.values():
            notes.append(f"attitude causes tested on {', '.join(axes)} only: {r}")
        steps = 0
        for ax in axes:
            for tr in train:
                du = np.abs(np.diff(tr.cols[f"{ax}_cmd"]))[tr.att_mask[1:]]
                steps += int(np.sum(du > math.radians(1.0)))
        if steps < 5:
            for c in ("delay", "attitude_time_constant", "rate_limit"):
                why[c] = (
                    f"the attitude command hardly changes ({steps} changes above 1 deg per "
                    "sample): transients are needed to see a delay, a time constant or a rate "
                    "limit"
                )

    # translational channels
    acc_channels: list[str] = []
    acc_causes = [c for c in CAUSE_NAMES if CATALOG[c].group == "acc"]
    srcs = {tr.acc_source for tr in train}
    n_win = sum(len(tr.win_start) for tr in train)
    n_win_val = sum(len(tr.win_start) for tr in validate)
    tilt_known = all({"roll", "pitch"} <= tr.measured for tr in train)
    if None in srcs:
        reason = "no velocity and no acceleration recorded: the translational model has no output"
        for c in acc_causes:
            why[c] = reason
    elif not all("thrust_cmd" in tr.measured for tr in train):
        first = next(tr for tr in train if "thrust_cmd" not in tr.measured)
        for c in acc_causes:
            why[c] = f"the thrust model has no input: {first.why_missing('thrust_cmd')}"
    elif n_win < MIN_WINDOWS or n_win_val < MIN_WINDOWS // 2:
        for c in acc_causes:
            why[c] = (
                f"too few unsaturated airborne acceleration windows ({n_win} training, "
                f"{n_win_val} validation; need {MIN_WINDOWS} and {MIN_WINDOWS // 2})"
            )
    else:
        acc_channels.append("acc_z")
        horizontal = srcs == {"velocity"} or all({"ax", "ay"} <= tr.measured for tr in train)
        if horizontal and tilt_known:
            acc_channels[:0] = ["acc_x", "acc_y"]
        else:
            r = "roll/pitch not measured" if not tilt_known else "no horizontal velocity"
            notes.append(
                f"horizontal acceleration not predicted ({r}); the vertical channel assumes "
                "the recorded attitude" + ("" if tilt_known else " (level)")
            )
            why["wind"] = f"needs the horizontal acceleration channels ({r})"
        tc = np.concatenate([tr.Tc[tr.win_start] for tr in train])
        spread = _q(tc, 0.05, 0.95)
        if spread < 0.03:
            for c in ("thrust_scale", "mass", "thrust_curve"):
                why[c] = (
                    f"thrust command hardly varies (5-95 % range {spread:.3f} < 0.03): a slope "
                    "cannot be told from an offset; fly thrust steps"
                )
        elif spread < 0.06:
            why["thrust_curve"] = (
                f"thrust command range {spread:.3f} < 0.06: too narrow to see a curvature"
            )
        bad = [tr for tr in train if "voltage" not in tr.measured]
        if bad:
            why["thrust_voltage"] = f"no battery voltage: {bad[0].why_missing('voltage')}"
        else:
            volts = np.concatenate([tr.U[tr.win_start] for tr in train])
            u_span = float(np.ptp(volts))
            if u_span < 0.01 * U_ref:
                why["thrust_voltage"] = (
                    f"battery voltage hardly varies ({u_span:.3f} V < 1 % of {U_ref} V): fly "
                    "logs at different charge"
                )
        vel = srcs == {"velocity"}
        if not vel:
            for c in ("linear_drag", "quadratic_drag"):
                why[c] = "velocity not recorded: drag needs it"
        else:
            sp = np.concatenate([np.linalg.norm(tr.v_mid[tr.win_start], axis=1) for tr in train])
            vmax = float(np.quantile(sp, 0.98)) if len(sp) else 0.0
            if vmax < 0.5:
                why["linear_drag"] = f"too slow for drag (98 % speed {vmax:.2f} m/s < 0.5 m/s)"
            if vmax < 1.0:
                why["quadratic_drag"] = (
                    f"too slow to tell quadratic from linear drag (98 % speed {vmax:.2f} m/s "
                    "< 1.0 m/s)"
                )
        z = np.concatenate([tr.p_mid[tr.win_start, 2] for tr in train])
        low = int(np.sum(z < radius))
        if low < 20:
            why["ground_effect"] = (
                f"not enough flight near the ground ({low} windows of 0.1 s below {radius:.2f} "
                "m, need 20)"
            )
        dtc = np.concatenate([np.diff(tr.Tc)[tr.interval_ok[1:]] for tr in train])
        if len(dtc) == 0 or float(np.std(dtc)) < 2e-4:
            why["thrust_lag"] = "the thrust command does not change quickly enough to see a lag"
        short = [tr.name for tr in train if tr.duration < 10.0]
        if short:
            why["payload_change"] = (
                f"logs too short to place a mass step ({', '.join(short)} < 10 s airborne)"
            )
        if "wind" not in why:
            px = np.concatenate([tr.p_mid[tr.win_start, 0] for tr in train])
            py = np.concatenate([tr.p_mid[tr.win_start, 1] for tr in train])
            span = max(_q(px, 0.02, 0.98), _q(py, 0.02, 0.98))
            if span < 1.0:
                why["wind"] = f"the flight covers too little ground ({span:.2f} m < 1 m)"
    testable = tuple(c for c in CAUSE_NAMES if c not in why)
    untestable = tuple((c, why[c]) for c in CAUSE_NAMES if c in why)
    return Testability(tuple(axes), tuple(acc_channels), testable, untestable, tuple(notes))


def _none(reason: str) -> Testability:
    return Testability((), (), (), tuple((c, reason) for c in CAUSE_NAMES), ())
