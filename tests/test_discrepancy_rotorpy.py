"""The RotorPy bank source: the bridge (hover, a roll step, frames, determinism) and a small
subset of the bank run through its CLI."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("rotorpy", reason="rotorpy is not installed (pip install -e '.[sysid]')")

from sysid.discrepancy.rotorpy_flight import (
    FULL_SCALE,
    PHYSICS_DT,
    Bridge,
    euler_zxy,
    fly,
    nominal_truth,
    quat_zxy,
)
from sysid.discrepancy.rotorpy_source import hover_trim, prior_vehicle
from sysid.discrepancy.synth import FlightSpec


@pytest.mark.parametrize(
    "angles", [(0.0, 0.0, 0.0), (0.3, 0.0, 0.0), (0.0, -0.4, 0.0), (0.2, 0.1, 1.0), (-0.5, 0.3, -2)]
)
def test_zxy_round_trip_and_scipy(angles: tuple[float, float, float]) -> None:
    roll, pitch, yaw = angles
    q = quat_zxy(*angles)
    ref = Rotation.from_euler("ZXY", [yaw, roll, pitch]).as_quat()
    assert np.allclose(q, ref, atol=1e-12) or np.allclose(q, -ref, atol=1e-12)
    assert np.allclose(euler_zxy(q), angles, atol=1e-12)


def test_hover_trim_is_the_linear_thrust_maps_hover_and_holds() -> None:
    """F = T_c * full_thrust, full thrust FULL_SCALE weights: the hover command is
    1 / FULL_SCALE, the trim flight finds it, and held open loop for 2 s it neither climbs nor
    drifts."""
    truth = nominal_truth()
    tc = 1.0 / FULL_SCALE
    assert hover_trim(truth, seconds=6.0) == pytest.approx(tc, abs=2e-3)
    br = Bridge(truth, (0.0, 0.0, 1.0))
    for _ in range(round(2.0 / PHYSICS_DT)):
        br.step(0.0, 0.0, 0.0, tc)
    assert abs(float(br.state["x"][2]) - 1.0) < 1e-3
    assert np.all(np.abs(br.state["v"]) < 1e-3)


def test_roll_step_responds_and_tilts_right() -> None:
    """A +10 deg roll step: RotorPy's loop settles on the command (unit gain) within 0.4 s, with
    a rise time of a few tens of ms, and the vehicle accelerates to its right (-y, ENU/FLU)."""
    truth = nominal_truth()
    br = Bridge(truth, (0.0, 0.0, 1.0))
    step = math.radians(10.0)
    tc = 1.0 / FULL_SCALE / math.cos(step)
    roll = []
    for _ in range(round(0.6 / PHYSICS_DT)):
        br.step(step, 0.0, 0.0, tc)
        roll.append(euler_zxy(br.state["q"])[0])
    r = np.array(roll)
    t63 = (np.argmax(r >= 0.632 * step) + 1) * PHYSICS_DT
    assert 0.02 <= t63 <= 0.15
    assert abs(r[round(0.4 / PHYSICS_DT)] - step) < 0.02 * step
    assert float(br.state["v"][1]) < -0.3


def test_same_seed_same_flight() -> None:
    truth = nominal_truth()
    vehicle = prior_vehicle(truth, 0.5)
    spec = FlightSpec(duration=2.0, settle=0.5)
    a, _ = fly(truth, vehicle, np.random.default_rng(7), spec)
    b, _ = fly(truth, vehicle, np.random.default_rng(7), spec)
    for c in a.columns:
        assert np.array_equal(a.column(c), b.column(c))
    assert np.std(a.column("roll_cmd")) > 0.0


@pytest.mark.slow
@pytest.mark.timeout(1800)  # a hang guard: about 5 min on an idle machine, 3x that under load
def test_bank_subset_cli(tmp_path: Path) -> None:
    """The documented CI subset: seed 0 hiding ``mass`` and its clean control, 15 s flights,
    the vehicle identified afresh from 15 s flights (an empty cache), 2 workers. The clean
    control may not name a cause, and the hidden cause must be among the named ones (right or
    ambiguous: mass and thrust_scale are not separable by these flights)."""
    out = tmp_path / "outcomes.json"
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path))
    cmd = [
        "nice", "-n", "10",  # below the real-time PX4 tests the other worker may be running
        sys.executable, "-m", "sysid.discrepancy.rotorpy_source", "--seeds", "1",
        "--effects", "mass", "--duration", "15", "--id-duration", "15",
        "--jobs", "2", "--json", str(out),
    ]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1750, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "hidden \\ named" in res.stdout
    outcomes = json.loads(out.read_text())
    assert sorted(o["effect"] for o in outcomes) == ["clean", "mass"]
    for o in outcomes:
        if o["effect"] == "clean":
            assert o["status"] != "false_alarm", o
        else:
            assert o["status"] in ("right", "right_name", "ambiguous_expected", "ambiguous"), o
