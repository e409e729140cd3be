"""``companion campaign``: seeds, aggregates, options, and results independent of the workers."""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.cli import main
from companion.config import ConfigError, load
from companion.embedded import wind_file
from companion.flight import mission
from companion.gp.model import GPMap
from companion.modes.campaign import (
    PER_LAP_KEYS,
    CampaignError,
    CampaignOptions,
    LapFiles,
    lap_seeds,
    lap_session,
    summarise,
)
from companion.modes.laps import config_for_map
from companion.modes.session import Session
from companion.mpcc.config import MpccConfig
from companion.mpcc.ocp import gp_params
from tests.gp_maps import small_map
from tests.paths import VEHICLE
from tests.procs import sigint_default
from windnav_config import config_path

WIND = wind_file("fan_x")


def test_lap_seeds_depend_on_the_seed_only() -> None:
    a = lap_seeds(7, 50)
    assert a == lap_seeds(7, 50)
    assert a[:10] == lap_seeds(7, 10)  # a longer campaign extends a shorter one
    assert len(set(a)) == 50
    assert a != lap_seeds(8, 50)
    with pytest.raises(CampaignError, match="--seed"):
        lap_seeds(-1, 3)


def _map(kernel: str) -> GPMap:
    return small_map(kernel, np.linspace(-3.0, 3.0, 8).reshape(4, 2), 0.1)


def test_the_solver_is_built_for_the_maps_kernel() -> None:
    """A Matern map (``companion train --kernel matern15``) is flown by a solver built for it;
    a solver built for the settings' SE kernel refuses it."""
    base = MpccConfig()
    assert base.kernel == "rbf"
    cfg = config_for_map(base, _map("matern15"))
    assert cfg.kernel == "matern15" and cfg.horizon == base.horizon and cfg.delta == base.delta
    gp_params(_map("matern15"), cfg.n_inducing, cfg.kernel)
    with pytest.raises(ValueError, match="built for 'rbf'"):
        gp_params(_map("matern15"), base.n_inducing, base.kernel)
    assert config_for_map(base, None) is base
    assert config_for_map(base, _map("rbf")) is base


def _lap(
    entries: int,
    near: int,
    clear: float,
    contour: float,
    away: float,
    lap_time: float = 15.0,
    completed: bool = True,
    scale: float | None = None,
) -> dict[str, Any]:
    return {
        "quantile_scale": None if scale is None else {"final": 1.0, "max": scale},
        "lap_completed": completed,
        "entry_steps": entries,
        "steps_near": near,
        "min_clearance_m": clear,
        "contour_rmse_m": contour,
        "contour_rmse_away_m": away,
        "prediction_rmse_m": 2 * contour,
        "command_step_p90_near_deg": 10 * contour,
        "lap_time_s": lap_time,
    }


def test_summarise_counts_entries_and_rates() -> None:
    laps = [
        _lap(0, 100, 0.02, 0.2, 0.1, scale=1.0),
        _lap(3, 100, -0.01, 0.3, 0.2, scale=1.3),
        _lap(0, 200, 0.05, 0.4, math.nan, lap_time=167.8, completed=False, scale=1.1),
    ]
    out = summarise(laps, wall_s=30.0, workers=2)
    assert out["quantile_scale_max"] == pytest.approx(1.3)
    off = [_lap(0, 100, 0.02, 0.2, 0.1)]  # calibration off: no scale
    assert summarise(off, wall_s=30.0, workers=1)["quantile_scale_max"] is None
    assert out["laps_completed"] == 2
    assert out["lap_time_s"]["median"] == pytest.approx(15.0)  # the unfinished lap left out
    assert out["laps"] == 3 and out["laps_with_entry"] == 1
    assert out["entry_steps"] == 3 and out["steps_near"] == 400
    assert out["per_step_violation_rate"] == pytest.approx(3 / 400)
    assert out["min_clearance_m"] == pytest.approx(-0.01)
    assert out["contour_rmse_m"]["median"] == pytest.approx(0.3)
    assert out["contour_rmse_away_m"]["median"] == pytest.approx(0.15)  # NaN left out
    assert out["prediction_rmse_m"]["median"] == pytest.approx(0.6)
    assert out["command_step_p90_near_deg"]["median"] == pytest.approx(3.0)
    assert out["laps_per_min"] == pytest.approx(6.0) and out["workers"] == 2


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("laps", 0, "--laps"),
        ("workers", 0, "--workers"),
        ("delta", 0.5, "--delta"),
        ("constraints", "box", "--constraints"),
        ("gp", Path("/nonexistent/gp.npz"), "--gp"),
        ("mpcc", Path("/nonexistent/mpcc.toml"), "--mpcc"),
    ],
)
def test_options_out_of_range_name_the_flag(field: str, value: Any, match: str) -> None:
    kw: dict[str, Any] = {"laps": 2, "wind": WIND, "vehicle": VEHICLE, field: value}
    with pytest.raises(CampaignError, match=match):
        CampaignOptions(**kw)


