"""sysid.discrepancy: the replay equals the emulator, known answers, and diagnose finds what
was hidden (and nothing when nothing was).

The hidden-effect cases come from the bench's generator (:func:`sysid.discrepancy.bank.make_case`:
seeded, drawn from physical ranges, effect size a fixed multiple of the noise); the tests judge
the outcome against the truth themselves and never pass the truth to diagnose. They do not use
the catalog's gates (that would test the thresholds against themselves).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import load_vehicle
from companion.telemetry.flightlog import FlightLog
from sim_autopilot.config import (
    AttitudeBias,
    AttitudeResponse,
    EffectsConfig,
    GroundEffect,
    QuadraticDrag,
    RateLimit,
    ThrustCurve,
    ThrustLag,
    VoltageDependence,
    load_emulator,
)
from sysid.discrepancy import CAUSE_NAMES, LogInput, diagnose
from sysid.discrepancy.bank import Case, make_case, score
from sysid.discrepancy.cli import main as cli_main
from sysid.discrepancy.cli import parse_log_arg
from sysid.discrepancy.data import PrepOptions, prepare
from sysid.discrepancy.diagnose import DiagnoseOptions
from sysid.discrepancy.fitting import Evaluator
from sysid.discrepancy.model import (
    _limited_step,
    ground_gain,
    hover_command,
    lag_interval_mean,
    make_context,
    nominal_params,
    second_order_step,
)
from sysid.discrepancy.stats import (
    autocorr,
    block_bootstrap_gain,
    confidence_band,
    effective_size,
    fit_percent,
)
from sysid.discrepancy.synth import FlightSpec, fly, truth_from_vehicle

ROOT = Path(__file__).resolve().parents[1]
VEHICLE_PATH = ROOT / "config" / "vehicle" / "hovergames_sim.toml"
VEHICLE = load_vehicle(VEHICLE_PATH)
TAU = 0.5 * (VEHICLE.attitude.tau_roll + VEHICLE.attitude.tau_pitch)
SHORT = 30.0  # [s] flights of the fast tests
GRID = DiagnoseOptions(prep=PrepOptions(timing="grid"))
"""The synthetic flights change their commands at the log's instants (exact timing)."""


@functools.cache
def _case(effect: str, seed: int, k: float = 1.5) -> Case:
    """A hidden-effect case of the bench's generator (cached: several tests use one)."""
    return make_case(effect, seed, k=k, vehicle=VEHICLE, duration=SHORT)


def _noise_free(effects: EffectsConfig, seed: int = 3, duration: float = 20.0) -> FlightLog:
    truth = truth_from_vehicle(VEHICLE, position_noise=0.0, velocity_noise=0.0, attitude_noise=0.0)
    truth = dataclasses.replace(truth, effects=effects)
    log, _ = fly(truth, VEHICLE, np.random.default_rng(seed), FlightSpec(duration=duration))
    return log


# -- the replay is the emulator's physics ---------------------------------------------------------

EFFECTS = {
    "none": EffectsConfig(),
    "thrust_lag": EffectsConfig(thrust_lag=ThrustLag(True, 0.06)),
    "quadratic_drag": EffectsConfig(quadratic_drag=QuadraticDrag(True, 0.08)),
    "ground_effect": EffectsConfig(ground_effect=GroundEffect(True, 0.15)),
    "attitude_bias": EffectsConfig(attitude_bias=AttitudeBias(True, 0.04, -0.03)),
    "rate_limit": EffectsConfig(rate_limit=RateLimit(True, 1.5)),
    "thrust_curve": EffectsConfig(thrust_curve=ThrustCurve(True, 0.8, hover_command(VEHICLE))),
    "voltage_dependence": EffectsConfig(voltage_dependence=VoltageDependence(True, 2.0)),
    "attitude_response": EffectsConfig(attitude_response=AttitudeResponse(True, 14.0, 0.45)),
}


