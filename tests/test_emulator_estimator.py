"""The emulator's altitude-estimate drift (sim_autopilot.autopilot.estimator): known answers."""

from __future__ import annotations

import numpy as np
import pytest

from sim_autopilot.autopilot.estimator import AltitudeDrift


def drift_series(seed: int, sigma: float, tau: float, n: int, dt: float = 0.005) -> np.ndarray:
    d = AltitudeDrift(np.random.default_rng(seed), sigma, tau, dt)
    return np.array([d.step() for _ in range(n)])


def test_off_is_exactly_zero() -> None:
    assert not drift_series(1, 0.0, 20.0, 1000).any()


def test_same_seed_same_drift_other_seed_other_drift() -> None:
    a, b = drift_series(3, 0.15, 20.0, 2000), drift_series(3, 0.15, 20.0, 2000)
    c = drift_series(4, 0.15, 20.0, 2000)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_stationary_spread_and_slowness() -> None:
    """Over many time constants the spread is sigma; within 1 s it moves only centimetres
    (PX4 SIH on the ground: a few tenths of a metre over 15 s)."""
    x = drift_series(7, 0.15, 2.0, 400_000, dt=0.01)  # 4000 s = 2000 tau
    assert x.std() == pytest.approx(0.15, rel=0.1)
    slow = drift_series(7, 0.15, 20.0, 100_000, dt=0.01)
    step_1s = np.abs(slow[100:] - slow[:-100])
    assert np.percentile(step_1s, 95) < 0.15


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="tau"):
        AltitudeDrift(np.random.default_rng(0), 0.1, 0.0, 0.01)
