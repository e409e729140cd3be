"""Integration: the companion flies the bundled emulator in lockstep (takeoff, path, land)."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import pytest

from companion.config import load_vehicle
from companion.errors import UsageError
from companion.model.quadrotor import NominalModel
from companion.modes.fly import FlyOptions, make_path, run_fly
from companion.modes.laps import MpccLap, mpcc_lap
from companion.modes.session import SessionOptions
from companion.telemetry.mcap_reader import read_flight_log, read_recording
from tests.paths import VEHICLE


def fly(tmp: Path, name: str, seed: int = 1, path: str = "square") -> dict[str, object]:
    session = SessionOptions(
        vehicle=load_vehicle(VEHICLE), seed=seed, record=tmp / f"{name}.mcap", zenoh=False
    )
    return run_fly(FlyOptions(session=session, path=path, progress=False))


@pytest.fixture(scope="module")
def square_flights(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    tmp = tmp_path_factory.mktemp("fly")
    first = fly(tmp, "a")
    fly(tmp, "b")
    return tmp, first


def test_square_is_flown_and_landed(square_flights: tuple[Path, dict[str, object]]) -> None:
    tmp, result = square_flights
    print(
        f"lockstep speed: {result['loop_speedup']:.1f}x real time "
        f"({result['sim_time_s']:.1f} s simulated in {result['wall_time_s']:.2f} s)"
    )
    assert float(result["contour_rmse_m"]) < 0.25  # type: ignore[arg-type]
    assert result["controller_fallbacks"] == 0
    assert result["setpoints_refused"] == 0
    log = read_flight_log(tmp / "a.mcap")
    x, y, z = log.column("x"), log.column("y"), log.column("z")
    assert x.min() < -1.8 and x.max() > 1.8 and y.min() < -1.8 and y.max() > 1.8
    assert z.max() > 0.8
    assert z[-1] < 0.05  # landed


def test_same_seed_same_flight_log(square_flights: tuple[Path, dict[str, object]]) -> None:
    tmp, _ = square_flights
    a, b = read_recording(tmp / "a.mcap"), read_recording(tmp / "b.mcap")
    for topic in ("/state", "/setpoint", "/events"):
        da = [(m.log_time_ns, m.data) for m in a.topic(topic)]
        db = [(m.log_time_ns, m.data) for m in b.topic(topic)]
        assert len(da) > (500 if topic != "/events" else 5)
        assert da == db, topic


def test_lqr_is_flyable_by_name(tmp_path: Path) -> None:
    """``--controller lqr``: the registry's LQR flies the same square by time and lands."""
    session = SessionOptions(
        vehicle=load_vehicle(VEHICLE), seed=1, record=tmp_path / "lqr.mcap", zenoh=False
    )
    result = run_fly(FlyOptions(session=session, controller="lqr", progress=False))
    print(f"lqr square: contour RMSE {result['contour_rmse_m']:.3f} m")
    assert result["controller"] == "lqr" and result["speed_m_s"] == 1.0
    assert float(result["contour_rmse_m"]) < 0.25  # type: ignore[arg-type]
    assert result["controller_fallbacks"] == 0
    log = read_flight_log(tmp_path / "lqr.mcap")
    x, y, z = log.column("x"), log.column("y"), log.column("z")
    assert x.min() < -1.8 and x.max() > 1.8 and y.min() < -1.8 and y.max() > 1.8
    assert z[-1] < 0.05  # landed


def test_unknown_controller_names_the_registry(tmp_path: Path) -> None:
    session = SessionOptions(vehicle=load_vehicle(VEHICLE), record=tmp_path / "x.mcap")
    with pytest.raises(UsageError, match=r"allowed \['pid', 'lqr', 'mpcc'\]"):
        run_fly(FlyOptions(session=session, controller="lqg", progress=False))


@pytest.mark.slow
def test_mpcc_build_says_compiling_when_it_compiles(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A fresh cache: the MPCC is compiled before the flight, and the log says so (not
    "running uncompiled", which is only true with --no-compile)."""
    monkeypatch.setenv("WINDNAV_CACHE", str(tmp_path / "cache"))
    caplog.set_level(logging.WARNING, logger="companion.mpcc.solver")
    session = SessionOptions(vehicle=load_vehicle(VEHICLE), record=tmp_path / "m.mcap")
    options = FlyOptions(session=session, controller="mpcc", path="lemniscate")
    model = NominalModel.from_vehicle(session.vehicle)
    lap = mpcc_lap(options, make_path("lemniscate", 1.0), model)
    assert isinstance(lap, MpccLap) and lap.controller.solver.compiled
    assert "compiling it now" in caplog.text and "uncompiled" not in caplog.text
    caplog.clear()
    uncompiled = dataclasses.replace(options, compile=False)
    monkeypatch.setenv("WINDNAV_CACHE", str(tmp_path / "empty"))
    lap = mpcc_lap(uncompiled, make_path("lemniscate", 1.0), model)
    assert "running uncompiled" in caplog.text and "compiling it now" not in caplog.text