@pytest.mark.parametrize("name", list(EFFECTS))
def test_replay_with_the_truths_parameters_reproduces_the_emulator(name: str) -> None:
    eff = EFFECTS[name]
    log = _noise_free(eff)
    tr = prepare(LogInput("x", log), 0, PrepOptions(attitude_tau=TAU))
    P = nominal_params(VEHICLE, eff)
    ctx = make_context(VEHICLE, eff, [tr])
    r = Evaluator([tr], ctx, ("roll", "pitch", "acc_x", "acc_y", "acc_z")).residuals(P)
    for c in ("roll", "pitch"):
        e = r.cat(c)
        tol = 2e-3 if name == "rate_limit" else 2e-4  # the emulator clips per physics step
        assert np.sqrt(np.mean(e**2)) < tol, (c, np.sqrt(np.mean(e**2)))
    for c in ("acc_x", "acc_y", "acc_z"):
        e = r.cat(c)
        # far below the 0.14 m/s^2 noise of the 0.1 s windows the analysis uses
        assert np.sqrt(np.mean(e**2)) < 0.01, (c, np.sqrt(np.mean(e**2)))
    # ... and the effect matters: without it the replay is worse
    if name != "none":
        r0 = Evaluator([tr], ctx, ("roll", "pitch", "acc_x", "acc_y", "acc_z")).residuals(
            nominal_params(VEHICLE)
        )
        worse = sum(r0.sse(c) for c in r0.e) > 1.5 * sum(r.sse(c) for c in r.e)
        assert worse, name


def test_an_effect_at_its_null_value_changes_nothing() -> None:
    log = _noise_free(EffectsConfig(), duration=10.0)
    tr = prepare(LogInput("x", log), 0)
    ctx = make_context(VEHICLE, None, [tr])
    P = nominal_params(VEHICLE)
    ev = Evaluator([tr], ctx, ("roll", "pitch", "acc_x", "acc_y", "acc_z"))
    base = ev.residuals(P)
    for key in ("bias_roll", "bias_pitch", "inv_rate", "curvature", "lag_tau", "ge_R2", "quad_c",
                "dm", "payload"):  # fmt: skip
        Q = {**P, key: 0.0}
        r = ev.residuals(Q)
        for c in base.e:
            assert np.array_equal(base.cat(c), r.cat(c)), (key, c)


# -- known answers ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("y0", "target", "rate"), [(0.0, 0.3, 1.0), (0.0, 0.3, 100.0), (0.2, -0.1, 2.0)]
)
def test_rate_limited_lag_step_matches_fine_integration(
    y0: float, target: float, rate: float
) -> None:
    tau, dt = 0.07, 0.05
    y, n = y0, 200000
    for _ in range(n):
        y += max(-rate, min(rate, (target - y) / tau)) * dt / n
    assert _limited_step(y0, target, dt, tau, rate) == pytest.approx(y, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    omega_n=st.floats(1.0, 900.0),
    zeta=st.floats(0.0, 3.0),
    s=st.lists(st.floats(0.0, 0.3), min_size=1, max_size=5),
)
def test_second_order_step_equals_the_matrix_exponential(
    omega_n: float, zeta: float, s: list[float]
) -> None:
    """The closed form of the held-input step (under-, critically and overdamped) against
    scipy's expm of the augmented system."""
    c, tau = 1.0 / omega_n**2, 2.0 * zeta / omega_n
    Phi, Gam = second_order_step(c, tau, np.array(s))
    A = np.array([[0.0, 1.0], [-1.0 / c, -tau / c], [0.0, 0.0]])
    for i, si in enumerate(s):
        M = np.zeros((3, 3))
        M[:, :2] = A * si
        M[1, 2] = si / c
        E = scipy.linalg.expm(M)
        np.testing.assert_allclose(Phi[i], E[:2, :2], atol=1e-9 * max(1.0, omega_n))
        np.testing.assert_allclose(Gam[i], E[:2, 2], atol=1e-9 * max(1.0, omega_n))


def test_ground_gain_known_values() -> None:
    R = 0.12
    z = np.array([R / 4, R / 2, R, 10.0])
    g = ground_gain(z, R * R)
    assert g[0] == pytest.approx(4.0 / 3.0) and g[1] == pytest.approx(4.0 / 3.0)
    assert g[2] == pytest.approx(1.0 / (1.0 - 1.0 / 16.0))
    assert g[3] == pytest.approx(1.0, abs=1e-4)
    assert np.all(ground_gain(z, 0.0) == 1.0)


def test_thrust_lag_interval_mean_of_a_step() -> None:
    h, tau = 0.02, 0.05
    F = np.r_[np.zeros(5), np.ones(20)]
    m = lag_interval_mean(F, tau, h)
    # mean over the first interval after the step of 1 - exp(-t / tau)
    exact = 1.0 - tau * (1.0 - math.exp(-h / tau)) / h
    assert m[5] == pytest.approx(exact)
    assert m[4] == 0.0 and m[-1] == pytest.approx(1.0, abs=1e-3)


