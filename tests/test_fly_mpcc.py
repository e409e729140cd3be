"""The GP-MPCC flies a lap of the lemniscate around the obstacle in lockstep; a lap that never
reaches the end is reported unfinished."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from companion.config import load_vehicle
from companion.flight import mission
from companion.modes.fly import FlyOptions, run_fly
from companion.modes.laps import MpccLap, lap_time_limit_s
from companion.modes.session import SessionOptions
from companion.telemetry.mcap_reader import read_recording
from tests.paths import CONFIG, VEHICLE

pytestmark = pytest.mark.slow


def test_mpcc_lap_around_the_obstacle_without_collision(tmp_path: Path) -> None:
    session = SessionOptions(vehicle=load_vehicle(VEHICLE), record=tmp_path / "m.mcap", zenoh=False)
    result = run_fly(
        FlyOptions(session=session, controller="mpcc", path="lemniscate", progress=False)
    )
    keys = ("contour_rmse_m", "prediction_rmse_m", "min_clearance_m", "command_step_p90_near_deg")
    print({k: result[k] for k in keys})
    assert result["collisions"] == 0
    assert result["solver_failures"] == 0
    assert result["lap_completed"]
    assert result["progress_m"] >= result["path_length_m"] - 0.05
    assert result["lap_time_s"] < 2.0 * result["path_length_m"] / 1.0  # flew the lap, >= 1 m/s
    assert result["contour_rmse_m"] < 0.4
    # no chatter near the obstacle: without the input-change cost the 90th percentile of the
    # step-to-step roll or pitch change within 1.5 m of the disc was 71 deg on this lap
    assert result["command_step_p90_near_deg"] < 25.0
    recording = read_recording(tmp_path / "m.mcap")
    assert len(recording.topic("/plan")) > 100  # the plans are in the flight log
    assert {"/path", "/state", "/setpoint"} <= set(recording.topics)


def test_mpcc_lap_on_the_px4_sih_emulator_file(tmp_path: Path) -> None:
    """The lap on ``config/emulator/px4_sih.toml`` (PX4 SIH as measured: cascaded attitude
    loop, rate limit, motor lag, EKF-like estimate errors) with the vehicle identified on PX4
    SIH: 10 seeds on 2026-12-24 gave 0 entries, laps of 14.5-18.7 s (README)."""
    session = SessionOptions(
        vehicle=load_vehicle(CONFIG / "vehicle" / "px4_sih_identified.toml"),
        emulator=CONFIG / "emulator" / "px4_sih.toml",
        record=tmp_path / "m.mcap",
        zenoh=False,
    )
    result = run_fly(
        FlyOptions(
            session=session, controller="mpcc", path="lemniscate", altitude=2.5, progress=False
        )
    )
    print({k: result[k] for k in ("lap_time_s", "min_clearance_m", "prediction_rmse_m")})
    assert result["collisions"] == 0 and result["min_clearance_m"] > 0.0
    assert result["solver_failures"] == 0
    assert result["lap_completed"] and result["lap_time_s"] < 30.0
    # the estimate errors show: the 1 s predictions miss by more than on the default file
    # (0.16 m there, 0.17-0.38 m here over 10 seeds)
    assert result["prediction_rmse_m"] > 0.165


def test_a_stalled_lap_is_reported_unfinished() -> None:
    """A controller that never reaches the end: the lap runs to its time limit and says so."""
    state = SimpleNamespace(t=0.0, v_enu=np.zeros(3))
    ctrl = SimpleNamespace(
        reset=lambda s: None, path=SimpleNamespace(length=2.0), plan=None, progress=1.2
    )
    steps: list[Any] = []

    def step(controller: Any) -> SimpleNamespace:
        steps.append(controller)
        return state

    loop = SimpleNamespace(require_state=lambda: state, step=step, last_command=np.zeros(4))
    lap = MpccLap(ctrl, None)  # type: ignore[arg-type]
    bar = SimpleNamespace(update=lambda n: None)
    lap.fly(loop, None, None, bar)  # type: ignore[arg-type]
    assert not lap.completed
    assert len(steps) == round(lap_time_limit_s(2.0) * mission.STEPS_PER_S)
    ctrl.progress = 2.0
    lap.fly(loop, None, None, bar)  # type: ignore[arg-type]
    assert lap.completed
