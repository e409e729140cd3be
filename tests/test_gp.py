"""GP disturbance map: extraction from logs, SVGP training, export to NumPy and CasADi."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import load_vehicle
from companion.gp.disturbance import (
    DisturbanceError,
    DisturbanceSamples,
    disturbance_samples,
    step_disturbances,
    thrust_acceleration_array,
)
from companion.gp.model import GPMap, GPMapError, casadi_gp_functions, param_layout
from companion.link.thrust import thrust_acceleration, thrust_command
from companion.model.quadrotor import IPHI, IPSI, ITHETA, IVX, IVY, IVZ, IX, IY, IZ, NominalModel
from companion.telemetry.flightlog import FlightLog
from tests.paths import ROOT, VEHICLE

gpytorch = pytest.importorskip("gpytorch")  # training side only

from companion.gp.export import save_svgp, to_gp_map  # noqa: E402
from companion.gp.svgp import (  # noqa: E402
    ExactGPConfig,
    GPTrainingError,
    SVGPConfig,
    TrainedSVGP,
    predict_torch,
    train_exact_gp,
    train_svgp,
)

VEH = load_vehicle(VEHICLE)


# -- data ---------------------------------------------------------------------------------------


def bump(xy: np.ndarray) -> np.ndarray:
    """A known smooth field (m/s^2): a Gaussian bump in d_vx, a weaker offset one in d_vy."""
    x, y = xy[:, 0], xy[:, 1]
    return np.column_stack(
        [
            2.0 * np.exp(-((x + 2.0) ** 2 + y**2) / (2 * 3.0**2)),
            -0.5 + 0.8 * np.exp(-((x - 3.0) ** 2 + (y - 2.0) ** 2) / (2 * 4.0**2)),
        ]
    )


def noisy_bump(n: int, seed: int, std: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-10.0, 10.0, (n, 2))
    return X, bump(X) + std * rng.standard_normal((n, 2))


SMALL = SVGPConfig(epochs=8, batch_size=40, n_inducing=20)


@pytest.fixture(scope="module", params=["rbf", "matern15"])
def trained(request: pytest.FixtureRequest) -> TrainedSVGP:
    X, Y = noisy_bump(240, seed=1)
    cfg = replace(SMALL, kernel=request.param)
    return train_svgp(X, Y, cfg, seed=3)


@pytest.fixture(scope="module")
def gp_map(trained: TrainedSVGP) -> GPMap:
    return to_gp_map(trained)


def rand_points(seed: int = 7, n: int = 200) -> np.ndarray:
    """Random points inside and well outside the data ([-10, 10]^2)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-15.0, 15.0, (n, 2))


# -- export == GPyTorch ---------------------------------------------------------------------------


