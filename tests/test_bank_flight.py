"""The discrepancy bank's flight program as a routine of the companion (``sysid.routines``):
the same commands whatever the vehicle's start pose, and flown on the bundled emulator in
lockstep (deterministic by seed) it leaves a log the analysis reads, with its excitation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import load_vehicle
from companion.modes.px4_bank import SIH_LIFT_M, sih_flight_spec
from companion.modes.session import Session, SessionOptions
from companion.state import VehicleState
from sysid.discrepancy.cli import load_inputs
from sysid.discrepancy.synth import FlightSpec
from sysid.routines import BANK_TAKEOFF_M, BankFlight, fly_bank_flight
from tests.paths import VEHICLE


def _rot(yaw: float, xy: np.ndarray) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * xy[0] - s * xy[1], s * xy[0] + c * xy[1]])


def _state(t: float, p: np.ndarray, v: np.ndarray, yaw: float) -> VehicleState:
    return VehicleState(t, p, v, np.array([0.0, 0.0, yaw]), 15.5, True, "OFFBOARD", False)


@settings(max_examples=25, deadline=None)
@given(
    yaw0=st.floats(-math.pi, math.pi),
    origin=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
    seed=st.integers(0, 1000),
)
def test_the_program_flies_in_its_starts_frame(
    yaw0: float, origin: tuple[float, float], seed: int
) -> None:
    """A start rotated by ``yaw0`` and moved to ``origin``, with every later state rotated
    and moved alike, gets the same commands as a start at the origin heading east: the
    program's waypoints turn with the vehicle (roll and pitch are body-frame commands)."""
    vehicle = load_vehicle(VEHICLE)
    spec = FlightSpec(duration=10.0, control_period=0.05)
    o = np.array(origin)
    ref = BankFlight(
        spec,
        vehicle,
        np.random.default_rng(seed),
        _state(3.0, np.array([0, 0, 1.2]), np.zeros(3), 0.0),
        lambda: vehicle.thrust,
    )
    turned = BankFlight(
        spec,
        vehicle,
        np.random.default_rng(seed),
        _state(3.0, np.array([*o, 1.2]), np.zeros(3), yaw0),
        lambda: vehicle.thrust,
    )
    rng = np.random.default_rng(seed + 1)
    for t in np.arange(3.05, 9.0, 0.35):
        p = np.array([*rng.uniform(-3, 3, 2), rng.uniform(0.8, 2.0)])
        v = rng.uniform(-1, 1, 3)
        yaw = float(rng.uniform(-0.3, 0.3))
        u_ref = ref.command(_state(float(t), p, v, yaw))
        p_t = np.array([*(o + _rot(yaw0, p[:2])), p[2]])
        v_t = np.array([*_rot(yaw0, v[:2]), v[2]])
        u = turned.command(_state(float(t), p_t, v_t, yaw + yaw0))
        assert u == pytest.approx(u_ref, abs=1e-9)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_bank_flight_on_the_emulator_is_read_back_with_its_excitation(tmp_path: Path) -> None:
    vehicle = load_vehicle(VEHICLE)
    record = tmp_path / "bank.mcap"
    spec = sih_flight_spec(20.0)  # as px4-bank's
    options = SessionOptions(vehicle=vehicle, seed=4, record=record, zenoh=False)
    with Session(options) as s:
        rng = np.random.default_rng(4)
        result = fly_bank_flight(s.loop, vehicle, spec, rng, BANK_TAKEOFF_M + SIH_LIFT_M)
    assert result.t_end - result.t_start >= spec.settle + spec.duration - 0.1
    (inp,) = load_inputs([str(record)], None, 0.02)
    assert inp.window is not None  # the OFFBOARD span: the settle, then the program
    t0, t1 = inp.window
    assert t1 - t0 > spec.duration
    span = (inp.log.t >= t0) & (inp.log.t <= t1)
    col = {c: inp.log.column(c)[span] for c in ("roll_cmd", "pitch_cmd", "thrust_cmd", "z")}
    assert np.ptp(col["roll_cmd"]) > math.radians(10.0)
    assert np.ptp(col["pitch_cmd"]) > math.radians(10.0)
    assert np.ptp(col["thrust_cmd"]) > 0.1
    assert col["z"].min() > 0.5 * spec.low_z[0] and col["z"].max() < spec.z_range[1] + 1.5
