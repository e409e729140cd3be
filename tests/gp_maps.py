"""A small exported wind map for tests that need a :class:`GPMap` but no training."""

from __future__ import annotations

import numpy as np

from companion.gp.model import GPMap


def small_map(kernel: str, points: np.ndarray, posterior_sd: float) -> GPMap:
    """Zero-mean map of both outputs with inducing ``points`` (n, 2) [m], whose variational
    covariance is ``posterior_sd`` times the identity at them (length scales 2 m, output scales
    1 and 0.5 (m/s^2)^2)."""
    n = len(points)
    return GPMap.from_arrays(
        kernel=kernel,
        Z=np.tile(points, (2, 1, 1)),
        m=np.zeros((2, n)),
        L_S=np.tile(posterior_sd * np.eye(n), (2, 1, 1)),
        lengthscale=np.full((2, 2), 2.0),
        outputscale=np.array([1.0, 0.5]),
        noise=np.full(2, 0.01),
        mean_constant=np.zeros(2),
        jitter=1e-4,
    )
