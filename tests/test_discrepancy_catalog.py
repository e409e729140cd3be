"""sysid.discrepancy.catalog: every cause carries its knowledge, and the truth without effects
is the companion's nominal model.

Every cause has parameters with bounds, a signature variable the selection knows, a way to
start its fit, a bank generator that hides it, and (when it is a property of the vehicle, not
of the flight) an emulator effect or vehicle-file value the analysis can write. The emulator's
truth with no effect switched on equals the companion's model (eq. 1-6) integrated finely.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from companion.config import load_vehicle
from companion.model.quadrotor import continuous_function, param_vector
from sim_autopilot.config import EffectsConfig
from sim_autopilot.physics.effects import enabled_effects
from sim_autopilot.physics.vehicle import InnerLoopCommand, TruthVehicle, thrust_command_for
from sim_autopilot.wind.fields import ConstantWindField
from sysid.discrepancy.bank import draw
from sysid.discrepancy.catalog import CATALOG, CAUSE_NAMES, PARAMETER_CAUSES
from sysid.discrepancy.synth import truth_from_vehicle

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = load_vehicle(ROOT / "config" / "vehicle" / "hovergames_sim.toml")
SIGNATURES = {
    "model attitude rate", "commanded angle", "constant", "thrust acceleration",
    "battery voltage", "thrust command", "thrust command rate", "altitude", "velocity",
    "speed times velocity", "time", "position",
}  # fmt: skip
"""The signature variables :meth:`sysid.discrepancy.selection.Selector.signature_samples`
computes."""
EMULATOR_EFFECT = {
    "thrust_lag": "thrust_lag",
    "quadratic_drag": "quadratic_drag",
    "ground_effect": "ground_effect",
    "attitude_bias": "attitude_bias",
    "rate_limit": "rate_limit",
    "thrust_curve": "thrust_curve",
    "attitude_response": "attitude_response",
}
"""Structural causes that are emulator effects; payload_change and wind are events of a flight
(a payload, a wind field), written as such."""


@pytest.mark.parametrize("name", CAUSE_NAMES)
def test_every_cause_has_bounds_signature_generator_and_a_home(name: str) -> None:
    c = CATALOG[name]
    assert c.name == name and c.params and c.explains
    for ps in c.params:
        assert ps.lower < ps.upper, ps
    assert c.signature in SIGNATURES
    # the bank hides it: at the top of its range the truth (or the flight) differs
    hidden = draw(name, VEHICLE, np.random.default_rng(0))
    base = truth_from_vehicle(VEHICLE)
    lo, hi = hidden.s_range
    s = hi if hidden.increasing else lo
    changed = (
        hidden.apply(base, s) != base or hidden.payload(s, 0) != () or hidden.wind(s) is not None
    )
    assert changed, name
    # where a finding goes: the vehicle file (parameter causes), an emulator effect, or events
    if name in PARAMETER_CAUSES:
        assert c.kind == "parameter"
    elif name in EMULATOR_EFFECT:
        assert EMULATOR_EFFECT[name] in EffectsConfig.__dataclass_fields__
    else:
        assert name in ("payload_change", "wind")


def test_every_emulator_effect_is_a_catalog_cause() -> None:
    on = {f: dataclasses.replace(getattr(EffectsConfig(), f), enabled=True)
          for f in EffectsConfig.__dataclass_fields__}  # fmt: skip
    names = set(enabled_effects(EffectsConfig(**on)))
    assert names == set(EffectsConfig.__dataclass_fields__)
    covered = set(EMULATOR_EFFECT.values()) | {"voltage_dependence"}  # thrust_voltage's form
    assert names == covered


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
