"""Safety and tracking figures of a flown lap around obstacles.

Inputs are per-sample arrays of one lap: ``errors`` [m] the distance of each flown position to
the reference path, ``clearance`` [m] its horizontal distance to the nearest obstacle minus
``r_quad + r_obst`` (negative: inside the disc the chance constraint keeps the vehicle out of).
"Near" is within ``near_m`` of that disc, "away" farther than it: the contouring error away
from the obstacle is the tracking figure without the detour round it.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import ArrayLike

NEAR_M: Final = 1.5
"""Distance [m] from the r_quad + r_obst disc within which a sample counts as near it."""


def lap_safety(errors: ArrayLike, clearance: ArrayLike, near_m: float = NEAR_M) -> dict[str, float]:
    """``entry_steps`` (samples inside the disc), ``steps_near`` (within ``near_m`` of it),
    ``contour_rmse_away_m`` (RMS of ``errors`` farther than ``near_m``; NaN if none)."""
    e = np.asarray(errors, dtype=np.float64)
    c = np.asarray(clearance, dtype=np.float64)
    if e.shape != c.shape or e.ndim != 1:
        raise ValueError(f"errors {e.shape} and clearance {c.shape}: need equal 1-D arrays")
    if not near_m > 0:
        raise ValueError(f"near_m = {near_m!r}: must be > 0 m")
    away = e[c > near_m]
    return {
        "entry_steps": int(np.sum(c < 0.0)),
        "steps_near": int(np.sum(c < near_m)),
        "contour_rmse_away_m": float(np.sqrt(np.mean(away**2))) if away.size else math.nan,
    }


def command_steps(
    commands: ArrayLike, clearance: ArrayLike, near_m: float = NEAR_M
) -> dict[str, float]:
    """How much the roll and pitch commands jump between control steps: the 90th percentile
    of the larger of ``|d roll|`` and ``|d pitch|`` [deg] over successive rows of
    ``commands`` (n, >= 2) [rad], ``command_step_p90_near_deg`` where the later sample's
    ``clearance`` (n,) [m] is within ``near_m`` of the disc, ``command_step_p90_away_deg``
    elsewhere (NaN where there are no such steps)."""
    u = np.asarray(commands, dtype=np.float64)
    c = np.asarray(clearance, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] < 2 or c.shape != (u.shape[0],):
        raise ValueError(f"commands {u.shape} and clearance {c.shape}: need (n, >= 2) and (n,)")
    step = np.degrees(np.max(np.abs(np.diff(u[:, 0:2], axis=0)), axis=1))
    near = c[1:] < near_m

    def p90(x: np.ndarray) -> float:
        return float(np.percentile(x, 90)) if x.size else math.nan

    return {
        "command_step_p90_near_deg": p90(step[near]),
        "command_step_p90_away_deg": p90(step[~near]),
    }


__all__ = ["NEAR_M", "command_steps", "lap_safety"]