@pytest.mark.parametrize("include_noise", [False, True])
def test_numpy_export_equals_gpytorch(
    trained: TrainedSVGP, gp_map: GPMap, include_noise: bool
) -> None:
    P = np.vstack([rand_points(), gp_map.Z[0], gp_map.Z[1]])
    mt, vt = predict_torch(trained, P, include_noise=include_noise)
    mn, vn = gp_map.predict(P, include_noise=include_noise)
    np.testing.assert_allclose(mn, mt, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(vn, vt, rtol=1e-5, atol=0.0)


def test_casadi_equals_gpytorch_and_numpy(trained: TrainedSVGP, gp_map: GPMap) -> None:
    P = rand_points(seed=11, n=100)
    fns = gp_map.casadi_functions()
    mc = np.asarray(fns.mean.map(len(P))(P.T, gp_map.casadi_params(variance=False))).T
    vc = np.asarray(fns.var.map(len(P))(P.T, gp_map.casadi_params())).T
    mt, vt = predict_torch(trained, P)
    mn, vn = gp_map.predict(P)
    np.testing.assert_allclose(mc, mt, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(vc, vt, rtol=1e-5, atol=0.0)
    np.testing.assert_allclose(mc, mn, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(vc, vn, rtol=1e-9, atol=0.0)


def test_casadi_variance_with_noise(gp_map: GPMap) -> None:
    P = rand_points(seed=12, n=30)
    fn = gp_map.casadi_functions(include_noise=True).var
    vc = np.asarray(fn.map(len(P))(P.T, gp_map.casadi_params())).T
    _, vn = gp_map.predict(P, include_noise=True)
    np.testing.assert_allclose(vc, vn, rtol=1e-9)


def test_casadi_jacobian_equals_finite_differences(gp_map: GPMap) -> None:
    fns = gp_map.casadi_functions()
    pm = gp_map.casadi_params(variance=False)
    h = 1e-6
    for xy in rand_points(seed=13, n=10):
        J = np.asarray(fns.jac(xy, pm))
        fd = np.column_stack(
            [
                (gp_map.predict_mean(xy + h * e) - gp_map.predict_mean(xy - h * e))[0] / (2 * h)
                for e in np.eye(2)
            ]
        )
        np.testing.assert_allclose(J, fd, rtol=1e-5, atol=1e-7)


def test_casadi_jacobian_finite_at_an_inducing_point(gp_map: GPMap) -> None:
    fns = gp_map.casadi_functions()
    J = np.asarray(fns.jac(gp_map.Z[0][0], gp_map.casadi_params(variance=False)))
    assert np.all(np.isfinite(J))


def test_retrained_map_needs_no_rebuild(gp_map: GPMap) -> None:
    """The functions are symbolic in the map: another map of the same size reuses them."""
    X, Y = noisy_bump(120, seed=5)
    other = to_gp_map(train_svgp(X, Y, replace(SMALL, kernel=gp_map.kernel), seed=9))
    f1, f2 = gp_map.casadi_functions(), other.casadi_functions()
    assert f1.mean is f2.mean and f1.var is f2.var
    P = rand_points(seed=14, n=20)
    mc = np.asarray(f2.mean.map(len(P))(P.T, other.casadi_params(variance=False))).T
    np.testing.assert_allclose(mc, other.predict_mean(P), rtol=1e-9, atol=1e-12)


def test_casadi_functions_inside_a_symbolic_expression(gp_map: GPMap) -> None:
    """The OCP use: position and GP parameters are both symbols (MX), evaluated later."""
    fns = gp_map.casadi_functions()
    lay = fns.layout
    xy = ca.MX.sym("xy", 2)
    p = ca.MX.sym("p", lay.n_total)
    expr = fns.mean(xy, p[: lay.n_mean]) + fns.var(xy, p)
    f = ca.Function("f", [xy, p], [expr])
    pt = np.array([1.0, -2.0])
    m, v = gp_map.predict(pt)
    np.testing.assert_allclose(
        np.asarray(f(pt, gp_map.casadi_params())).ravel(), (m + v).ravel(), rtol=1e-9
    )


def test_param_layout() -> None:
    lay = param_layout(30)
    assert lay.n_mean == 2 * (4 + 90)
    assert lay.n_total == lay.n_mean + 2 * (2 + 900)
    fns = casadi_gp_functions(30, "rbf")
    assert fns.mean.size1_in(1) == lay.n_mean and fns.var.size1_in(1) == lay.n_total


def test_float32_training_exports_close() -> None:
    """float32 GPyTorch agrees only to float32 rounding (why float64 is the default)."""
    X, Y = noisy_bump(120, seed=2)
    tr = train_svgp(X, Y, replace(SMALL, dtype="float32"), seed=1)
    gp = to_gp_map(tr)
    assert gp.jitter == pytest.approx(1e-4)
    P = rand_points(n=50)
    mt, vt = predict_torch(tr, P)
    mn, vn = gp.predict(P)
    np.testing.assert_allclose(mn, mt, rtol=1e-2, atol=1e-3)
    np.testing.assert_allclose(vn, vt, rtol=1e-2)


# -- files ----------------------------------------------------------------------------------------


def test_save_load_round_trip(gp_map: GPMap, tmp_path: Path) -> None:
    path = gp_map.save(tmp_path / "map")
    assert path.suffix == ".npz"
    loaded = GPMap.load(path)
    for name in ("Z", "m", "L_S", "lengthscale", "outputscale", "noise", "mean_constant"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(gp_map, name))
    assert loaded.kernel == gp_map.kernel and loaded.jitter == gp_map.jitter
    P = rand_points(n=50)
    for a, b in zip(loaded.predict(P), gp_map.predict(P), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.casadi_params(), gp_map.casadi_params())
    assert loaded.meta["n_samples"] == 240


def test_saved_header_is_json(gp_map: GPMap, tmp_path: Path) -> None:
    path = gp_map.save(tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as data:
        header = json.loads(data["header"].tobytes().decode("utf-8"))
    assert header["format"] == "windnav-gp-map" and header["kernel"] == gp_map.kernel
    assert header["jitter"] == gp_map.jitter
    assert header["outputs"] == ["d_vx", "d_vy"]


def test_save_svgp_writes_a_loadable_map(trained: TrainedSVGP, tmp_path: Path) -> None:
    path = save_svgp(trained, tmp_path / "svgp.npz", meta={"flight": "test"})
    gp = GPMap.load(path)
    assert gp.meta["flight"] == "test"
    mt, _ = predict_torch(trained, rand_points(n=10))
    np.testing.assert_allclose(gp.predict(rand_points(n=10))[0], mt, rtol=1e-5, atol=1e-9)


def test_load_errors_name_the_problem(gp_map: GPMap, tmp_path: Path) -> None:
    with pytest.raises(GPMapError, match="not found"):
        GPMap.load(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(GPMapError, match="not a GP map"):
        GPMap.load(junk)
    arrays = {
        "header": np.frombuffer(json.dumps(gp_map.header()).encode(), dtype=np.uint8),
        "Z": gp_map.Z,
        "m": gp_map.m[:, :-1],  # wrong shape
        "L_S": gp_map.L_S,
        "lengthscale": gp_map.lengthscale,
        "outputscale": gp_map.outputscale,
        "noise": gp_map.noise,
        "mean_constant": gp_map.mean_constant,
    }
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)  # type: ignore[arg-type]
    with pytest.raises(GPMapError, match="m has shape"):
        GPMap.load(bad)


def test_from_arrays_validates() -> None:
    n = 3
    good = dict(
        kernel="rbf",
        Z=np.zeros((2, n, 2)) + np.arange(n)[None, :, None],
        m=np.zeros((2, n)),
        L_S=np.tile(np.eye(n), (2, 1, 1)),
        lengthscale=np.ones((2, 2)),
        outputscale=np.ones(2),
        noise=np.full(2, 0.01),
        mean_constant=np.zeros(2),
        jitter=1e-4,
    )
    GPMap.from_arrays(**good)  # type: ignore[arg-type]
    with pytest.raises(GPMapError, match="kernel"):
        GPMap.from_arrays(**{**good, "kernel": "periodic"})  # type: ignore[arg-type]
    with pytest.raises(GPMapError, match="lengthscale"):
        GPMap.from_arrays(**{**good, "lengthscale": -np.ones((2, 2))})  # type: ignore[arg-type]
    with pytest.raises(GPMapError, match="non-finite"):
        GPMap.from_arrays(**{**good, "m": np.full((2, n), np.nan)})  # type: ignore[arg-type]


def test_prior_map_predicts_the_prior() -> None:
    """m = 0, S = I (nothing learnt): mean c, variance s^2 + jitter everywhere."""
    n = 4
    gp = GPMap.from_arrays(
        kernel="rbf",
        Z=np.random.default_rng(0).uniform(-5, 5, (2, n, 2)),
        m=np.zeros((2, n)),
        L_S=np.tile(np.eye(n), (2, 1, 1)),
        lengthscale=np.full((2, 2), 2.0),
        outputscale=np.array([0.5, 0.2]),
        noise=np.full(2, 0.01),
        mean_constant=np.array([0.3, -0.1]),
        jitter=1e-4,
    )
    m, v = gp.predict(rand_points(n=20))
    np.testing.assert_allclose(m, np.tile([0.3, -0.1], (20, 1)), atol=1e-12)
    np.testing.assert_allclose(v, np.tile([0.5 + 1e-4, 0.2 + 1e-4], (20, 1)), rtol=1e-10)


# -- training -------------------------------------------------------------------------------------


def test_recovers_a_known_smooth_field() -> None:
    X, Y = noisy_bump(400, seed=0, std=0.1)
    tr = train_svgp(X, Y, SVGPConfig(batch_size=40), seed=0)
    gp = to_gp_map(tr)
    g = np.linspace(-9.0, 9.0, 25)
    G = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])
    mean, var = gp.predict(G)
    mse = np.mean((mean - bump(G)) ** 2)
    assert mse < 0.01, mse
    inside = np.abs(mean - bump(G)) <= 2.0 * np.sqrt(var) + 0.05
    assert inside.mean() > 0.9
    assert np.all((gp.noise > 0.005) & (gp.noise < 0.03))  # std 0.1: variance 0.01


def test_training_is_deterministic() -> None:
    X, Y = noisy_bump(100, seed=4)
    a = to_gp_map(train_svgp(X, Y, SMALL, seed=5))
    b = to_gp_map(train_svgp(X, Y, SMALL, seed=5))
    c = to_gp_map(train_svgp(X, Y, SMALL, seed=6))
    np.testing.assert_array_equal(a.casadi_params(), b.casadi_params())
    assert not np.array_equal(a.casadi_params(), c.casadi_params())


def test_training_restores_torch_globals() -> None:
    import torch

    threads = torch.get_num_threads()
    state = torch.get_rng_state()
    X, Y = noisy_bump(60, seed=4)
    train_svgp(X, Y, SVGPConfig(epochs=1, batch_size=30, n_inducing=5), seed=1)
    assert torch.get_num_threads() == threads
    assert torch.equal(torch.get_rng_state(), state)


@pytest.mark.parametrize(
    ("n", "iterations", "batch_size", "max_steps", "expected"),
    [
        (1200, None, None, None, 40),  # the thesis' rule alone
        (300, None, None, None, 10),
        (1200, 2, None, None, 20),
        (1200, None, None, 300, 80),  # 20 epochs x 15 minibatches = 300 steps
        (300, 2, None, 300, 20),  # an active-learning map: the rule already gives 300 steps
        (300, None, None, 300, 20),
        (50, None, None, 300, 10),
        (1200, None, 64, 300, 64),  # an explicit size wins
        (20, None, 64, 300, 20),
    ],
)
def test_batch_size_rule(
    n: int, iterations: int | None, batch_size: int | None, max_steps: int | None, expected: int
) -> None:
    cfg = SVGPConfig(iterations=iterations, batch_size=batch_size, max_steps=max_steps)
    assert cfg.resolved_batch_size(n) == expected
    if batch_size is None and max_steps is not None:
        assert math.ceil(n / expected) * cfg.epochs <= max_steps or expected == 10 * (
            iterations or max(1, round(n / 300))
        )


def test_bad_training_input_is_refused() -> None:
    with pytest.raises(GPTrainingError, match="expected"):
        train_svgp(np.zeros((10, 3)), np.zeros((10, 2)))
    with pytest.raises(GPTrainingError, match="finite"):
        train_svgp(np.full((10, 2), np.nan), np.zeros((10, 2)))
    with pytest.raises(GPTrainingError, match="kernel"):
        SVGPConfig(kernel="periodic")  # type: ignore[arg-type]
    with pytest.raises(GPTrainingError, match="lr"):
        SVGPConfig(lr=0.0)


def test_exact_gp_trains_and_predicts() -> None:
    X, Y = noisy_bump(150, seed=8)
    ex = train_exact_gp(X, Y, ExactGPConfig(iterations=30))
    m, v = predict_torch(ex, X[:20])
    assert np.mean((m - bump(X[:20])) ** 2) < 0.02
    assert np.all(v > 0)


# -- disturbance samples --------------------------------------------------------------------------


def simulate_log(
    wind: tuple[float, float],
    duration_s: float = 20.0,
    delay_s: float = 0.0,
    z0: float = 100.0,
    log_dt: float = 0.01,
) -> FlightLog:
    """A flight of the nominal model itself plus a constant wind acceleration ``wind``.

    Commands change every 0.05 s (sinusoids); the attitude sees them ``delay_s`` late; the
    model is integrated with RK4 every ``log_dt`` (the log's rate); the battery voltage falls
    linearly and ``thrust_cmd`` comes from eq. 1-11 with the vehicle's thrust map.
    """
    model = NominalModel.from_vehicle(VEH)
    n = round(duration_s / log_dt)
    per_cmd = round(0.05 / log_dt)
    lag = round(delay_s / log_dt)
    t = log_dt * np.arange(n + 1)
    x = np.zeros(9)
    x[IZ] = z0
    X = np.empty((n + 1, 9))
    U = np.empty((n + 1, 4))
    for k in range(n + 1):
        tc = 0.05 * (k // per_cmd)
        U[k] = [
            0.15 * math.sin(0.9 * tc),
            0.12 * math.sin(0.7 * tc + 1.0),
            0.2 * math.sin(0.3 * tc),
            9.81 * (1.0 + 0.05 * math.sin(1.3 * tc)),
        ]
    for k in range(n + 1):
        X[k] = x
        if k == n:
            break
        u_att = U[max(k - lag, 0)]
        u = np.array([u_att[0], u_att[1], u_att[2], U[k, 3]])
        x = model.step(x, u, log_dt, d=np.asarray(wind))
    voltage = 16.4 - 0.05 * t
    thrust = [thrust_command(VEH.thrust, U[k, 3], voltage[k]) for k in range(n + 1)]
    return FlightLog(
        {
            "t": t,
            "x": X[:, IX],
            "y": X[:, IY],
            "z": X[:, IZ],
            "vx": X[:, IVX],
            "vy": X[:, IVY],
            "vz": X[:, IVZ],
            "roll": X[:, IPHI],
            "pitch": X[:, ITHETA],
            "yaw": X[:, IPSI],
            "roll_cmd": U[:, 0],
            "pitch_cmd": U[:, 1],
            "yaw_rate_cmd": U[:, 2],
            "thrust_cmd": np.asarray(thrust),
            "voltage": voltage,
            "wind_x": np.full(n + 1, wind[0]),
            "wind_y": np.full(n + 1, wind[1]),
        }
    )


@pytest.fixture(scope="module")
def model() -> NominalModel:
    return NominalModel.from_vehicle(VEH)


@pytest.mark.parametrize("downsample", ["mean", "pick"])
def test_recovers_a_constant_wind(model: NominalModel, downsample: str) -> None:
    wind = (0.8, -0.5)
    log = simulate_log(wind)
    s = disturbance_samples(log, model, VEH.thrust, downsample=downsample)  # type: ignore[arg-type]
    assert len(s) == pytest.approx(20.0 * 4, abs=1)
    # what remains is the error of one RK4 step of 0.05 s against the log's 0.01 s steps
    np.testing.assert_allclose(s.d, np.tile(wind, (len(s), 1)), atol=5e-3)
    assert s.wind is not None
    np.testing.assert_allclose(s.wind, np.tile(wind, (len(s), 1)))
    # the samples sit where the vehicle was (the block mean, or the end of the block)
    x_at = np.interp(s.t, log.t, log.column("x"))
    np.testing.assert_allclose(s.xy[:, 0], x_at, atol=0.5 if downsample == "mean" else 1e-9)


def test_sign_is_measured_minus_predicted(model: NominalModel) -> None:
    """A push along +x (the vehicle gains vx the model does not predict) gives d_vx > 0."""
    s = disturbance_samples(simulate_log((1.0, 0.0), duration_s=5.0), model, VEH.thrust)
    assert np.all(s.d[:, 0] > 0.9)


def test_twenty_hz_samples(model: NominalModel) -> None:
    log = simulate_log((0.3, 0.2), duration_s=3.0)
    grid, d, valid = step_disturbances(log, model, VEH.thrust)
    assert grid.dt == pytest.approx(0.05)
    assert not valid[0] and valid[1:].all()
    np.testing.assert_allclose(d[1:], np.tile([0.3, 0.2], (len(d) - 1, 1)), atol=5e-3)


def test_delay_compensation(model: NominalModel) -> None:
    """With the attitude commands delayed in the truth, the delayed prediction recovers the
    wind; the thesis' undelayed one sees the command changes as disturbance."""
    wind = (0.4, 0.6)
    log = simulate_log(wind, duration_s=10.0, delay_s=0.08)
    plain = disturbance_samples(log, model, VEH.thrust, downsample="pick")
    comp = disturbance_samples(log, model, VEH.thrust, downsample="pick", command_delay_s=0.08)
    err_plain = np.abs(plain.d - wind).max()
    err_comp = np.abs(comp.d - wind).max()
    assert err_comp < 0.01 < err_plain


def test_ground_samples_are_dropped(model: NominalModel) -> None:
    log = simulate_log((0.5, 0.0), duration_s=4.0)
    cols = log.to_dict()
    z = cols["z"].copy()
    z[log.t < 1.0] = 0.1  # "on the ground" for the first second
    cols["z"] = z
    s = disturbance_samples(FlightLog(cols), model, VEH.thrust)
    full = disturbance_samples(log, model, VEH.thrust)
    assert len(full) - len(s) == 4
    assert s.t.min() > 1.0
    with pytest.raises(DisturbanceError, match="no airborne"):
        disturbance_samples(log, model, VEH.thrust, min_altitude_m=float(z.max()) + 1.0)


def test_bad_arguments(model: NominalModel) -> None:
    log = simulate_log((0.0, 0.0), duration_s=1.0)
    with pytest.raises(DisturbanceError, match="rate_hz"):
        disturbance_samples(log, model, VEH.thrust, rate_hz=3.0)
    with pytest.raises(DisturbanceError, match="downsample"):
        disturbance_samples(log, model, VEH.thrust, downsample="median")  # type: ignore[arg-type]
    with pytest.raises(DisturbanceError, match="command_delay_s"):
        disturbance_samples(log, model, VEH.thrust, command_delay_s=-0.1)


def test_samples_concat() -> None:
    a = DisturbanceSamples(np.zeros(2), np.zeros((2, 2)), np.ones((2, 2)))
    b = DisturbanceSamples(np.ones(3), np.ones((3, 2)), np.zeros((3, 2)))
    c = a.concat(b)
    assert len(c) == 5 and c.wind is None
    with pytest.raises(DisturbanceError, match="shapes"):
        DisturbanceSamples(np.zeros(2), np.zeros((3, 2)), np.zeros((2, 2)))


@given(st.floats(0.05, 0.95), st.floats(12.0, 16.8))
def test_vectorised_thrust_inverse_matches_the_link(t_c: float, voltage: float) -> None:
    a = thrust_acceleration_array(VEH.thrust, np.array([t_c]), np.array([voltage]))[0]
    assert a == pytest.approx(thrust_acceleration(VEH.thrust, t_c, voltage), rel=1e-12)


# -- the flight path needs no torch ---------------------------------------------------------------


def test_flight_side_imports_no_torch() -> None:
    code = (
        "import sys\n"
        "import companion.gp, companion.gp.model, companion.gp.disturbance, companion.explore\n"
        "bad = sorted(m for m in ('torch', 'gpytorch') if m in sys.modules)\n"
        "print(bad)\n"
        "raise SystemExit(1 if bad else 0)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stdout + out.stderr
