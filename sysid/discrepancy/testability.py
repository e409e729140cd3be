"""Which causes the data can test, and why the others cannot (too short, unexcited, missing).

The sub-model rules (which attitude axes and acceleration channels can be predicted) are here;
each cause's own requirement (excitation, speed, time near the ground, ...) is its catalog
entry's ``untestable`` hook (:mod:`.causes`).

Every rule names the cause and the reason with the measured value and the requirement, so
that a bad log reads as an instruction: what to fly or log next time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sysid.discrepancy.catalog import CATALOG, CAUSE_NAMES
from sysid.discrepancy.causes.spec import DataView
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

    # translational channels
    acc_channels: list[str] = []
    acc_causes = [c for c in CAUSE_NAMES if CATALOG[c].group == "acc"]
    srcs = {tr.acc_source for tr in train}
    n_win = sum(len(tr.win_start) for tr in train)
    n_win_val = sum(len(tr.win_start) for tr in validate)
    tilt_known = all({"roll", "pitch"} <= tr.measured for tr in train)
    no_horizontal: str | None = None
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
            no_horizontal = (
                "roll/pitch not measured" if not tilt_known else "no horizontal velocity"
            )
            notes.append(
                f"horizontal acceleration not predicted ({no_horizontal}); the vertical channel "
                "assumes the recorded attitude" + ("" if tilt_known else " (level)")
            )

    # each cause's own requirement (the catalog's ``untestable``) where its sub-model can run
    data = DataView(
        train, validate, tuple(axes), tuple(acc_channels), radius, U_ref,
        velocity=srcs == {"velocity"}, no_horizontal=no_horizontal,
    )  # fmt: skip
    for name in CAUSE_NAMES:
        rule = CATALOG[name].untestable
        if name not in why and rule is not None:
            reason_c = rule(data)
            if reason_c is not None:
                why[name] = reason_c
    testable = tuple(c for c in CAUSE_NAMES if c not in why)
    untestable = tuple((c, why[c]) for c in CAUSE_NAMES if c in why)
    return Testability(tuple(axes), tuple(acc_channels), testable, untestable, tuple(notes))


def _none(reason: str) -> Testability:
    return Testability((), (), (), tuple((c, reason) for c in CAUSE_NAMES), ())
