"""Identify what the emulator flies: the issue's check on data with known truth.

"On emulator data with known truth: k within 2 %, tau within 10 %, delay within one sample
(0.02 s grid), a_T, b_T, T_h within 5 %; roll and pitch validation fit >= 95 %."

One campaign per module, flown by the command a user runs (``companion reproduce table-1-3
--quick``, lockstep, seeded): roll and pitch random binary signals, a thrust block
wave and hover with weights (3 masses on a 0.5 Ah copy of the emulator file) for training;
the same with another seed (and 2 other masses) for validation. The truth is read from the
emulator files flown.

Findings pinned here (documented in companion/modes/reproduce_ch1.py and sysid/identify/):

- on the thesis' 0.02 s grid tau comes out 5-8 % short (k 0.3 % low): the companion sends at
  20 Hz, so a command sent at an odd multiple of 50 ms lies between two grid points and the
  zero-order-hold resampling shows it 10 ms late; the fit absorbs the early response as a
  faster lag. On a 0.01 s grid (which holds every send time) tau is within 1 %;
- b_T is identifiable from hover with weights (the battery drains at constant T_d; the truth
  uses the loaded voltage, which is what the log carries), not from a short thrust block wave
  (there the voltage moves by the sag, a function of the thrust itself).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest

from companion.config import load_vehicle
from sysid.identify import FitOptions, identify
from tests.paths import EMULATOR_DEFAULT, ROOT, VEHICLE

# one worker flies the module's campaign once (make test: -n 3 --dist loadgroup)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("sysid_emulator")]

SEED = 11
DT = 0.02
TIMEOUT_S = 280.0


def truth_of(path: Path) -> dict[str, float]:
    doc = tomllib.loads(path.read_text())
    return {**doc["attitude"], **doc["thrust"]}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("reproduce") / "chapter1"  # companion reproduce's layout
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion",
            "reproduce",
            "table-1-3",
            "--no-progress",
            "--quick",
            "--seed",
            str(SEED),
            "--out",
            str(out.parent),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    summary = json.loads((out / "reproduce.json").read_text())
    fit = json.loads((out / "fit" / "fit.json").read_text())
    return {"out": out, "summary": summary, "fit": fit, "stdout": proc.stdout}


@pytest.fixture(scope="module")
def truth(campaign: dict[str, Any]) -> dict[str, float]:
    flown = Path(campaign["summary"]["emulator"])
    hover = Path(campaign["summary"]["hover_emulator"])
    assert flown == EMULATOR_DEFAULT.resolve()
    t = truth_of(flown)
    assert truth_of(hover) == t  # the quick copy changes the battery only
    assert tomllib.loads(hover.read_text())["battery"]["capacity_Ah"] == 0.5
    return t


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_attitude_within_the_issue_tolerances(
    campaign: dict[str, Any], truth: dict[str, float], axis: str
) -> None:
    a = campaign["fit"]["attitude"][axis]
    assert a["k"] == pytest.approx(truth[f"k_{axis}"], rel=0.02)
    assert a["tau"] == pytest.approx(truth[f"tau_{axis}"], rel=0.10)
    assert abs(a["delay"] - truth["delay"]) <= DT + 1e-9
    assert a["fit_validation"] >= 95.0
    assert len(a["validation_logs"]) == 1
    assert a["validation_logs"][0]["path"] != a["train_logs"][0]["path"]


@pytest.mark.parametrize("name", ["a_T", "b_T", "T_h"])
def test_thrust_map_within_5_percent(
    campaign: dict[str, Any], truth: dict[str, float], name: str
) -> None:
    th = campaign["fit"]["thrust"]
    assert th["source"] == "hover" and th["form"] == "exact"
    assert th[name] == pytest.approx(truth[name], rel=0.05)


def test_thrust_map_validates_on_other_masses(campaign: dict[str, Any]) -> None:
    th = campaign["fit"]["thrust"]
    assert th["validation_kind"] == "hover"
    masses = {x["group"] for x in th["validation_logs"]}
    assert masses == {"+0.15 kg", "+0.45 kg"}
    assert th["fit_validation"] >= 95.0
    # without the voltage term the map explains much less (the drain moves T_c)
    assert th["no_voltage"]["fit_validation"] < th["fit_validation"] - 20.0


def test_vehicle_file_and_tables(campaign: dict[str, Any], truth: dict[str, float]) -> None:
    out = campaign["out"]
    vehicle = load_vehicle(out / "fit" / "vehicle.toml")
    assert vehicle.attitude.delay == pytest.approx(truth["delay"], abs=DT)
    assert vehicle.body == load_vehicle(VEHICLE).body
    table = (out / "table-1-3.md").read_text()
    assert "91.16" in table and "emulator truth" in table and "Grid check" in table
    assert "| training |" in table


def test_tau_bias_is_the_20_ms_grid(campaign: dict[str, Any], truth: dict[str, float]) -> None:
    """The same attitude logs on a 0.01 s grid: tau within 1.5 %, k within 0.3 %."""
    logs = campaign["summary"]
    att = [p for p in logs["train_logs"] if "/roll/" in p or "/pitch/" in p]
    fine = identify(
        FitOptions(vehicle=VEHICLE, train=tuple(map(Path, att)), dt=0.01, parts=("roll", "pitch")),
        load_vehicle(VEHICLE),
    )
    for axis in ("roll", "pitch"):
        coarse = campaign["fit"]["attitude"][axis]
        f = fine.attitude[axis].fit
        assert f.tau == pytest.approx(truth[f"tau_{axis}"], rel=0.015)
        assert f.k == pytest.approx(truth[f"k_{axis}"], rel=0.003)
        assert coarse["tau"] < f.tau  # the 20 ms grid makes the lag look faster
        assert f.delay == pytest.approx(truth["delay"], abs=0.01)


def test_block_wave_cannot_identify_b_T(campaign: dict[str, Any], truth: dict[str, float]) -> None:
    th = campaign["fit"]["thrust"]
    free = th["motion_free_b_T"]
    assert free is not None
    # the free fit is far from the truth (the sag is a function of the thrust) ...
    assert abs(free["b_T"] - truth["b_T"]) > 0.3 * abs(truth["b_T"])
    # ... while with b_T held at the hover value the block wave agrees on a_T and T_h
    held = th["from_motion"]
    assert held["b_T"] == pytest.approx(th["b_T"])
    assert held["a_T"] == pytest.approx(truth["a_T"], rel=0.05)
    assert held["T_h"] == pytest.approx(truth["T_h"], rel=0.05)