def test_statistics_known_answers() -> None:
    rng = np.random.default_rng(1)
    e = rng.standard_normal(20000)
    r = autocorr(e, 10)
    assert r[0] == pytest.approx(1.0) and np.all(np.abs(r[1:]) < confidence_band(len(e)))
    assert effective_size([e], 25) == pytest.approx(len(e), rel=0.1)
    rho = 0.8  # AR(1): n (1 - rho) / (1 + rho) independent samples
    x = np.zeros(200000)
    w = rng.standard_normal(len(x))
    for i in range(1, len(x)):
        x[i] = rho * x[i - 1] + w[i]
    assert effective_size([x], 200) == pytest.approx(len(x) * (1 - rho) / (1 + rho), rel=0.15)
    y = np.linspace(-1.0, 1.0, 101)
    assert fit_percent(y, np.zeros_like(y)) == 100.0
    assert fit_percent(y, y - y.mean()) == pytest.approx(0.0)
    g = block_bootstrap_gain(y[:, None], e[:101, None], e[:101, None], 10, 50, rng)
    assert g.gain == 0.0 and g.std == 0.0


# -- diagnose: hidden effect found, clean data give none -------------------------------------------


@pytest.fixture(scope="module")
def clean_case() -> Case:
    return make_case("clean", 101, vehicle=VEHICLE, duration=SHORT)


def test_clean_data_give_none(clean_case: Case) -> None:
    d = diagnose(
        VEHICLE, clean_case.train, clean_case.validate, holdout=clean_case.holdout, options=GRID
    )
    assert d.verdict == "none", [(f.effect, f.parameters) for f in d.findings]
    assert not d.untestable, d.untestable  # the flights excite every cause
    # "none" is said because every channel passes its checks, each at its noise floor
    assert set(d.checks) == {"roll", "pitch", "acc_x", "acc_y", "acc_z"}
    assert all(k.passed and k.rms < 1.2 * k.floor for k in d.checks.values()), d.checks
    for chans in d.fit.values():
        for v in chans.values():
            assert v["after"] == v["before"]


@pytest.mark.parametrize("seed", [8, 13, 9])  # thrust_lag, thrust_curve, quadratic_drag
def test_hidden_effect_is_named_with_its_parameter_and_a_gain(seed: int) -> None:
    effect = CAUSE_NAMES[seed % len(CAUSE_NAMES)]
    case = _case(effect, seed)
    d = diagnose(VEHICLE, case.train, case.validate, holdout=case.holdout, options=GRID)
    assert d.verdict == "discrepancy" and d.findings[0].effect == effect, (
        effect,
        [(f.effect, f.parameters) for f in d.findings],
    )
    top = d.findings[0]
    for name, want in case.expected.items():
        got = top.parameters[name] - top.null.get(name, 0.0)
        assert got == pytest.approx(want, rel=0.2), (name, got, want)
    assert top.fit_after > top.fit_before  # validation
    out = score(case, d, 0.0)
    assert out.status == "right" and out.gain_holdout > 0.0, out


def test_holdout_logs_do_not_change_the_selection(clean_case: Case) -> None:
    case = _case("thrust_lag", 8)
    a = diagnose(VEHICLE, case.train, case.validate, options=GRID)
    # a held-out log with a very different vehicle: only the final fit table may change
    b = diagnose(VEHICLE, case.train, case.validate, holdout=clean_case.holdout, options=GRID)
    assert [f.effect for f in a.findings] == [f.effect for f in b.findings]
    assert a.findings[0].parameters == b.findings[0].parameters
    assert "holdout" in b.fit and "holdout" not in a.fit


def test_same_inputs_same_diagnosis(clean_case: Case) -> None:
    a = diagnose(VEHICLE, clean_case.train[:2], clean_case.validate, options=GRID)
    b = diagnose(VEHICLE, clean_case.train[:2], clean_case.validate, options=GRID)
    assert a.verdict == b.verdict and a.fit == b.fit


# -- bad input says what cannot be tested and why -------------------------------------------------


def _edit(log: FlightLog, **cols: np.ndarray | float) -> FlightLog:
    d = log.to_dict()
    for k, v in cols.items():
        d[k] = np.full(len(log), v) if isinstance(v, float) else v
    return FlightLog(d)


def test_too_short_logs_test_nothing_and_say_why(clean_case: Case) -> None:
    short = [LogInput(i.name, i.log.between(0.0, 1.5)) for i in clean_case.validate]
    d = diagnose(VEHICLE, clean_case.train, short, options=GRID)
    assert d.verdict == "untested" and not d.findings
    assert {e for e, _ in d.untestable} == set(CAUSE_NAMES)
    assert all("validation" in why for _, why in d.untestable)


