"""GP-MPCC: errors, constraints, uncertainty, solver, closed loop on the nominal model.

The solver runs uncompiled here (CasADi's virtual machine; a fresh compile takes ~15 s),
except in the test marked ``slow`` that builds into a temporary cache.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path as FsPath
from typing import Any

import casadi as ca
import numpy as np
import pytest
import scipy.stats

from companion.config import load_vehicle
from companion.model.quadrotor import NominalModel, hover_state
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import (
    THESIS_OBSTACLE,
    Obstacle,
    biased_normals,
    chance_margin,
    constraint_values,
    ellipse_axes,
    ellipse_quantile,
    ellipsoid_matrix,
    obstacle_params,
)
from companion.mpcc.controller import (
    MpccController,
    PredictionTracker,
    sqp_options,
    structure_of,
)
from companion.mpcc.ocp import (
    NXA,
    STAGE_OBSTACLES,
    STAGE_RATE,
    MpccOcp,
    OcpStructure,
    gp_params,
    path_errors,
    path_errors_np,
)
from companion.mpcc.sim import (
    constant_wind,
    obstacle_clearance,
    path_distance,
    simulate,
    synthetic_gp,
)
from companion.mpcc.solver import SolveResult, SqpSolver, build, generate
from companion.mpcc.uncertainty import CovariancePropagator, propagate_covariance
from companion.path.paths import Lemniscate, Polyline
from tests.paths import VEHICLE

NONEXISTENT_CACHE = FsPath("/nonexistent/windnav-test-cache")


@pytest.fixture(scope="module")
def model() -> NominalModel:
    return NominalModel.from_vehicle(load_vehicle(VEHICLE))


@pytest.fixture(scope="module")
def lemniscate() -> Lemniscate:
    return Lemniscate(half_width=4.0, z=1.0)


@pytest.fixture(scope="module")
def config() -> MpccConfig:
    return MpccConfig(max_obstacles=1)


@pytest.fixture(scope="module")
def ocp(lemniscate: Lemniscate, config: MpccConfig) -> MpccOcp:
    return MpccOcp(lemniscate, structure_of(config))


def _solver(ocp: MpccOcp, config: MpccConfig) -> SqpSolver:
    return SqpSolver(ocp, sqp_options(config), directory=NONEXISTENT_CACHE)


# --- contour and lag errors -----------------------------------------------------------------


@pytest.mark.parametrize("s", [0.0, 1.3, 5.2, 9.0, 15.5, 20.0])
def test_errors_zero_on_the_path(lemniscate: Lemniscate, s: float) -> None:
    e = path_errors_np(lemniscate, lemniscate.position(s), s)
    assert np.allclose(e, 0.0, atol=1e-9)
    sx = ca.SX.sym("s")
    px = ca.SX.sym("p", 3)
    f = ca.Function("e", [px, sx], [ca.vertcat(*path_errors(lemniscate, px, sx))])
    assert np.allclose(np.asarray(f(lemniscate.position(s), s)).ravel(), 0.0, atol=1e-6)


def test_error_signs_on_a_straight_line() -> None:
    line = Polyline([(0.0, 0.0), (10.0, 0.0)], z=1.0)  # along +x: left is +y
    cases = {
        (3.0, 0.5, 1.0): (0.5, 0.0, 0.0),  # left of the path: e_c > 0
        (3.0, -0.5, 1.0): (-0.5, 0.0, 0.0),  # right: e_c < 0
        (3.4, 0.0, 1.0): (0.0, 0.4, 0.0),  # ahead of s = 3: e_l > 0
        (2.5, 0.0, 1.0): (0.0, -0.5, 0.0),  # behind: e_l < 0
        (3.0, 0.0, 1.3): (0.0, 0.0, 0.3),  # above: e_v > 0
    }
    sx, px = ca.SX.sym("s"), ca.SX.sym("p", 3)
    f = ca.Function("e", [px, sx], [ca.vertcat(*path_errors(line, px, sx))])
    for p, expect in cases.items():
        assert np.allclose(path_errors_np(line, p, 3.0), expect, atol=1e-9)
        assert np.allclose(np.asarray(f(p, 3.0)).ravel(), expect, atol=1e-6)


def test_error_signs_on_the_lemniscate(lemniscate: Lemniscate) -> None:
    s = 2.0
    p, t, _ = lemniscate.evaluate(s)
    left = np.array([-t[1], t[0], 0.0])
    ec, el, ev = path_errors_np(lemniscate, p + 0.2 * left + 0.1 * t, s)
    assert ec == pytest.approx(0.2, abs=1e-9) and el == pytest.approx(0.1, abs=1e-9)
    assert ev == pytest.approx(0.0, abs=1e-9)


# --- obstacle constraints -------------------------------------------------------------------


@pytest.mark.parametrize("delta", [0.01, 0.05, 0.2])
def test_chance_margin_matches_eq_3_26(delta: float) -> None:
    rng = np.random.default_rng(3)
    L = rng.normal(size=(2, 2)) * 0.2
    sigma = L @ L.T
    a = np.array([0.6, 0.8])
    expect = float(scipy.special.erfinv(1 - 2 * delta)) * math.sqrt(2 * a @ sigma @ a)
    assert chance_margin(a, sigma, delta) == pytest.approx(expect, rel=1e-12)
    # the same as the Gaussian quantile: P(a^T p < a^T p_hat - margin) = delta
    quantile = scipy.stats.norm.ppf(1 - delta) * math.sqrt(a @ sigma @ a)
    assert chance_margin(a, sigma, delta) == pytest.approx(quantile, rel=1e-9)


def test_gaussian_constraint_tightens_by_the_margin() -> None:
    ob = Obstacle(0.0, 0.0, 0.3)
    sigma = np.array([[[0.04, 0.01], [0.01, 0.02]]])
    p = np.array([[1.5, 0.5]])
    prm = obstacle_params(
        [ob], p, sigma, kind="gaussian", delta=0.05, r_quad=0.325, max_obstacles=2
    )
    a = p[0] / np.linalg.norm(p[0])
    h = constraint_values(prm, p)
    expect = np.linalg.norm(p[0]) - 0.625 - chance_margin(a, sigma[0], 0.05)
    assert h[0, 0] == pytest.approx(expect, rel=1e-12)
    assert h[0, 1] > 100.0  # the unused slot is always satisfied


def test_ellipse_enlargement() -> None:
    delta = 0.05
    kappa = ellipse_quantile(delta)
    assert kappa == pytest.approx(math.sqrt(scipy.stats.chi2.ppf(1 - delta, 2)), rel=1e-12)
    rot = np.array([[math.cos(0.4), -math.sin(0.4)], [math.sin(0.4), math.cos(0.4)]])
    sd = np.array([0.3, 0.1])
    sigma = rot @ np.diag(sd**2) @ rot.T
    axes, U = ellipse_axes(sigma, delta)
    assert np.allclose(axes, kappa * sd, rtol=1e-10)
    assert abs(U[:, 0] @ rot[:, 0]) == pytest.approx(1.0, abs=1e-10)
    b = 0.625
    M, scale = ellipsoid_matrix(sigma, delta, b)
    alpha, beta = kappa * sd + b
    for axis, r in ((rot[:, 0], alpha), (rot[:, 1], beta)):
        d = axis * r  # on the enlarged ellipse's boundary
        assert d @ M @ d == pytest.approx(1.0, rel=1e-10)
    assert scale == pytest.approx(beta)
    # the ellipse holds 1 - delta of the 2-D Gaussian
    rng = np.random.default_rng(0)
    x = rng.multivariate_normal(np.zeros(2), sigma, 200_000)
    inside = np.einsum("ni,ij,nj->n", x, np.linalg.inv(sigma), x) <= kappa**2
    assert inside.mean() == pytest.approx(1 - delta, abs=3e-3)
    # no uncertainty: the circle of radius b
    M0, s0 = ellipsoid_matrix(np.zeros((2, 2)), delta, b)
    assert np.allclose(M0, np.eye(2) / b**2) and s0 == pytest.approx(b)


def test_ellipsoidal_constraint_sign() -> None:
    ob = Obstacle(1.0, 2.0, 0.3)
    sigma = np.zeros((3, 2, 2))
    p = np.array([[1.0, 2.5], [1.0, 3.0], [1.7, 2.0]])  # inside, outside, outside
    prm = obstacle_params(
        [ob], p, sigma, kind="ellipsoidal", delta=0.05, r_quad=0.325, max_obstacles=1
    )
    h = constraint_values(prm, p)[:, 0]
    assert h[0] < 0 < h[1] and h[2] > 0
    assert h[1] == pytest.approx(1.0 - 0.625, rel=1e-6)


def test_biased_normals_keep_the_point_feasible() -> None:
    centre = np.zeros(2)
    p = np.array([[-1.0, 0.0], [-3.0, 0.0], [0.0, 2.0]])
    t = np.array([[1.0, 0.0]] * 3)  # the path runs +x, through the obstacle
    r_eff = np.full(3, 0.625)
    a = biased_normals(p, centre, t, 1.0, 3.0, r_eff)
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0)
    assert np.all(np.einsum("ij,ij->i", a, p) >= r_eff - 1e-12)  # still outside the wall
    assert a[0, 1] > 0 and a[1, 1] > 0  # head-on: turned to the left (+y)
    assert np.allclose(a[2], [0.0, 1.0])  # alongside: radial


# --- uncertainty ----------------------------------------------------------------------------


def test_covariance_zero_without_gp_variance(model: NominalModel) -> None:
    n = 10
    A = np.stack([model.hover_linearisation_discrete(0.05)[0]] * n)
    Bd = np.stack([model.hover_linearisation_discrete(0.05)[2]] * n)
    G = np.zeros((n, 2, 9))
    out = propagate_covariance(A, Bd, G, np.zeros((n, 2)))
    assert np.all(out == 0.0)


def test_covariance_grows_with_gp_variance(model: NominalModel) -> None:
    n = 20
    Ad, _, Bdd = model.hover_linearisation_discrete(0.05)
    A, Bd = np.stack([Ad] * n), np.stack([Bdd] * n)
    G = np.zeros((n, 2, 9))
    G[:, 0, 0] = 0.3  # a wind growing with x
    small = propagate_covariance(A, Bd, G, np.full((n, 2), 0.01))
    large = propagate_covariance(A, Bd, G, np.full((n, 2), 0.04))
    pos_small = small[:, 0, 0]
    assert np.all(np.diff(pos_small[1:]) > 0)  # grows along the horizon
    assert np.all(large[1:, 0, 0] > pos_small[1:])
    # eq. 3-11 equals eq. 3-9: (A + B_d G) S (A + B_d G)^T + B_d Sd B_d^T
    S = np.zeros((9, 9))
    for k in range(n):
        At = A[k] + Bd[k] @ G[k]
        S = At @ S @ At.T + Bd[k] @ np.diag([0.01, 0.01]) @ Bd[k].T
    assert np.allclose(small[-1], S, atol=1e-14)
    # the position covariance after one step: (dt^2/2)^2 sigma_d (the wind as acceleration)
    assert small[1, 0, 0] == pytest.approx(0.01 * (0.05**2 / 2) ** 2, rel=0.05)


def test_propagator_uses_the_gp(model: NominalModel) -> None:
    gp = synthetic_gp(constant_wind(1.0, 0.0), posterior_std=0.5)
    X = np.tile(hover_state((0.0, 0.0, 1.0)), (21, 1))
    U = np.tile(model.hover_input(), (20, 1))
    none = CovariancePropagator(model.p, 0.05, 20, None).propagate(X, U)
    with_gp = CovariancePropagator(model.p, 0.05, 20, gp).propagate(X, U)
    assert np.all(none == 0.0)
    assert with_gp[-1, 0, 0] > 1e-4 and with_gp[-1, 1, 1] > 1e-4


# --- OCP and solver -------------------------------------------------------------------------


def test_gp_params_pad_to_the_slot() -> None:
    gp = synthetic_gp(constant_wind(0.5, -0.2), shape=(3, 3))  # 9 points
    block = gp_params(gp, 30, "rbf")
    mean = OcpStructure(n_inducing=30)
    from companion.gp.model import casadi_gp_functions

    fns = casadi_gp_functions(mean.n_inducing, "rbf")
    xy = np.array([0.7, -1.2])
    got = np.asarray(fns.mean(xy, block)).ravel()
    assert np.allclose(got, gp.predict_mean(xy)[0], atol=1e-10)


def _instance(ocp: MpccOcp, path: Lemniscate, model: NominalModel) -> dict[str, Any]:
    from companion.mpcc.config import MpccWeights
    from companion.mpcc.constraints import inactive_params

    pg = ocp.global_params(model.p, gp_params(None, 30, "rbf"), MpccWeights().vector(), 9.81, 0)
    ps = np.zeros((ocp.n_stage, ocp.N))
    ps[0] = 2.0
    ps[STAGE_OBSTACLES:] = inactive_params(1).T
    x0 = np.zeros(NXA)
    x0[0:3] = path.position(0.0)
    X = np.tile(x0, (ocp.N + 1, 1))
    U = np.zeros((ocp.N, 6))
    U[:, 3] = model.g
    lbw, ubw = np.full(ocp.nw, -np.inf), np.full(ocp.nw, np.inf)
    lbw[:NXA] = ubw[:NXA] = x0
    for k in range(ocp.N):
        sl = ocp.u_slice(k)
        lbw[sl] = [-0.7, -0.7, -0.17, 5, 0, 0]
        ubw[sl] = [0.7, 0.7, 0.17, 15, 5, np.inf]
    return {"w": ocp.pack(X, U), "pg": pg, "ps": ps, "lbw": lbw, "ubw": ubw}


def test_sqp_reaches_the_ipopt_optimum(
    ocp: MpccOcp, lemniscate: Lemniscate, model: NominalModel, config: MpccConfig
) -> None:
    from companion.mpcc.solver import IpoptSolver

    inst = _instance(ocp, lemniscate, model)
    sqp = _solver(ocp, config)
    assert not sqp.compiled
    res = sqp.solve(
        inst["w"],
        np.zeros((NXA, ocp.N)),
        inst["pg"],
        inst["ps"],
        inst["lbw"],
        inst["ubw"],
        budget_s=60.0,
    )
    assert res.success and res.status == "converged"
    ref = IpoptSolver(ocp).solve(inst["w"], inst["pg"], inst["ps"], inst["lbw"], inst["ubw"])
    assert ref.success
    assert res.cost == pytest.approx(ref.cost, rel=1e-4)
    assert np.max(np.abs(res.w - ref.w)) < 1e-3


@pytest.mark.slow
def test_compiled_solver_matches_and_is_cached(
    ocp: MpccOcp,
    lemniscate: Lemniscate,
    model: NominalModel,
    config: MpccConfig,
    tmp_path: FsPath,
) -> None:
    lib = build(ocp, tmp_path)
    assert lib.exists() and lib == generate(ocp).library(tmp_path)
    assert build(ocp, tmp_path) == lib  # second call: the cache entry
    fast = SqpSolver(ocp, sqp_options(config), directory=tmp_path)
    slow = _solver(ocp, config)
    assert fast.compiled and not slow.compiled
    inst = _instance(ocp, lemniscate, model)
    args = (inst["w"], np.zeros((NXA, ocp.N)), inst["pg"], inst["ps"], inst["lbw"], inst["ubw"])
    a, b = fast.solve(*args, budget_s=60.0), slow.solve(*args, budget_s=60.0)
    assert np.allclose(a.w, b.w, atol=1e-8)


# --- closed loop ----------------------------------------------------------------------------


def _controller(
    lemniscate: Lemniscate, model: NominalModel, config: MpccConfig, ocp: MpccOcp, **kw: Any
) -> MpccController:
    return MpccController(lemniscate, model, config, solver=_solver(ocp, config), **kw)


def test_lap_of_the_lemniscate_around_the_obstacle(
    lemniscate: Lemniscate, model: NominalModel, config: MpccConfig, ocp: MpccOcp
) -> None:
    ctrl = _controller(
        lemniscate, model, config, ocp, obstacles=[THESIS_OBSTACLE], distance=lemniscate.length
    )
    res = simulate(ctrl, model, hover_state(lemniscate.position(0.0)), 300)
    assert ctrl.progress > lemniscate.length - 0.3  # a full lap in 15 s
    clearance = obstacle_clearance(res.X, THESIS_OBSTACLE.centre, THESIS_OBSTACLE.radius)
    assert np.min(clearance) > config.r_quad - 0.01  # never into the obstacle
    d = path_distance(lemniscate, res.X[:, 0:3])
    far = obstacle_clearance(res.X, THESIS_OBSTACLE.centre, 0.0) > 2.5
    # on the path away from the obstacle (0.046 m without the input-change cost, 0.099 m with
    # its 5.0: the first move is damped, so the turns are taken wider)
    assert np.sqrt(np.mean(d[far] ** 2)) < 0.12
    assert np.sqrt(np.mean(d**2)) < 0.25  # including the way round it
    assert np.all(np.isfinite(res.U))
    assert ctrl.stats.failures == 0 and ctrl.stats.brakes == 0
    assert ctrl.predictions.rmse(1) < 0.01  # the nominal model is the truth here
    plan = ctrl.plan
    assert plan is not None and plan.positions.shape == (ocp.N + 1, 3)
    assert plan.covariances.shape == (ocp.N + 1, 2, 2)


class FaultySolver(SqpSolver):
    """A real solver whose solves fail (``fail``, the injected failure) or return ``late_s``
    [s] late (``late``) on request."""

    def __init__(self, *args: Any, late_s: float = 0.0, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.fail = False
        self.late = False
        self.late_s = late_s

    def solve(self, *args: Any, **kw: Any) -> SolveResult:
        res = super().solve(*args, **kw)
        if self.fail:
            res.status, res.success = "qp_failed", False
            res.w = np.full_like(res.w, np.nan)
        if self.late:
            time.sleep(self.late_s)
        return res


def test_fallback_on_injected_failure(
    lemniscate: Lemniscate, model: NominalModel, config: MpccConfig, ocp: MpccOcp
) -> None:
    # the deadline lifted: uncompiled, the solves before the failure may run late on a busy
    # machine, and a late solve falls back too (this test counts the failure's fallbacks)
    config = dataclasses.replace(config, deadline_s=10.0)
    solver = FaultySolver(ocp, sqp_options(config), directory=NONEXISTENT_CACHE)
    ctrl = MpccController(lemniscate, model, config, solver=solver)
    outputs: list[np.ndarray] = []

    def on_step(k: int, _state: Any, u: np.ndarray) -> None:
        solver.fail = k >= 20  # from step 20 on every solve fails
        outputs.append(u)

    res = simulate(ctrl, model, hover_state(lemniscate.position(0.0)), 60, on_step=on_step)
    st = ctrl.stats
    assert st.failures == 60 - 21 and st.deadline_misses == 0
    assert st.fallbacks == ocp.N - 1  # the old plan, shifted, while it lasts
    assert st.brakes == st.failures - st.fallbacks  # then the brake law
    assert np.all(np.isfinite(res.U)) and np.all(np.isfinite(res.X))
    lim = ctrl.limits
    assert np.all(np.abs(res.U[:, 0:2]) <= lim.angle_cmd_max + 1e-12)
    assert np.all((res.U[:, 3] >= lim.thrust_min) & (res.U[:, 3] <= lim.thrust_max))
    assert np.linalg.norm(res.X[-1, 3:6]) < np.linalg.norm(res.X[40, 3:6])  # braking


def test_a_late_solve_flies_the_previous_plan_and_keeps_its_own(
    lemniscate: Lemniscate, model: NominalModel, config: MpccConfig, ocp: MpccOcp
) -> None:
    """Steps 10-12 return at least 0.5 s after a 2 s deadline (sleeps, so on any machine):
    each flies the previous plan's input for its time, and its own plan is kept as the next
    warm start."""
    config = dataclasses.replace(config, deadline_s=2.0)
    solver = FaultySolver(ocp, sqp_options(config), directory=NONEXISTENT_CACHE, late_s=2.5)
    ctrl = MpccController(lemniscate, model, config, solver=solver)
    dt = config.dt  # the control period simulate flies
    plans: list[Any] = []
    late_steps = range(10, 13)

    def on_step(k: int, _state: Any, u: np.ndarray) -> None:
        if k in late_steps:
            prev = plans[-1]
            expected = ctrl.limits.clip(prev.inputs[round((k * dt - prev.t) / dt), :4])
            np.testing.assert_allclose(u, expected, rtol=0, atol=1e-12)
            assert ctrl.plan is not prev and ctrl.plan.t == pytest.approx(k * dt)
        plans.append(ctrl.plan)
        solver.late = k + 1 in late_steps  # for the next step's solve

    simulate(ctrl, model, hover_state(lemniscate.position(0.0)), 16, dt=dt, on_step=on_step)
    st = ctrl.stats
    assert st.deadline_misses == len(late_steps) == st.fallbacks
    assert st.failures == 0 and st.brakes == 0


def test_gp_of_the_wind_improves_tracking(
    lemniscate: Lemniscate, model: NominalModel, config: MpccConfig, ocp: MpccOcp
) -> None:
    wind = constant_wind(1.5, 0.0)
    gp = synthetic_gp(wind, constant=True)
    errors = {}
    for label, g in (("no GP", None), ("GP", gp)):
        ctrl = _controller(lemniscate, model, config, ocp, gp=g)
        res = simulate(ctrl, model, hover_state(lemniscate.position(0.0)), 160, wind=wind)
        d = path_distance(lemniscate, res.X[20:, 0:3])
        errors[label] = (float(np.sqrt(np.mean(d**2))), ctrl.predictions.rmse(ocp.N))
    assert errors["GP"][0] < 0.7 * errors["no GP"][0]
    assert errors["GP"][1] < 0.5 * errors["no GP"][1]


def test_offset_free_estimate_finds_the_wind_and_tracks_like_its_map(
    lemniscate: Lemniscate, model: NominalModel, config: MpccConfig, ocp: MpccOcp
) -> None:
    """Without a map, the offset-free correction learns a constant wind within a second or
    two and cuts the contour and the 1 s prediction error as a map of that wind does."""
    wind = constant_wind(1.5, -0.5)
    errors = {}
    for label, cfg in (
        ("off", config),
        ("on", dataclasses.replace(config, disturbance_tau_s=0.5)),
    ):
        ctrl = _controller(lemniscate, model, cfg, ocp)
        res = simulate(ctrl, model, hover_state(lemniscate.position(0.0)), 160, wind=wind)
        d = path_distance(lemniscate, res.X[20:, 0:3])
        errors[label] = (float(np.sqrt(np.mean(d**2))), ctrl.predictions.rmse(ocp.N))
        if label == "on":
            assert ctrl.disturbance is not None
            np.testing.assert_allclose(ctrl.disturbance.estimate, [1.5, -0.5], atol=0.05)
    assert errors["on"][0] < 0.7 * errors["off"][0]
    assert errors["on"][1] < 0.5 * errors["off"][1]


def test_config_loads_strictly_from_toml(tmp_path: FsPath) -> None:
    from companion.config import ConfigError, load

    good = tmp_path / "mpcc.toml"
    good.write_text(
        'constraint = "ellipsoidal"\ndelta = 0.1\n[weights]\ncontour = 4.0\n[bounds]\n'
        "altitude_band = 0.5\n"
    )
    cfg = load(MpccConfig, good)
    assert cfg.constraint == "ellipsoidal" and cfg.weights.contour == 4.0
    assert cfg.bounds.altitude_band == 0.5 and cfg.horizon == 20
    bad = tmp_path / "bad.toml"
    bad.write_text("[weights]\ncontuor = 4.0\n")
    with pytest.raises(ConfigError, match="contuor"):
        load(MpccConfig, bad)
    bad.write_text("delta = 0.9\n")
    with pytest.raises(ConfigError, match="delta"):
        load(MpccConfig, bad)


def test_prediction_tracker_scores_each_lead_time_once() -> None:
    """Plans predict ``t + j dt`` by Hermite interpolation (exact on a cubic); a sample on a
    plan's grid is scored at its lead step, one off the grid nowhere; only the last N + 2
    plans are kept."""
    tracker = PredictionTracker(horizon=4, dt=0.05)
    times = np.array([0.0, 0.1, 0.2])  # coarser than dt: the points between are interpolated
    pos = np.column_stack([times**3, 2 * times, np.zeros(3)])
    vel = np.column_stack([3 * times**2, np.full(3, 2.0), np.zeros(3)])
    tracker.add(0.0, times, pos, vel)
    for j in range(1, 5):
        t = 0.05 * j
        tracker.observe(t, np.array([t**3 + 0.1, 2 * t, 0.0]))  # 0.1 m off in x
    tracker.observe(0.07, np.zeros(3))  # between lead steps: not scored
    assert tracker.count.tolist() == [1, 1, 1, 1]
    assert tracker.sum_sq == pytest.approx(np.full(4, 0.01))
    assert tracker.outer_xy[:, 0, 0] == pytest.approx(np.full(4, 0.01))
    assert tracker.outer_xy[:, 1, 1] == pytest.approx(np.zeros(4), abs=1e-18)
    assert tracker.rmse(1) == pytest.approx(0.1) and tracker.rmse() == pytest.approx(0.1)
    for k in range(1, 7):  # six newer plans push the one at t = 0 out of the ring
        tracker.add(0.02 * k, times + 0.02 * k, pos, vel)
    tracker.observe(0.05, np.zeros(3))  # only the plan at t = 0 had 0.05 on its grid
    assert tracker.count.tolist() == [1, 1, 1, 1]


def test_the_input_change_cost_is_the_weighted_squared_change_from_the_last_command(
    ocp: MpccOcp, lemniscate: Lemniscate, model: NominalModel
) -> None:
    """Stage cost with the input-change weight w_r and previous commands (phi_p, theta_p)
    minus the cost without: w_r ((phi_d - phi_p)^2 + (theta_d - theta_p)^2), nothing else."""
    inst = _instance(ocp, lemniscate, model)
    X, U = ocp.unpack(inst["w"])
    u = U[0].copy()
    u[0:2] = (0.3, -0.1)
    ps = inst["ps"][:, 0].copy()
    base = float(ocp.stage_eval_fn(X[0], u, inst["pg"], ps)[1])
    ps[STAGE_RATE] = (2.5, 0.1, 0.2)
    with_change = float(ocp.stage_eval_fn(X[0], u, inst["pg"], ps)[1])
    assert with_change - base == pytest.approx(2.5 * (0.2**2 + 0.3**2), rel=1e-12)
