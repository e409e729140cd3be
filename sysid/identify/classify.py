"""Which log identifies what: read a log onto the grid and classify it (:func:`classify`).

- our MCAP recordings (``companion sysid``) carry metadata: ``axis`` = roll | pitch makes an
  attitude log of that axis, ``mass_added`` a hover-with-weights log, ``routine`` = thrust a
  thrust block-wave log. The metadata is still checked against the data: an axis whose command
  is not excited (:data:`EXCITATION_MIN_DEG`) is refused with the numbers;
- any other log (CSV, ULog, a foreign MCAP) by excitation energy on its airborne span: roll
  (pitch) when the standard deviation of ``roll_cmd`` (``pitch_cmd``) is at least
  :data:`EXCITATION_MIN_DEG` (a log exciting both axes, e.g. a figure-8, is used for both); a
  hover log when it has a ``mass_added`` column; otherwise a thrust (motion) log when the
  standard deviation of ``thrust_cmd`` is at least :data:`THRUST_EXCITATION_MIN`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from companion.telemetry.flightlog import FlightLog, FlightLogError
from sysid.fit.foptd import AXES as FIT_AXES
from sysid.logs import RepairPolicy, RepairReport, airborne, read_log
from sysid.logs.modes import offboard_window

logger = logging.getLogger(__name__)


Kind = Literal["roll", "pitch", "hover", "thrust"]

EXCITATION_MIN_DEG = 2.0
"""An attitude axis is excited when its command's standard deviation reaches this [deg]."""

THRUST_EXCITATION_MIN = 0.02
"""A foreign log excites thrust when ``thrust_cmd`` varies by this standard deviation [-]."""


@dataclass(frozen=True, slots=True)
class FlightData:
    """One log on the grid and what it is used for.

    ``kinds``: the model parts it identifies; ``reason``: how that was decided (metadata or
    excitation figures), also naming what it is not used for; ``excitation``: std of
    ``roll_cmd``, ``pitch_cmd`` [deg] and ``thrust_cmd`` [-] on the airborne span;
    ``mass_added`` [kg] of a hover log from the metadata (None: from the log's column).
    """

    path: Path
    log: FlightLog
    report: RepairReport
    metadata: Mapping[str, str]
    kinds: tuple[Kind, ...]
    reason: str
    excitation: Mapping[str, float]
    mass_added: float | None = None


def read_metadata(path: Path) -> dict[str, str]:
    """The ``windnav`` metadata of an MCAP file (empty for other files or none)."""
    if path.suffix.lower() != ".mcap":
        return {}
    from mcap.reader import make_reader

    try:
        with path.open("rb") as fh:
            for m in make_reader(fh).iter_metadata():
                if m.name == "windnav":
                    return {str(k): str(v) for k, v in m.metadata.items()}
    except Exception as exc:  # a damaged summary: the log reader reports the file itself
        logger.debug("%s: metadata not readable (%s)", path, exc)
    return {}


def excitation(log: FlightLog) -> dict[str, float]:
    """Std of ``roll_cmd``, ``pitch_cmd`` [deg] and ``thrust_cmd`` [-] on the airborne span."""
    try:
        part = airborne(log)
    except FlightLogError:
        part = log
    return {
        "roll_cmd_std_deg": math.degrees(float(np.std(part.column("roll_cmd")))),
        "pitch_cmd_std_deg": math.degrees(float(np.std(part.column("pitch_cmd")))),
        "thrust_cmd_std": float(np.std(part.column("thrust_cmd"))),
    }


def classify(
    log: FlightLog, metadata: Mapping[str, str]
) -> tuple[tuple[Kind, ...], str, dict[str, float], float | None]:
    """(kinds, reason, excitation, mass_added) of a log; see the module docstring."""
    exc = excitation(log)
    std = {"roll": exc["roll_cmd_std_deg"], "pitch": exc["pitch_cmd_std_deg"]}
    axis = metadata.get("axis")
    if axis is not None:
        if axis not in FIT_AXES:
            return (), f"metadata axis={axis!r} is not roll or pitch: not used", exc, None
        if std[axis] < EXCITATION_MIN_DEG:
            return (
                (),
                f"metadata axis={axis}, but {axis}_cmd varies by only {std[axis]:.2f} deg "
                f"(std, airborne; at least {EXCITATION_MIN_DEG:g} deg needed): not excited, "
                "not used",
                exc,
                None,
            )
        kind: Kind = "roll" if axis == "roll" else "pitch"
        return (kind,), f"metadata axis={axis} ({axis}_cmd std {std[axis]:.1f} deg)", exc, None
    if "mass_added" in metadata:
        try:
            mass = float(metadata["mass_added"])
        except ValueError:
            return (), f"metadata mass_added={metadata['mass_added']!r} is not a number", exc, None
        return ("hover",), f"metadata mass_added={mass:g} kg: hover with weights", exc, mass
    if metadata.get("routine") == "thrust":
        return ("thrust",), "metadata routine=thrust: thrust block wave", exc, None
    kinds: list[Kind] = []
    words: list[str] = []
    for ax in ("roll", "pitch"):
        if std[ax] >= EXCITATION_MIN_DEG:
            kinds.append("roll" if ax == "roll" else "pitch")
            words.append(f"{ax}_cmd std {std[ax]:.1f} deg >= {EXCITATION_MIN_DEG:g}")
        else:
            words.append(f"{ax}_cmd std {std[ax]:.2f} deg < {EXCITATION_MIN_DEG:g}: {ax} not used")
    if log.has("mass_added"):
        kinds.append("hover")
        words.append("has a mass_added column: hover with weights")
    elif exc["thrust_cmd_std"] >= THRUST_EXCITATION_MIN:
        kinds.append("thrust")
        words.append(
            f"thrust_cmd std {exc['thrust_cmd_std']:.3f} >= {THRUST_EXCITATION_MIN:g}: "
            "thrust from motion"
        )
    else:
        words.append(f"thrust_cmd std {exc['thrust_cmd_std']:.3f} < {THRUST_EXCITATION_MIN:g}")
    return tuple(kinds), "by excitation: " + "; ".join(words), exc, None


def load_flight(
    path: Path,
    *,
    dt: float = 0.02,
    column_map: Path | None = None,
    policy: RepairPolicy | None = None,
) -> FlightData:
    """Read ``path`` onto the grid ``dt`` [s] and classify it (errors name the file).

    Our MCAP recordings are cut to their OFFBOARD span (:func:`sysid.logs.modes.offboard_window`):
    before and after it the autopilot flies its own take-off, hold and landing, and the logged
    setpoints are not what the vehicle received.
    """
    use_map = column_map if path.suffix.lower() == ".csv" else None
    loaded = read_log(path, use_map, dt, policy=policy)
    log = loaded.log
    if path.suffix.lower() == ".mcap":
        window = offboard_window(path)
        if window is not None and window[0] < log.t[-1] and window[1] > log.t[0]:
            log = log.between(*window)
    meta = read_metadata(path)
    kinds, reason, exc, mass = classify(log, meta)
    return FlightData(path, log, loaded.report, meta, kinds, reason, exc, mass)
