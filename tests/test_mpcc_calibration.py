"""The quantile calibration of the obstacle constraints (companion.mpcc.tightening)."""

from __future__ import annotations

import math
from pathlib import Path as FsPath

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import ConfigError, load_vehicle
from companion.embedded import default_vehicle
from companion.model.quadrotor import NominalModel, hover_state
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import THESIS_OBSTACLE
from companion.mpcc.controller import MpccController, PredictionTracker, sqp_options, structure_of
from companion.mpcc.ocp import MpccOcp
from companion.mpcc.sim import FloatArray, Wind, simulate
from companion.mpcc.solver import SqpSolver
from companion.mpcc.tightening import QuantileCalibration, conformal_quantile, normal_scores
from companion.path.paths import Lemniscate


def test_conformal_quantile_is_the_ceil_n_plus_one_rank() -> None:
    assert conformal_quantile(np.arange(1.0, 20.0), 0.95) == 19.0  # ceil(20 * 0.95) = 19
    assert conformal_quantile(np.arange(100.0, 0.0, -1.0), 0.9) == 91.0  # ceil(101 * 0.9)
    assert conformal_quantile(np.arange(1.0, 11.0), 0.95) == math.inf  # rank 11 of 10
    with pytest.raises(ValueError, match="level"):
        conformal_quantile([1.0], 1.0)


@given(
    st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=300),
    st.floats(0.5, 0.99),
)
def test_conformal_quantile_holds_its_rank(scores: list[float], level: float) -> None:
    q = conformal_quantile(scores, level)
    need = math.ceil((len(scores) + 1) * level)
    if need > len(scores):
        assert q == math.inf
    else:
        assert np.sum(np.asarray(scores) <= q) >= need
        assert np.sum(np.asarray(scores) < q) < need


def test_normal_scores_are_the_inward_error_in_standard_deviations() -> None:
    cov = np.diag([0.01, 0.04])[None].repeat(4, axis=0)
    predicted = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, -2.0], [0.0, 0.0]])
    error = np.array([[-0.1, 0.0], [0.0, 0.5], [0.0, -0.4], [0.3, 0.3]])
    got = normal_scores(predicted, error, cov, [[0.0, 0.0]])
    # 0.1 m inwards at sd 0.1 m; tangential only; 0.4 m outwards at sd 0.2 m; on the centre
    np.testing.assert_allclose(got, [1.0, 0.0, -2.0, 0.0], atol=1e-12)
    # the nearest of two centres sets the normal
    two = normal_scores([[4.5, 0.0]], [[0.1, 0.0]], cov[:1], [[0.0, 0.0], [5.0, 0.0]])
    np.testing.assert_allclose(two, [1.0], atol=1e-12)
    with pytest.raises(ValueError, match="centres"):
        normal_scores(predicted, error, cov, np.zeros((0, 2)))


def test_calibration_keeps_gaussian_errors_and_scales_wider_ones() -> None:
    rng = np.random.default_rng(3)
    unit = QuantileCalibration(0.05, window=8000, min_count=400)
    assert unit.update(rng.normal(size=300)) == 1.0  # too few scores yet
    unit.update(rng.normal(size=7700))
    assert 1.0 <= unit.scale < 1.05  # Gaussian errors: the Gaussian quantile already holds
    wide = QuantileCalibration(0.05)
    wide.update(2.0 * rng.normal(size=8000))
    assert wide.scale == pytest.approx(2.0, rel=0.05)
    wide.update(rng.normal(size=8000))  # the window forgets the wide errors
    assert wide.scale < 1.05 and wide.max_scale == pytest.approx(2.0, rel=0.05)
    wide.reset()
    assert wide.scale == wide.max_scale == 1.0 and wide.count == 0
    with pytest.raises(ValueError, match="min_count"):
        QuantileCalibration(0.05, window=10, min_count=20)


def test_config_refuses_a_minimum_count_above_the_window() -> None:
    with pytest.raises(ConfigError, match="calibration_min_count"):
        MpccConfig(calibration_window=100, calibration_min_count=200)


def test_tracker_returns_the_covariance_of_the_constrained_points_only() -> None:
    dt, delay = 0.05, 0.1
    tr = PredictionTracker(horizon=6, dt=dt)
    plan_times = 1.0 + delay + dt * np.arange(5)  # the plan's points 0..4
    cov = np.array([np.eye(2) * (0.01 * (k + 1)) for k in range(5)])
    times = np.concatenate([[1.0, 1.05], plan_times])
    pos = np.zeros((len(times), 3))
    vel = np.zeros((len(times), 3))
    tr.add(1.0, times, pos, vel, cov, plan_times)
    early = tr.observe(1.1, np.array([0.1, 0.0, 0.0]))  # lead 0.1 s: the fixed first point
    assert early.predicted.shape == (0, 2)
    between = tr.observe(1.175, np.array([0.1, 0.0, 0.0]))  # between two lead steps
    assert between.predicted.shape == (0, 2)
    got = tr.observe(1.2, np.array([0.1, 0.2, 0.0]))  # lead 0.2 s: plan point 2
    np.testing.assert_allclose(got.error, [[0.1, 0.2]])
    np.testing.assert_allclose(got.covariance, [np.eye(2) * 0.03])


def _inward_ring(strength: float, radius: float, width: float) -> Wind:
    """Wind [m/s^2] towards the origin in a thin ring of ``radius`` [m] (``width`` [m])."""

    def wind(p: FloatArray) -> FloatArray:
        r = max(math.hypot(p[0], p[1]), 1e-6)
        a = strength * math.exp(-(((r - radius) / width) ** 2))
        return np.array([-a * p[0] / r, -a * p[1] / r])

    return wind


def test_bursts_of_model_error_near_the_obstacle_scale_the_covariance() -> None:
    """A thin ring of wind round the obstacle (no GP): the model errs only in the approach, in
    bursts the lap's second moment dilutes; the calibration scales the covariance by > 1.2."""
    model = NominalModel.from_vehicle(load_vehicle(default_vehicle()))
    lem = Lemniscate(half_width=4.0, z=1.0)
    cfg = MpccConfig(max_obstacles=1)
    solver = SqpSolver(
        MpccOcp(lem, structure_of(cfg)), sqp_options(cfg), directory=FsPath("/nonexistent")
    )
    ctrl = MpccController(
        lem, model, cfg, solver=solver, obstacles=[THESIS_OBSTACLE], distance=lem.length
    )
    wind = _inward_ring(3.0, 1.0, 0.15)
    simulate(ctrl, model, hover_state(lem.position(0.0)), 330, wind=wind, noise_std=0.1)
    assert ctrl.calibration is not None and ctrl.calibration.max_scale > 1.2
    assert ctrl.progress > lem.length - 0.3
