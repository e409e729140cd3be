"""The autopilot's estimate errors: what PX4's EKF2 shows on the SIH quadrotor.

Measured on PX4 v1.16 SITL + SIH (``../shared/px4_sih``):
- standing on the ground for 15 s, LOCAL_POSITION_NED z wandered between -0.47 and -0.26 m,
  and home was set 0.6 m above the local origin;
- in an MPCC lap against SIH's truth (HIL_STATE_QUATERNION, 2026-12-24), the horizontal
  velocity was off by 0.11-0.12 m/s (1 sigma per axis, correlation time 0.55 s) and the
  horizontal position by 6-7 cm (about 1-3 s) around an offset of up to 0.37 m; the two
  errors are not each other's integral, so the estimate's velocity and the derivative of its
  position disagree.

The emulator models each as a seeded Ornstein-Uhlenbeck offset on one axis of the estimate
(on the ground and in the air alike): stationary standard deviation ``sigma``, time constant
``tau`` [s], exact discretisation at step ``dt`` [s].
"""

from __future__ import annotations

import math

import numpy as np


class DriftOffset:
    """A slow random offset of one estimated quantity; ``sigma = 0`` gives exactly zero."""

    def __init__(self, rng: np.random.Generator, sigma: float, tau: float, dt: float) -> None:
        if sigma < 0.0 or tau <= 0.0 or dt <= 0.0:
            raise ValueError(f"DriftOffset: sigma={sigma}, tau={tau}, dt={dt}: need >=0, >0, >0")
        self._rng = rng
        self._a = math.exp(-dt / tau)
        self._b = sigma * math.sqrt(1.0 - self._a * self._a)
        self.offset = 0.0 if sigma == 0.0 else float(rng.normal(0.0, sigma))

    def step(self) -> float:
        """Advance one step and return the offset (the unit of ``sigma``)."""
        if self._b > 0.0:
            self.offset = self._a * self.offset + self._b * float(self._rng.standard_normal())
        return self.offset
