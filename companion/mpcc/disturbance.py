"""Offset-free correction: the horizontal acceleration the prediction model misses, online.

Without a wind map the MPCC predicts with the nominal model alone, and in a steady wind its
plans are wrong by the same acceleration at every step: a bias. The tightening
(:mod:`companion.mpcc.tightening`) measures that bias as prediction error and counts it as
spread on both sides, so the ellipsoidal constraint's ellipses grow along the wind until no
plan round the obstacle clears them (README, "Not met: the ellipsoidal constraint without the
GP"). Offset-free MPC (Pannocchia and Rawlings 2003; Maeder, Borrelli and Morari 2009) puts
such a bias into the *model* instead, as a disturbance state estimated from what the model
failed to predict.

Each control step ``k-1 -> k`` (``h`` seconds) gives one raw estimate, the residual the GP
samples use (:mod:`companion.gp.disturbance`), here on the controller's own prediction::

    r_k = d_hat_{k-1} + (v_k - v_hat_k) / h      on the horizontal axes  [m/s^2]

with ``v_hat_k`` the velocity predicted from the measured state at ``k-1`` under the commands
already sent (delay included), the GP mean and ``d_hat_{k-1}``. A first-order low-pass of time
constant ``tau`` (backward Euler, ``alpha = h / (tau + h)``) smooths it::

    d_hat_k = d_hat_{k-1} + alpha (r_k - d_hat_{k-1}),   |d_hat_k| <= limit

The MPCC adds ``d_hat`` to the GP mean (its constant term), constant over the horizon and in
the delay prediction. What the tightening then measures is what the estimate misses: the
change of the wind along the plan and the filter's lag.

Units: m/s^2, s; axes those of the model's disturbance (ENU x, y).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def low_pass_step(
    estimate: ArrayLike, raw: ArrayLike, h: float, tau: float, limit: float
) -> FloatArray:
    """One step (``h`` [s]) of the first-order low-pass of time constant ``tau`` [s] from
    ``estimate`` towards ``raw`` (module docstring), its norm clipped to ``limit``."""
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"h = {h!r}: must be > 0 s")
    if not (math.isfinite(tau) and tau >= 0):
        raise ValueError(f"tau = {tau!r}: must be >= 0 s")
    if not limit >= 0:
        raise ValueError(f"limit = {limit!r}: must be >= 0 m/s^2")
    d = np.asarray(estimate, dtype=np.float64)
    out: FloatArray = d + h / (tau + h) * (np.asarray(raw, dtype=np.float64) - d)
    norm = float(np.linalg.norm(out))
    if norm > limit:
        out = out * (limit / norm)
    return out


class DisturbanceEstimator:
    """The filtered horizontal disturbance ``d_hat`` (2,) [m/s^2] (module docstring).

    ``tau_s`` [s] the filter's time constant, ``limit`` [m/s^2] the largest ``|d_hat|``,
    ``max_gap_s`` [s]: a step longer than this (a pause, a reset) restarts from the current
    estimate without updating it.
    """

    def __init__(self, tau_s: float, limit: float, max_gap_s: float = 0.5) -> None:
        if not (math.isfinite(tau_s) and tau_s > 0):
            raise ValueError(f"tau_s = {tau_s!r}: must be > 0 s")
        self.tau_s = float(tau_s)
        self.limit = float(limit)
        self.max_gap_s = float(max_gap_s)
        self.estimate: FloatArray = np.zeros(2)
        self.updates = 0

    def reset(self) -> None:
        """Forget the estimate (zero)."""
        self.estimate = np.zeros(2)
        self.updates = 0

    def update(self, h: float, v_measured: ArrayLike, v_predicted: ArrayLike) -> FloatArray:
        """Take one step of ``h`` [s]: the measured and the predicted horizontal velocity
        (2,) [m/s] at its end, the prediction made with the current estimate."""
        if not 0 < h <= self.max_gap_s:
            return self.estimate
        dv = np.asarray(v_measured, dtype=np.float64)[:2] - np.asarray(v_predicted)[:2]
        if not np.all(np.isfinite(dv)):
            return self.estimate
        self.estimate = low_pass_step(
            self.estimate, self.estimate + dv / h, h, self.tau_s, self.limit
        )
        self.updates += 1
        return self.estimate


__all__ = ["DisturbanceEstimator", "low_pass_step"]
