"""Roll and pitch command bounds that keep the first-order attitude lag inside a rate limit.

The MPCC's model turns the command ``u`` into the attitude ``phi`` by the lag
``phi' = (k u - phi) / tau`` (thesis eq. 1-9). An autopilot's attitude loop cannot turn
faster than its rate limit ``r_max`` (PX4: ``MC_ROLLRATE_MAX``, ``MC_PITCHRATE_MAX``, 220 deg/s
by default): a command farther than ``tau r_max`` from the attitude asks for more, and the
vehicle falls behind the model (measured on PX4 SIH, README "Flying PX4 SITL"). Bounding each
stage's command to ``|k u - phi| <= tau r_max`` keeps the plan where the lag is the truth.

The attitude ``phi`` at stage k is the warm start's (at stage 0 the predicted one, exact), so
the bound is the constraint linearised at the iterate, as the real-time iteration does with
everything else. Units: rad, s, rad/s.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def command_bounds(
    attitude: ArrayLike,
    gain: float,
    tau: float,
    rate_max: float,
    lower: ArrayLike,
    upper: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Bounds (lo, hi) (N,) [rad] on the commands of one axis.

    ``attitude`` (N,) the attitude at each stage [rad], ``gain`` ``k`` and ``tau`` [s] of the
    lag, ``rate_max`` [rad/s] the rate limit, ``lower``/``upper`` (N,) the command bounds
    otherwise. Where the rate window ``[(phi - tau r_max) / k, (phi + tau r_max) / k]`` misses
    ``[lower, upper]`` (an attitude beyond the command bounds) both bounds sit on the nearer end.
    """
    if not (gain > 0 and tau > 0 and rate_max > 0):
        raise ValueError(f"gain {gain!r}, tau {tau!r}, rate_max {rate_max!r}: must all be > 0")
    phi = np.asarray(attitude, dtype=np.float64)
    lo0 = np.broadcast_to(np.asarray(lower, dtype=np.float64), phi.shape)
    hi0 = np.broadcast_to(np.asarray(upper, dtype=np.float64), phi.shape)
    half = tau * rate_max
    lo = np.clip((phi - half) / gain, lo0, hi0)
    hi = np.clip((phi + half) / gain, lo0, hi0)
    return lo, hi


__all__ = ["command_bounds"]
