"""The emulator's estimate drift (sim_autopilot.autopilot.estimator): known answers."""

from __future__ import annotations

import numpy as np
import pytest

from sim_autopilot.autopilot.estimator import DriftOffset
from tests.conftest import EmulatorFactory
from tests.paths import CONFIG
from tests.test_emulator_wire import WireClient


def drift_series(seed: int, sigma: float, tau: float, n: int, dt: float = 0.005) -> np.ndarray:
    d = DriftOffset(np.random.default_rng(seed), sigma, tau, dt)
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
        DriftOffset(np.random.default_rng(0), 0.1, 0.0, 0.01)


@pytest.mark.parametrize(
    ("emulator", "v_spread"), [("px4_sih.toml", (0.07, 0.18)), (None, (0.0, 0.01))]
)
def test_the_px4_sih_file_gives_ekf_like_horizontal_errors(
    emulator_factory: EmulatorFactory, emulator: str | None, v_spread: tuple[float, float]
) -> None:
    """On the ground (truth at rest) LOCAL_POSITION_NED shows the estimate's errors: with
    ``config/emulator/px4_sih.toml`` a velocity of 0.12 m/s (1 sigma) that is not its
    position's derivative, as PX4's EKF2 on SIH (sim_autopilot/autopilot/estimator.py)."""
    extra = () if emulator is None else ("--emulator", str(CONFIG / "emulator" / emulator))
    c = WireClient(emulator_factory(lockstep=True, extra=extra).port)
    try:
        c.step()
        got = [r.msg for r in c.steps(600) if r.msg.get_type() == "LOCAL_POSITION_NED"]
    finally:
        c.close()
    t = np.array([m.time_boot_ms for m in got]) * 1e-3
    p = np.array([[m.x, m.y] for m in got])
    v = np.array([[m.vx, m.vy] for m in got])
    lo, hi = v_spread
    assert lo <= v.std(axis=0).min() and v.std(axis=0).max() <= hi, v.std(axis=0)
    windows = range(0, len(t) - 25, 25)  # 0.5 s at 50 Hz
    mismatch = [
        np.mean(v[i : i + 26], axis=0) - (p[i + 25] - p[i]) / (t[i + 25] - t[i]) for i in windows
    ]
    assert (np.sqrt(np.mean(np.square(mismatch))) > 0.05) == (emulator is not None)
