"""Roll and pitch command bounds within the attitude rate limit (companion.mpcc.rate_limit)."""

from __future__ import annotations

import math
from pathlib import Path as FsPath

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import load, load_vehicle
from companion.embedded import default_vehicle
from companion.model.quadrotor import IP_K_ROLL, IP_TAU_ROLL, IPHI, NominalModel, hover_state
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import THESIS_OBSTACLE
from companion.mpcc.controller import MpccController, sqp_options, structure_of
from companion.mpcc.ocp import MpccOcp
from companion.mpcc.rate_limit import command_bounds
from companion.mpcc.sim import simulate
from companion.mpcc.solver import SqpSolver
from companion.path.paths import Lemniscate
from companion.state import VehicleState
from tests.paths import ROOT


def test_command_bounds_are_the_rate_window_inside_the_command_bounds() -> None:
    # k = 2, tau = 0.1 s, r_max = 2 rad/s: |2 u - phi| <= 0.2 rad
    lo, hi = command_bounds([0.0, 0.5, 3.0, -3.0], 2.0, 0.1, 2.0, -0.7, 0.7)
    np.testing.assert_allclose(lo, [-0.1, 0.15, 0.7, -0.7])
    np.testing.assert_allclose(hi, [0.1, 0.35, 0.7, -0.7])  # beyond them: the nearer end
    with pytest.raises(ValueError, match="rate_max"):
        command_bounds([0.0], 1.0, 0.1, 0.0, -1.0, 1.0)


@given(
    st.lists(st.floats(-1.5, 1.5), min_size=1, max_size=30),
    st.floats(0.3, 2.0),
    st.floats(0.01, 0.5),
    st.floats(0.1, 20.0),
)
def test_command_bounds_keep_the_lag_inside_the_limit(
    attitude: list[float], gain: float, tau: float, rate_max: float
) -> None:
    lo, hi = command_bounds(attitude, gain, tau, rate_max, -0.7, 0.7)
    phi = np.asarray(attitude)
    assert np.all(lo <= hi) and np.all(lo >= -0.7) and np.all(hi <= 0.7)
    inside = np.abs(np.clip(phi / gain, -0.7, 0.7) * gain - phi) <= tau * rate_max
    for u in (lo, hi):  # where some command in the bounds obeys the limit, both ends do
        rate = np.abs(gain * u - phi) / tau
        assert np.all(rate[inside] <= rate_max * (1 + 1e-9) + 1e-12)


def test_px4_settings_file_sets_px4s_default_rate_limit() -> None:
    assert load(MpccConfig, ROOT / "config" / "mpcc" / "px4.toml").attitude_rate_max_deg == 220.0


def test_every_first_command_stays_within_the_rate_limit_in_closed_loop() -> None:
    """With ``attitude_rate_max_deg`` the plan's first command never asks the lag for more than
    the limit from the attitude predicted for when it acts; the lap round the obstacle is
    still flown."""
    model = NominalModel.from_vehicle(load_vehicle(default_vehicle()))
    lem = Lemniscate(half_width=4.0, z=1.0)
    cfg = MpccConfig(max_obstacles=1, attitude_rate_max_deg=120.0)
    solver = SqpSolver(
        MpccOcp(lem, structure_of(cfg)), sqp_options(cfg), directory=FsPath("/nonexistent")
    )
    ctrl = MpccController(
        lem, model, cfg, solver=solver, obstacles=[THESIS_OBSTACLE], distance=lem.length
    )
    k, tau = float(model.p[IP_K_ROLL]), float(model.p[IP_TAU_ROLL])
    asked: list[float] = []

    def check(_k: int, _state: VehicleState, _u: np.ndarray) -> None:
        plan = ctrl.plan
        if plan is not None:
            asked.append(abs(k * plan.inputs[0, 0] - plan.states[0, IPHI]) / tau)

    simulate(ctrl, model, hover_state(lem.position(0.0)), 330, on_step=check)
    assert ctrl.progress > lem.length - 0.3 and ctrl.stats.failures == 0
    assert max(asked) <= math.radians(120.0) * (1 + 1e-3)
    assert max(asked) > 0.9 * math.radians(120.0)  # the bound was reached: it did bind
