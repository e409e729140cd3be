"""Exploration and training modes: a short active-learning flight end to end, training from
its recording recovers the known constant wind, the pictures, and the pieces on their own."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.config import load_vehicle
from companion.gp.calibration import Calibration
from companion.gp.disturbance import DisturbanceSamples
from companion.gp.model import GPMap
from companion.modes import train as tr
from companion.modes.explore import (
    ExploreError,
    ExploreOptions,
    LogCollector,
    next_batch_coverage,
    trusts_its_variance,
)
from companion.modes.session import SessionOptions
from companion.state import VehicleState
from companion.telemetry.mcap_reader import RecordedMessage, Recording, read_recording
from companion.telemetry.mcap_recorder import McapRecorder
from companion.telemetry.sink import TeeSink
from tests.paths import EMULATOR_IDEAL, ROOT, VEHICLE, WIND

pytest.importorskip("gpytorch")  # training side

VEH = load_vehicle(VEHICLE)
CONSTANT = WIND / "constant.toml"  # (1.0, 0.0) m/s^2 everywhere, noise std 0.1
FIELD = (-3.0, 3.0, -3.0, 3.0)
SUMMARY_KEYS = (
    "exploration_time_s",
    "samples",
    "iterations",
    "max_unc_2sigma",
    "mean_unc_2sigma",
    "train_time_s",
    "predict_time_s",
    "mse",
    "coverage_2sigma",
    "coverage_2sigma_if_calibrated",
    "lengthscales",
    "outputscale",
    "history",
    "model",
    "record",
)
PICTURES = (
    "wind_truth.png",
    "gp_mean.png",
    "gp_2sigma.png",
    "paths.png",
    "truth_within_2sigma.png",
    "slices.png",
)
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# one worker flies the module's exploration once (make test: -n 3 --dist loadgroup)
pytestmark = pytest.mark.xdist_group("explore_modes")


# -- a short exploration, once for the module ------------------------------------------------


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """``companion explore`` (in process): ideal truth, constant wind, a 6 m x 6 m field,
    4 initial points and one planned batch of 3 (the threshold never met), seeded; its maps
    with the correlated-noise uncertainty."""
    from companion.cli import main

    out = tmp_path_factory.mktemp("explore")
    argv = [
        "explore",
        "--strategy", "active",
        "--emulator", str(EMULATOR_IDEAL),
        "--wind", str(CONSTANT),
        "--bounds", *(str(b) for b in FIELD),
        "--margin", "0.5",
        "--n-initial", "4",
        "--points", "3",
        "--radius", "1.0",
        "--threshold", "1e-6",
        "--max-iterations", "2",
        "--uncertainty", "correlated",
        "--seed", "3",
        "--no-zenoh",
        "--no-progress",
        "--out", str(out),
        "--json", str(out / "explore.json"),
    ]  # fmt: skip
    assert main(argv) == 0
    return out, json.loads((out / "explore.json").read_text())


@pytest.mark.slow
def test_exploration_writes_the_summary(flight: tuple[Path, dict[str, Any]]) -> None:
    out, s = flight
    missing = [k for k in SUMMARY_KEYS if k not in s]
    assert not missing
    assert s["strategy"] == "active" and s["lockstep"] is True
    assert s["iterations"] == 2 and s["converged"] is False
    assert len(s["history"]) == 2 and len(s["waypoints"]) == 2 and len(s["waypoints"][1]) == 3
    assert s["history"][0]["samples"] < s["history"][1]["samples"] == s["samples"]
    assert 5.0 < s["exploration_time_s"] < s["flight_time_s"]
    assert s["training_hover_s"] == 0.0  # lockstep: time stands still while training
    assert s["train_time_s"] > 0.0 and s["predict_time_s"] > 0.0
    assert s["calibration"]["uncertainty"] == "correlated"
    assert not s["calibration"]["variance_scale_applied"]
    assert s["max_outside_field_m"] < 0.3
    wps = np.array([p for batch in s["waypoints"] for p in batch])
    assert np.all(np.abs(wps) <= 2.5 + 1e-9)  # inside the field less the margin
    gp = GPMap.load(out / "gp.npz")
    assert gp.n_inducing == 30
    print(
        f"short exploration: {s['exploration_time_s']:.1f} s flown, {s['samples']} samples, "
        f"{s['wall_time_s']:.1f} s wall"
    )


@pytest.mark.slow
def test_exploration_map_recovers_the_constant_wind(flight: tuple[Path, dict[str, Any]]) -> None:
    out, s = flight
    gp = GPMap.load(out / "gp.npz")
    inner = tr.eval_grid((-2.5, 2.5, -2.5, 2.5), 0.5)
    mean, _ = gp.predict(inner.points)
    np.testing.assert_allclose(mean, np.tile([1.0, 0.0], (len(mean), 1)), atol=0.15)
    assert s["mse"] < 0.01


@pytest.mark.slow
def test_exploration_publishes_each_map_and_plan(flight: tuple[Path, dict[str, Any]]) -> None:
    out, _ = flight
    rec = read_recording(out / "explore.mcap")
    maps = rec.topic("/gp")
    assert len(maps) == 2  # one per retrain
    assert len(maps[0].data["points"]) == 13 * 13
    plans = [m for m in rec.topic("/path") if "explore/" in json.dumps(m.data)]
    assert len(plans) == 2


@pytest.mark.slow
def test_exploration_pictures_are_written(flight: tuple[Path, dict[str, Any]]) -> None:
    out, s = flight
    for name in PICTURES:
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000, name
    assert sorted(Path(f).name for f in s["figures"]) == sorted(PICTURES)


@pytest.mark.slow
def test_train_on_the_recording_recovers_the_constant_wind(
    flight: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    out, _ = flight
    result = tr.run_train(
        tr.TrainOptions(
            vehicle=VEH,
            data=(out / "explore.mcap",),
            model=tmp_path / "gp.npz",
            kernel="se",
            truth_wind=CONSTANT,
            out=tmp_path / "figures",
            seed=1,
            bounds=FIELD,
        )
    )
    assert len(result["segments"]) == 1 and result["samples"] > 50
    assert result["mse"] < 0.01
    assert result["mse_d_vx"] < 0.01 and result["mse_d_vy"] < 0.01
    err = result["sample_error"]  # the samples against the constant field at their positions
    assert set(err) == {"d_vx", "d_vy"}
    for name in err:
        assert abs(err[name]["bias"]) < 0.1 and 0.0 < err[name]["sd"] < 0.5
        assert -1.0 <= err[name]["lag1"] <= 1.0
    gp = GPMap.load(tmp_path / "gp.npz")
    mean, _ = gp.predict(tr.eval_grid((-2.5, 2.5, -2.5, 2.5)).points)
    assert abs(float(mean[:, 0].mean()) - 1.0) < 0.1 and abs(float(mean[:, 1].mean())) < 0.1
    for name in PICTURES:
        assert (tmp_path / "figures" / name).read_bytes()[:8] == PNG_MAGIC


@pytest.mark.slow
def test_train_cli_writes_json(flight: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    out, _ = flight
    res = tmp_path / "train.json"
    proc = subprocess.run(
        [
            sys.executable, "-m", "companion", "train",
            "--data", str(out / "explore.mcap"),
            "--kernel", "matern15",
            "--model", str(tmp_path / "m.npz"),
            "--truth-wind", str(CONSTANT),
            "--json", str(res),
        ],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    r = json.loads(res.read_text())
    assert r["kernel"] == "matern15" and r["samples"] > 50
    for key in ("mse", "mean_unc_2sigma", "max_unc_2sigma", "train_time_s", "predict_time_s"):
        assert r[key] >= 0.0
    assert set(r["coverage_2sigma"]) == {"d_vx", "d_vy", "both"}
    for name, cal in r["coverage_2sigma_if_calibrated"].items():
        lo, hi = cal["interval_95"]
        assert 0.0 <= lo <= cal["median"] <= hi <= 1.0 and 0.0 <= cal["share_in_goal"] <= 1.0
        assert cal["consistent"] == (lo <= r["coverage_2sigma"][name] <= hi)
    assert GPMap.load(tmp_path / "m.npz").kernel == "matern15"


def test_train_refuses_a_missing_log(tmp_path: Path) -> None:
    with pytest.raises(tr.TrainModeError, match="no such flight log"):
        tr.run_train(tr.TrainOptions(VEH, (tmp_path / "nope.mcap",), tmp_path / "gp.npz"))
    with pytest.raises(tr.TrainModeError, match="kernel"):
        tr.TrainOptions(VEH, (tmp_path / "a.mcap",), tmp_path / "gp.npz", kernel="rbf2")


# -- the pieces -------------------------------------------------------------------------------


def _state(t: float, x: float, mode: str = "OFFBOARD") -> VehicleState:
    return VehicleState(
        t=t,
        p_enu=np.array([x, 0.5 * x, 1.0]),
        v_enu=np.array([0.1, 0.2, 0.0]),
        euler=np.array([0.01, -0.02, 0.3]),
        voltage=16.0 - 0.01 * t,
        armed=True,
        mode=mode,
        landed=False,
    )


def test_in_memory_log_equals_the_recording(tmp_path: Path) -> None:
    """The collector's table is the MCAP reader's table of the same telemetry."""
    collector = LogCollector()
    path = tmp_path / "f.mcap"
    with McapRecorder(path) as rec:
        sink = TeeSink(rec, collector)
        for k in range(200):
            t = 0.02 * k
            sink.state(_state(t, 0.01 * k))
            if k % 2 == 0:
                sink.setpoint(t + 0.01, [0.01 * k, -0.02, 0.0, 9.81], 0.35 + 1e-4 * k)
    a = collector.flight_log()
    b = read_recording(path).flight_log()
    assert a.columns == b.columns
    for c in a.columns:
        np.testing.assert_array_equal(a.column(c), b.column(c), err_msg=c)
    np.testing.assert_allclose(collector.positions(1.0, 2.0)[:, 0], 0.01 * np.arange(50, 101))


def _recording(modes: list[tuple[float, str]]) -> Recording:
    msgs = tuple(
        RecordedMessage("/state", "windnav.State", round(t * 1e9), {"t": t, "mode": m})
        for t, m in modes
    )
    return Recording(source="<test>", messages=msgs)


def test_offboard_segments_are_trimmed() -> None:
    modes = [(0.1 * k, "AUTO_LOITER") for k in range(10)]
    modes += [(1.0 + 0.1 * k, "OFFBOARD") for k in range(100)]  # 1.0 .. 10.9 s
    modes += [(11.0 + 0.1 * k, "AUTO_LAND") for k in range(10)]
    modes += [(12.0 + 0.1 * k, "OFFBOARD") for k in range(10)]  # too short once trimmed
    spans = tr.offboard_segments(_recording(modes))
    assert spans == [pytest.approx((1.0 + tr.SEGMENT_START_TRIM_S, 10.9 - tr.SEGMENT_END_TRIM_S))]
    assert tr.offboard_segments(_recording([(0.0, "POSCTL")])) == []


def test_map_metrics_known_answer() -> None:
    truth = np.array([[1.0, 0.0], [2.0, 1.0], [0.0, -1.0], [0.5, 0.5]])
    mean = truth + np.array([[0.1, -0.1], [0.3, 0.1], [-0.1, 0.5], [0.0, 0.0]])
    var = np.full((4, 2), 0.04)  # 2 sigma = 0.4
    m = tr.map_metrics(mean, var, truth)
    assert m["mean_unc_2sigma"] == pytest.approx(0.4)
    assert m["max_unc_2sigma"] == pytest.approx(0.4)
    assert m["mse_d_vx"] == pytest.approx((0.01 + 0.09 + 0.01) / 4)
    assert m["mse_d_vy"] == pytest.approx((0.01 + 0.01 + 0.25) / 4)
    assert m["mse"] == pytest.approx((m["mse_d_vx"] + m["mse_d_vy"]) / 2)
    assert m["coverage_2sigma"] == {"d_vx": 1.0, "d_vy": 0.75, "both": 0.75}
    assert "mse" not in tr.map_metrics(mean, var)


def test_eval_grid_matches_the_truth_raster() -> None:
    grid = tr.eval_grid()
    assert grid.shape == (41, 41) and len(grid.points) == 41 * 41
    # row j * nx + i is (xs[i], ys[j]), as the images are reshaped
    assert tuple(grid.points[3 * 41 + 5]) == (grid.xs[5], grid.ys[3])
    truth = tr.truth_on_grid(CONSTANT, grid)
    np.testing.assert_allclose(truth, np.tile([1.0, 0.0], (len(truth), 1)))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"strategy": "spiral"}, "strategy"),
        ({"margin": 11.0}, "margin"),
        ({"speed": 0.0}, "speed"),
        ({"threshold": -1.0}, "threshold"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"uncertainty": "sometimes"}, "uncertainty"),
        ({"min_batch_coverage": 1.5}, r"min_batch_coverage = 1\.5.*\[0, 1\]"),
    ],
)
def test_explore_options_are_checked(change: dict[str, Any], match: str) -> None:
    session = SessionOptions(vehicle=VEH, zenoh=False)
    with pytest.raises(ExploreError, match=match):
        ExploreOptions(session=session, **change)


class _ConstantMap:
    """A map predicting 0 with latent variance 0.03 everywhere (m/s^2, (m/s^2)^2)."""

    def predict(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((len(xy), 2)), np.full((len(xy), 2), 0.03)


def test_the_next_batch_is_judged_by_the_map_before_it() -> None:
    """Known answer: band 2 sqrt(0.03 + 0.01) = 0.4 m/s^2. Of the 4 new samples (the first 2
    were the map's own), d_vx 0.1 / 0.39 / 0.41 / -0.5 -> 2 of 4 inside; d_vy all 0 -> 4."""
    cal = Calibration(np.array([0.01, 0.01]), np.ones(2), np.ones(2), np.ones(2), 5)
    last = tr.FittedMap(_ConstantMap(), None, None, cal)  # type: ignore[arg-type]
    d = np.array([[9.0, 9.0], [9.0, 9.0], [0.1, 0], [0.39, 0], [0.41, 0], [-0.5, 0]])
    s = DisturbanceSamples(np.arange(6.0), np.zeros((6, 2)), d)
    assert next_batch_coverage(last, 2, s) == pytest.approx([0.5, 1.0])
    assert next_batch_coverage(last, 6, s) is None  # nothing new
    assert next_batch_coverage(tr.FittedMap(_ConstantMap(), None, None), 2, s) is None  # type: ignore[arg-type]


def test_a_map_is_trusted_only_after_it_foresaw_a_batch() -> None:
    first = {"max_unc_2sigma": 0.5}  # the first retrain: no batch to check
    assert not trusts_its_variance(first, 0.9)
    assert trusts_its_variance(first, 0.0)  # the thesis' rule
    entry = {"next_batch_coverage_2sigma": {"d_vx": 0.97, "d_vy": 0.89}}
    assert not trusts_its_variance(entry, 0.9)  # one output missed
    assert trusts_its_variance(entry, 0.89)
