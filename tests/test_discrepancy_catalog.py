"""sysid.discrepancy.catalog: every cause carries its knowledge, and the truth without effects
is the companion's nominal model.

Every cause (one entry of a module of sysid.discrepancy.causes) has its replay (its model
parameters have null values and move the replay), bounds and a difference step for every key
it frees, starts within those bounds (or a linear solve), a testability rule or none needed,
a signature variable the selection knows, a bank generator that hides it, and a writer: the
vehicle-file values, the emulator table or the comment a finding becomes. Every emulator effect
is read by a cause's replay and written back by its writer (the round trip gives the effect's
values). The emulator's truth with no effect switched on equals the companion's model (eq. 1-6)
integrated finely.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from companion.config import load_vehicle
from companion.model.quadrotor import continuous_function, param_vector
from sim_autopilot.config import (
    EffectsConfig,
)
from sim_autopilot.physics.effects import enabled_effects
from sim_autopilot.physics.vehicle import InnerLoopCommand, TruthVehicle, thrust_command_for
from sim_autopilot.wind.fields import ConstantWindField
from sysid.discrepancy.bank import draw
from sysid.discrepancy.catalog import (
    CATALOG,
    CAUSE_NAMES,
    PARAMETER_CAUSES,
    Gates,
    fd_step,
    file_updates,
)
from sysid.discrepancy.data import LogInput, prepare
from sysid.discrepancy.diagnose import Diagnosis, Finding
from sysid.discrepancy.extend import vehicle_params_of, write_extended
from sysid.discrepancy.fitting import Evaluator
from sysid.discrepancy.model import make_context, nominal_params
from sysid.discrepancy.refit import emulator_of
from sysid.discrepancy.selection import Problem, Selector
from sysid.discrepancy.synth import FlightSpec, fly, truth_from_vehicle

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = load_vehicle(ROOT / "config" / "vehicle" / "hovergames_sim.toml")
SIGNATURES = {
    "model attitude rate", "commanded angle", "constant", "thrust acceleration",
    "thrust command rate", "time", "position",
}  # fmt: skip
"""The signature variables :meth:`sysid.discrepancy.selection.Selector.signature_samples`
computes; a cause may bring its own (``signature_of``)."""
CHANNELS = ("roll", "pitch", "acc_x", "acc_y", "acc_z")
ALL_ON = EffectsConfig(
    **{f: dataclasses.replace(getattr(EffectsConfig(), f), enabled=True)
       for f in EffectsConfig.__dataclass_fields__}
)  # fmt: skip
"""Every emulator effect on, at its default values (none of them null)."""


@functools.cache
def _selector() -> Selector:
    """A selection over one short noise-free flight (the hooks' view of a fit)."""
    truth = truth_from_vehicle(VEHICLE, position_noise=0.0, velocity_noise=0.0, attitude_noise=0.0)
    log, _ = fly(truth, VEHICLE, np.random.default_rng(3), FlightSpec(duration=20.0))
    tr = prepare(LogInput("x", log), 0)
    ctx = make_context(VEHICLE, None, [tr])
    prob = Problem(
        [tr], [tr], ctx, nominal_params(VEHICLE), VEHICLE.body.radius, ("roll", "pitch"),
        ("acc_x", "acc_y", "acc_z"), CAUSE_NAMES,
    )  # fmt: skip
    return Selector(prob, Gates(), np.random.default_rng(0))  # no gate is used here


@pytest.mark.parametrize("name", CAUSE_NAMES)
def test_every_cause_has_bounds_signature_generator_and_a_writer(name: str) -> None:
    c = CATALOG[name]
    assert c.name == name and c.params and c.explains
    for ps in c.all_params:
        assert ps.lower < ps.upper, ps
    assert (c.signature in SIGNATURES) != (c.signature_of is not None), c.signature
    # the bank hides it: at the top of its range the truth (or the flight) differs
    hidden = draw(name, VEHICLE, np.random.default_rng(0))
    assert hidden.effect == name
    base = truth_from_vehicle(VEHICLE)
    lo, hi = hidden.s_range
    s = hi if hidden.increasing else lo
    changed = (
        hidden.apply(base, s) != base or hidden.payload(s, 0) != () or hidden.wind(s) is not None
    )
    assert changed, name
    # where a finding goes: the vehicle file (parameter causes), an emulator table, or a note
    if name in PARAMETER_CAUSES:
        assert c.kind == "parameter" and c.vehicle_file is not None
    else:
        assert c.kind == "structural" and c.vehicle_file is None
        assert (c.emulator_table is None) != (c.note is None), name


@pytest.mark.parametrize("name", CAUSE_NAMES)
def test_every_cause_has_a_replay_bounds_and_starts(name: str) -> None:
    sel = _selector()
    P0 = sel.prob.nominal
    c = CATALOG[name]
    keys = sel.keys(name)
    assert keys, name
    for k in keys:
        lo, hi = sel.bounds[k]
        assert lo < hi and fd_step(k, P0.get(k, 0.0), VEHICLE.body.mass, sel.h) > 0.0, k
    # its null is the simulation as given: every model key of its parameters has a value
    for ps in c.params:
        if ps.key in keys:
            assert ps.key in P0, ps.key
    # starts within the bounds, or a linear solve
    assert (c.starts is None) == (c.solve is not None), name
    Q = sel.params_with(P0, [name])
    points = sel.starts(name, Q) if c.solve is None else [c.solve(sel, Q)]
    for point in points:
        for k, v in point.items():
            assert sel.bounds[k][0] <= v <= sel.bounds[k][1], (k, v)
    # its signature variable, at every window (or sample) of its channels
    es, xs, _ = sel.signature_samples(name, Q, sel.prob.validate)
    assert es and all(
        len(e) == len(x) and np.isfinite(x).all() for e, x in zip(es, xs, strict=True)
    )
    # the replay: moving its keys off the null changes the residuals
    moved = dict(Q)
    for k in keys:
        lo, hi = sel.bounds[k]
        moved[k] = Q[k] + 0.1 * (hi - Q[k]) if hi > Q[k] else 0.5 * (lo + hi)
    ev = Evaluator(sel.prob.train, sel.prob.ctx, CHANNELS)
    r0, r1 = ev.residuals(Q), ev.residuals(moved)
    assert any(not np.allclose(r0.cat(ch), r1.cat(ch)) for ch in CHANNELS), name


def test_every_emulator_effect_is_read_and_written_by_a_cause() -> None:
    """An emulator file's effect enters the replay (the ``emulator`` hooks) and a finding of it
    is written back (the ``emulator_table`` hooks): the round trip gives the effect's values."""
    assert set(enabled_effects(ALL_ON)) == set(EffectsConfig.__dataclass_fields__)
    P = nominal_params(VEHICLE, ALL_ON)
    ctx = make_context(VEHICLE, ALL_ON, [])
    tables: dict[str, dict[str, float]] = {}
    for c in CATALOG.values():
        if c.emulator_table is not None:
            entry = c.emulator_table(P, ctx)
            assert entry is not None, c.name
            tables[entry[0]] = entry[1]
    assert set(tables) == set(EffectsConfig.__dataclass_fields__)
    for name, table in tables.items():
        cfg = getattr(ALL_ON, name)
        for key, value in table.items():
            assert value == pytest.approx(getattr(cfg, key), rel=1e-9), (name, key)
    # and each effect alone moves the replay's parameters off the nominal
    P_nom = nominal_params(VEHICLE)
    for name in EffectsConfig.__dataclass_fields__:
        alone = EffectsConfig(**{name: getattr(ALL_ON, name)})
        assert nominal_params(VEHICLE, alone) != P_nom, name


def test_the_truth_without_effects_is_the_companion_nominal_model() -> None:
    veh = dataclasses.replace(
        VEHICLE, attitude=dataclasses.replace(VEHICLE.attitude, delay=0.0)
    )  # the companion's eq. 1-6 has no delay (eq. 1-9 adds it as a shift)
    truth = truth_from_vehicle(veh, position_noise=0.0, velocity_noise=0.0, attitude_noise=0.0)
    dt = 0.0025
    sim = TruthVehicle(truth, ConstantWindField(), np.random.default_rng(0), dt, position=(0, 0, 2))
    f = continuous_function()
    p = param_vector(veh)
    x = np.array([0.0, 0.0, 2.0, 0, 0, 0, 0, 0, 0])
    u = np.array([0.15, -0.1, 0.2, 10.5])  # roll, pitch [rad], yaw rate [rad/s], T_d [m/s^2]
    for _ in range(round(1.0 / dt)):
        T_c = thrust_command_for(float(u[3]), sim.voltage, truth.thrust)
        sim.step(InnerLoopCommand(float(u[0]), float(u[1]), float(u[2]), T_c))
        h = dt / 10
        for _ in range(10):  # RK4 of the companion's model, finer than the emulator's step
            k1 = np.asarray(f(x, u, ca.DM.zeros(2), p)).ravel()
            k2 = np.asarray(f(x + h / 2 * k1, u, ca.DM.zeros(2), p)).ravel()
            k3 = np.asarray(f(x + h / 2 * k2, u, ca.DM.zeros(2), p)).ravel()
            k4 = np.asarray(f(x + h * k3, u, ca.DM.zeros(2), p)).ravel()
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    s = sim.truth()
    assert np.allclose(s.p_enu, x[0:3], atol=2e-3), (s.p_enu, x[0:3])
    assert np.allclose(s.v_enu, x[3:6], atol=2e-3), (s.v_enu, x[3:6])
    assert math.isclose(s.roll, x[6], abs_tol=1e-9) and math.isclose(s.pitch, x[7], abs_tol=1e-9)


def test_the_writers_give_the_file_updates_of_the_found_causes() -> None:
    """``catalog.file_updates`` (report.json's ``parameter_updates``) with known answers: a
    parameter cause changes its key in both files, a structural one its emulator table, a mass
    both the mass and a_T (thrust per command at the new mass); causes not found change nothing."""
    ctx = make_context(VEHICLE, None, [])
    P0 = nominal_params(VEHICLE)
    P1 = {**P0, "delay": P0["delay"] + 0.02, "lag_tau": 0.06, "payload": 0.3, "kD": 0.5}

    def rows(found: set[str]) -> set[tuple[Any, ...]]:
        return {(u["file"], u["key"], u["effect"], round(u["old"], 9), round(u["new"], 9))
                for u in file_updates(found, P0, P1, ctx)}  # fmt: skip

    d0, d1 = round(P0["delay"], 9), round(P1["delay"], 9)
    assert rows({"delay"}) == {("vehicle", "attitude.delay", "delay", d0, d1),
                               ("emulator", "attitude.delay", "delay", d0, d1)}  # fmt: skip
    assert rows({"thrust_lag"}) == {("emulator", "effects.thrust_lag.tau", "thrust_lag", 0.0, 0.06)}
    m0 = ctx.m_body
    a1 = round(P0["a_T"] * (m0 + 0.3) / m0, 9)
    assert rows({"mass"}) == {
        (f, k, "mass", round(old, 9), new)
        for f in ("vehicle", "emulator")
        for k, old, new in (("body.mass", m0, round(m0 + 0.3, 9)), ("thrust.a_T", P0["a_T"], a1))
    }
    assert rows(set()) == set()  # kD moved in P1, but linear_drag was not found


def test_a_stand_in_changes_the_vehicle_file_only_and_never_a_found_cause_s_key() -> None:
    """A structural finding's rival standing in for it (quadratic drag flown as the linear
    fit) changes the vehicle file, not the emulator file (that holds the quadratic drag), and
    gives way to a cause found for the same key."""
    ctx = make_context(VEHICLE, None, [])
    P0 = nominal_params(VEHICLE)
    P1 = {**P0, "quad_c": 0.7, "kD": 0.5}
    stand_in = {"quadratic_drag": {"body.drag_kD": 0.9}}
    kD0 = VEHICLE.body.drag_kD
    rows = file_updates({"quadratic_drag"}, P0, P1, ctx, stand_in)
    assert {(u["file"], u["key"], u["effect"], u["old"], u["new"]) for u in rows} == {
        ("vehicle", "body.drag_kD", "quadratic_drag (stand-in)", kD0, 0.9),
        ("emulator", "effects.quadratic_drag.coefficient", "quadratic_drag", 0.0, 0.7),
    }
    both = file_updates({"quadratic_drag", "linear_drag"}, P0, P1, ctx, stand_in)
    drag = {(u["file"], u["effect"], u["new"]) for u in both if u["key"] == "body.drag_kD"}
    assert drag == {("vehicle", "linear_drag", 0.5), ("emulator", "linear_drag", 0.5)}


def test_the_vehicle_file_flies_the_stand_in_and_the_emulator_file_the_finding(
    tmp_path: Path,
) -> None:
    """A quadratic drag that ties with a linear drag: the updated vehicle file (the companion's
    model, linear drag only) takes the linear fit and says so; the extended emulator file
    holds the quadratic drag with the drag of the simulation as given (no drag counted twice)."""
    ctx = make_context(VEHICLE, None, [])
    P0 = nominal_params(VEHICLE)
    finding = Finding(
        "quadratic_drag", None, {"coefficient": 0.7}, {"coefficient": (0.6, 0.8)},
        {"coefficient": 0.0}, 50.0, 60.0, "acc_x+acc_y+acc_z", {}, ("linear_drag",),
        {"body.drag_kD": 0.9},
    )  # fmt: skip
    stand_in = {"quadratic_drag": finding.vehicle_stand_in}
    P1 = {**P0, "quad_c": 0.7}
    d = Diagnosis(
        "ambiguous", [finding], [("linear_drag", "quadratic_drag")], [], [],
        file_updates({"quadratic_drag"}, P0, P1, ctx, stand_in), {}, {}, {}, P0, P1, ctx, {},
        None, [], VEHICLE, None,
    )  # fmt: skip
    paths = write_extended(d, tmp_path, "test", None)
    text = paths["vehicle"].read_text()
    assert "drag_kD = 0.9  # changed by the discrepancy analysis" in text
    assert "linear_drag's fit on the same data, standing in for quadratic_drag" in text
    assert load_vehicle(paths["vehicle"]).body.drag_kD == 0.9
    emulator = emulator_of(paths["emulator"].read_text())
    assert emulator.body.drag_kD == VEHICLE.body.drag_kD
    assert emulator.effects.quadratic_drag.enabled
    assert emulator.effects.quadratic_drag.coefficient == pytest.approx(0.7)
    assert vehicle_params_of(d).body.drag_kD == VEHICLE.body.drag_kD
