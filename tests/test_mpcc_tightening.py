"""Tightening of the obstacle constraints beyond the GP: model error and sampling margin."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path as FsPath

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import load_vehicle
from companion.embedded import default_vehicle
from companion.model.quadrotor import NominalModel, hover_state
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import THESIS_OBSTACLE, Obstacle, constraint_values, obstacle_params
from companion.mpcc.controller import MpccController, sqp_options, structure_of
from companion.mpcc.ocp import MpccOcp
from companion.mpcc.sim import fan_wind, obstacle_clearance, simulate
from companion.mpcc.solver import SqpSolver
from companion.mpcc.tightening import ModelError, ModelErrorPrior, sampling_margin
from companion.path.metrics import command_steps, lap_safety
from companion.path.paths import Lemniscate

NONEXISTENT_CACHE = FsPath("/nonexistent/windnav-test-cache")


def test_model_error_is_the_prior_before_any_sample() -> None:
    prior = ModelErrorPrior(accel=0.8, floor=0.02, prior_weight=10.0)
    me = ModelError(0.05, prior)
    lead = np.array([0.05, 0.5, 1.0])
    C = me.covariance(np.zeros((20, 2, 2)), np.zeros(20), lead)
    expect = (0.02 + 0.4 * lead**2) ** 2
    assert np.allclose(C[:, 0, 0], expect) and np.allclose(C[:, 1, 1], expect)
    assert np.allclose(C[:, 0, 1], 0.0)


def test_model_error_converges_to_the_measured_second_moment() -> None:
    me = ModelError(0.05, ModelErrorPrior(prior_weight=20.0))
    e = np.array([0.3, -0.1])  # a bias: the moment keeps it
    n = 1e6
    outer = np.tile(n * np.outer(e, e), (10, 1, 1))
    C = me.covariance(outer, np.full(10, n), np.array([0.2]))
    assert np.allclose(C[0], np.outer(e, e), atol=1e-4)
    a = e / np.linalg.norm(e)  # a normal along the error sees all of it
    assert a @ C[0] @ a == pytest.approx(e @ e, rel=1e-4)


def test_model_error_grows_like_the_prior_past_the_tallies() -> None:
    prior = ModelErrorPrior(accel=1.0, floor=0.0, prior_weight=0.0)
    me = ModelError(0.1, prior)
    outer = np.zeros((5, 2, 2))
    outer[:, 0, 0] = outer[:, 1, 1] = 4.0 * (0.5 * (0.1 * np.arange(1, 6)) ** 2) ** 2
    C = me.covariance(outer, np.full(5, 4.0), np.array([0.5, 1.0]))
    assert C[0, 0, 0] == pytest.approx((0.5 * 0.25) ** 2)
    assert C[1, 0, 0] == pytest.approx((0.5 * 1.0) ** 2)  # (1.0 / 0.5)^4 times larger


def test_model_error_rejects_bad_tallies() -> None:
    with pytest.raises(ValueError, match="tallies"):
        ModelError(0.05).covariance(np.zeros((3, 2)), np.zeros(3), np.zeros(1))
    with pytest.raises(ValueError, match="accel"):
        ModelErrorPrior(accel=-1.0)


def test_sampling_margin_is_the_sagitta_plus_the_bow() -> None:
    b = 0.625
    ang = np.array([0.0, 0.16, 0.32])
    P = b * np.column_stack([np.cos(ang), np.sin(ang)])
    d = 2 * b * math.sin(0.08)  # chord length
    sag = b - math.sqrt(b**2 - (d / 2) ** 2)
    m = sampling_margin(P, b, accel_max=8.0, dt=0.05)
    assert np.allclose(m, sag + 8.0 * 0.05**2 / 8)
    # the midpoint of the chord is inside the circle by exactly the sagitta
    assert b - np.linalg.norm(0.5 * (P[0] + P[1])) == pytest.approx(sag)


@given(st.floats(0.0, 3.0), st.floats(0.1, 2.0))
def test_sampling_margin_is_bounded_by_the_radius(step: float, b: float) -> None:
    P = np.column_stack([step * np.arange(4), np.zeros(4)])
    m = sampling_margin(P, b, accel_max=0.0, dt=0.05)
    assert np.all((m >= 0) & (m <= b + 1e-12))


@pytest.mark.parametrize("kind", ["gaussian", "ellipsoidal"])
def test_extra_clearance_moves_the_constraint_boundary(kind: str) -> None:
    ob = Obstacle(0.0, 0.0, 0.3)
    P = np.array([[1.0, 0.0], [0.0, 1.2]])
    S = np.zeros((2, 2, 2))
    kw = {"kind": kind, "delta": 0.05, "r_quad": 0.3, "max_obstacles": 1}
    base = constraint_values(obstacle_params([ob], P, S, **kw), P)
    extra = np.array([0.1, 0.2])
    tight = constraint_values(obstacle_params([ob], P, S, extra_clearance=extra, **kw), P)
    if kind == "gaussian":  # a metre of extra clearance is a metre less of h
        assert np.allclose(base[:, 0] - tight[:, 0], extra)
    else:  # zero set at |d| = b + extra
        assert np.allclose(
            tight[:, 0], (0.6 + extra) * (np.linalg.norm(P, axis=1) / (0.6 + extra) - 1), atol=1e-6
        )
    with pytest.raises(ValueError, match="extra_clearance"):
        obstacle_params([ob], P, S, extra_clearance=-1.0, **kw)


def test_lap_safety_counts_and_separates_the_detour() -> None:
    errors = np.array([0.1, 0.5, 0.4, 0.1, 0.1])
    clear = np.array([3.0, 0.2, -0.01, 1.4, 2.0])
    out = lap_safety(errors, clear, near_m=1.5)
    assert out["entry_steps"] == 1 and out["steps_near"] == 3
    assert out["contour_rmse_away_m"] == pytest.approx(0.1)
    with pytest.raises(ValueError, match="equal"):
        lap_safety(errors, clear[:3])


def test_command_steps_are_the_p90_of_the_larger_angle_change_near_and_away() -> None:
    deg = np.radians
    roll = deg([0.0, 10.0, 10.0, -30.0, -30.0, -29.0])
    pitch = deg([0.0, 0.0, 4.0, -30.0, -20.0, -20.0])
    commands = np.column_stack([roll, pitch, np.zeros(6), np.full(6, 9.81)])
    clear = np.array([3.0, 3.0, 2.0, 0.5, 0.4, 1.0])  # steps 3, 4, 5 end near the disc
    out = command_steps(commands, clear, near_m=1.5)
    assert out["command_step_p90_near_deg"] == pytest.approx(np.percentile([40, 10, 1], 90))
    assert out["command_step_p90_away_deg"] == pytest.approx(np.percentile([10, 4], 90))
    assert np.isnan(command_steps(commands, np.full(6, 9.0))["command_step_p90_near_deg"])
    with pytest.raises(ValueError, match="commands"):
        command_steps(commands[:, 0], clear)


@pytest.mark.parametrize("tighten", [False, True])
def test_tightening_keeps_the_lap_out_of_the_disc_in_unmodelled_wind(tighten: bool) -> None:
    """A jet the controller knows nothing of (no GP) pushes the untightened lap into the disc;
    the tightened one stays out (nominal model as the truth, seeded gusts)."""
    model = NominalModel.from_vehicle(load_vehicle(default_vehicle()))
    lem = Lemniscate(half_width=4.0, z=1.0)
    cfg = dataclasses.replace(
        MpccConfig(max_obstacles=1), tighten_model_error=tighten, tighten_sampling=tighten
    )
    ocp = MpccOcp(lem, structure_of(cfg))
    solver = SqpSolver(ocp, sqp_options(cfg), directory=NONEXISTENT_CACHE)
    ctrl = MpccController(
        lem, model, cfg, solver=solver, obstacles=[THESIS_OBSTACLE], distance=lem.length
    )
    res = simulate(
        ctrl, model, hover_state(lem.position(0.0)), 330, wind=fan_wind(3.0, 0.3), noise_std=0.3
    )
    b = THESIS_OBSTACLE.radius + cfg.r_quad
    clearance = obstacle_clearance(res.X, THESIS_OBSTACLE.centre, b)
    assert ctrl.progress > lem.length - 0.3
    if tighten:
        assert np.min(clearance) > 0.0
        assert ctrl.plan is not None and np.all(np.linalg.eigvalsh(ctrl.plan.covariances) > 0)
        # Gaussian gusts on the model itself: the Gaussian quantile holds, the calibration
        # barely scales (bursts do scale it: tests/test_mpcc_calibration.py)
        assert ctrl.calibration is not None and 1.0 <= ctrl.calibration.max_scale < 1.1
    else:
        assert np.min(clearance) < 0.0