def test_mpcc_settings_are_checked_up_front_and_travel_as_bytes(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("disturbance_tau_s = -1.0\n")
    with pytest.raises(ConfigError, match=r"bad\.toml.*disturbance_tau_s"):
        CampaignOptions(laps=2, wind=WIND, vehicle=VEHICLE, mpcc=bad)
    good = config_path("mpcc", "offset_free.toml")
    files = LapFiles.of(CampaignOptions(laps=2, wind=WIND, vehicle=VEHICLE, mpcc=good))
    assert files.mpcc == good.read_bytes() and files.gp is None
    assert load(MpccConfig, good).disturbance_tau_s > 0


def test_cli_refuses_bad_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["campaign", "--laps", "0", "--wind", str(WIND), "--json", str(tmp_path / "o.json")]
    assert main(argv) == 2
    assert "--laps 0: allowed 1..100000" in capsys.readouterr().err


@pytest.mark.slow
def test_results_depend_on_the_seed_not_on_the_workers(tmp_path: Path) -> None:
    per_lap = {}
    for workers in (2, 1):
        out = tmp_path / f"w{workers}.json"
        argv = ["campaign", "--laps", "3", "--wind", str(WIND), "--workers", str(workers)]
        assert main([*argv, "--seed", "5", "--no-progress", "--json", str(out)]) == 0
        res = json.loads(out.read_text())
        assert res["laps"] == 3 and res["workers"] == workers
        assert res["laps_with_entry"] == 0
        per_lap[workers] = [{k: lap[k] for k in PER_LAP_KEYS} for lap in res["per_lap"]]
    assert per_lap[1] == per_lap[2]
    assert len({lap["seed"] for lap in per_lap[1]}) == 3


@pytest.mark.slow
def test_a_stalled_lap_keeps_its_emulator_in_lockstep() -> None:
    """A lap process stalled for 1.5 s of wall time (a loaded machine): its emulator waits
    instead of pacing in real time (the default 1 s timeout would let 0.5 s of flight pass)."""
    with Session(lap_session(VEHICLE, wind_file("none"), seed=3)) as session:
        loop = session.loop
        t0 = mission.wait_ready(loop).t
        time.sleep(1.5)
        assert loop.step().t - t0 < 0.1  # one control period on (states come at 50 Hz)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_ctrl_c_keeps_the_laps_already_flown(tmp_path: Path) -> None:
    """SIGINT after the first finished lap: exit 0 and the JSON of the finished laps, each
    the lap its seed gives (one worker flies them in order)."""
    out, err = tmp_path / "c.json", tmp_path / "stderr.txt"
    argv = ["campaign", "--laps", "8", "--wind", str(WIND), "--workers", "1", "--seed", "5"]
    with err.open("w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "companion", *argv, "--json", str(out)],
            stdout=subprocess.DEVNULL,
            stderr=stderr,
            preexec_fn=sigint_default,  # the runner may ignore SIGINT; a terminal's Ctrl-C does not
        )
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline and proc.poll() is None:
            if re.search(r"\| [1-7]/8 ", err.read_text()):  # the progress bar: a lap is done
                break
            time.sleep(0.2)
        assert re.search(r"\| [1-7]/8 ", err.read_text()), err.read_text()[-2000:]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60.0) == 0, err.read_text()[-2000:]
    res = json.loads(out.read_text())
    assert res["interrupted"] and res["laps_planned"] == 8 and 1 <= res["laps"] < 8
    seeds = [lap["seed"] for lap in res["per_lap"]]
    assert seeds == lap_seeds(5, 8)[: res["laps"]]