def test_missing_and_unexcited_channels_name_the_causes(clean_case: Case) -> None:
    # roll command constant, voltage not recorded (the loader's default), velocity not recorded
    # but an acceleration column is: what is left is tested, the rest says why not
    tr = []
    for i in clean_case.train:
        az = np.gradient(i.log.column("vz"), i.log.t)
        log = _edit(i.log, roll_cmd=0.0, voltage=16.0)
        log = FlightLog({**log.to_dict(), "az": az})
        tr.append(LogInput(i.name, log, defaulted=("vx", "vy", "vz", "voltage")))
    d = diagnose(VEHICLE, tr, clean_case.validate, options=GRID)
    why = dict(d.untestable)
    assert "attitude_gain" not in why  # still tested, on pitch
    assert any("tested on pitch only" in n and "roll_cmd constant" in n for n in d.notes)
    assert "voltage not recorded" in why["thrust_voltage"]
    assert "velocity not recorded" in why["linear_drag"]
    assert "velocity not recorded" in why["quadratic_drag"]
    assert "thrust_lag" not in why and "thrust_scale" not in why  # vertical channel from az
    # no velocity and no acceleration: the translational model has no output at all
    bare = [LogInput(i.name, i.log, defaulted=("vx", "vy", "vz")) for i in clean_case.train]
    why = dict(diagnose(VEHICLE, bare, clean_case.validate, options=GRID).untestable)
    assert all("no velocity and no acceleration" in why[c] for c in ("thrust_scale", "wind"))


def test_log_window_argument() -> None:
    assert parse_log_arg("a/b.csv") == (Path("a/b.csv"), None)
    assert parse_log_arg("a@b.csv@1.5:20") == (Path("a@b.csv"), (1.5, 20.0))
    with pytest.raises(ValueError, match="window"):
        parse_log_arg("a.csv@3:1")


# -- the command and its files ------------------------------------------------------------------


def test_cli_writes_report_and_a_loadable_extended_simulation(tmp_path: Path) -> None:
    case = _case("thrust_lag", 8)
    paths: dict[str, list[str]] = {}
    for part in ("train", "validate", "holdout"):
        paths[part] = []
        for inp in getattr(case, part):
            p = tmp_path / f"{inp.name}.csv"
            inp.log.to_csv(p)
            paths[part].append(str(p))
    out = tmp_path / "out"
    rc = cli_main(
        ["-q", "diagnose", "--vehicle", str(VEHICLE_PATH), "--train", *paths["train"],
         "--validate", *paths["validate"], "--holdout", *paths["holdout"], "--out", str(out),
         "--timing", "grid"]
    )  # fmt: skip
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["verdict"] == "discrepancy"
    f = rep["findings"][0]
    for key in ("effect", "axis", "parameters", "ci", "fit_before", "fit_after", "channel",
                "evidence"):  # fmt: skip
        assert key in f
    assert f["effect"] == "thrust_lag"
    assert {"parameter_updates", "ambiguous", "untestable"} <= set(rep)
    md = (out / "report.md").read_text()
    assert md.splitlines()[0].startswith("**Discrepancy: thrust_lag")
    assert (out / "fit.png").is_file() and (out / "signature_thrust_lag.png").is_file()
    emu = load_emulator(out / "extended_emulator.toml")
    assert emu.effects.thrust_lag.enabled
    assert emu.effects.thrust_lag.tau == pytest.approx(f["parameters"]["tau"], rel=1e-5)
    veh = load_vehicle(out / "updated_vehicle.toml")
    assert veh == VEHICLE  # a structural effect changes no vehicle parameter
    # the written file reproduces the reported held-out gain
    tracks = [prepare(i, 10 + k, PrepOptions(attitude_tau=TAU)) for k, i in enumerate(case.holdout)]
    ctx = make_context(veh, emu.effects, tracks)
    r = Evaluator(tracks, ctx, ("acc_z",)).residuals(nominal_params(veh, emu.effects))
    y = r.cat_y("acc_z")
    assert fit_percent(y, r.cat("acc_z")) == pytest.approx(
        rep["fit"]["holdout"]["acc_z"]["after"], abs=0.05
    )
    assert rep["fit"]["holdout"]["acc_z"]["after"] > rep["fit"]["holdout"]["acc_z"]["before"]


def test_cli_bad_input_exit_codes(tmp_path: Path) -> None:
    assert cli_main(["-q", "diagnose", "--vehicle", str(tmp_path / "no.toml"), "--train", "x.csv",
                     "--validate", "y.csv", "--out", str(tmp_path / "o")]) == 2  # fmt: skip
