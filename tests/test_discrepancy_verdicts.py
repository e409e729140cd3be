"""sysid.discrepancy: each verdict from a bank case that produces it, and its meaning.

``none`` (clean flights: every channel passes its residual checks), ``discrepancy`` (a slowed,
second-order attitude loop: named with its natural frequency and a validation gain),
``ambiguous`` (a payload: mass or thrust scale, and the flight that separates them),
``unexplained`` (an attitude offset when no attitude cause is considered: the channels, the
signature left and the extension to try), ``untested`` (too little validation data: why, and
the exit code). No verdict says "none" while a channel fails its checks. A short hover with a
gross thrust error is a finding (the data requirement scales with the effect).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_vehicle
from sysid.discrepancy import CAUSE_NAMES, LogInput, diagnose
from sysid.discrepancy.bank import Case, make_case, score
from sysid.discrepancy.catalog import CATALOG
from sysid.discrepancy.cli import main as cli_main
from sysid.discrepancy.data import PrepOptions
from sysid.discrepancy.diagnose import DiagnoseOptions, Diagnosis
from sysid.discrepancy.reporting import summary_line
from sysid.discrepancy.synth import FlightSpec, fly, truth_from_vehicle

ROOT = Path(__file__).resolve().parents[1]
VEHICLE_PATH = ROOT / "config" / "vehicle" / "hovergames_sim.toml"
VEHICLE = load_vehicle(VEHICLE_PATH)
GRID = PrepOptions(timing="grid")
SHORT = 30.0


@functools.cache
def _case(effect: str, seed: int, k: float = 1.5) -> Case:
    return make_case(effect, seed, k=k, vehicle=VEHICLE, duration=SHORT)


def _run(case: Case, causes: tuple[str, ...] | None = None) -> Diagnosis:
    opts = DiagnoseOptions(prep=GRID, causes=causes)
    d = diagnose(VEHICLE, case.train, case.validate, holdout=case.holdout, options=opts)
    assert summary_line(d).lower().startswith(d.verdict), summary_line(d)
    if d.verdict == "none":
        assert all(k.passed for k in d.checks.values()), d.checks
    return d


def test_a_slowed_second_order_attitude_loop_is_named_with_its_gain() -> None:
    case = _case("attitude_response", 16)
    d = _run(case)
    assert d.verdict == "discrepancy" and d.findings[0].effect == "attitude_response"
    top = d.findings[0]
    for ax in ("roll", "pitch"):
        want = case.expected[f"omega_n_{ax}"]
        assert top.parameters[f"omega_n_{ax}"] == pytest.approx(want, rel=0.2)
    assert top.fit_after > top.fit_before
    assert score(case, d, 0.0).status == "right"


def test_mass_and_thrust_scale_are_ambiguous_and_the_separating_flight_is_named() -> None:
    d = _run(_case("mass", 6))
    assert d.verdict == "ambiguous"
    names = {d.findings[0].effect, *d.findings[0].rivals}
    assert names == {"mass", "thrust_scale"}
    assert "known added mass" in summary_line(d)


def test_unexplained_names_the_channels_what_is_left_and_what_to_try() -> None:
    acc_only = tuple(c for c in CAUSE_NAMES if CATALOG[c].group == "acc")
    d = _run(_case("attitude_bias", 11), causes=acc_only)
    assert d.verdict == "unexplained" and not d.findings
    failing = {c for c, k in d.checks.items() if not k.passed}
    assert failing == {"roll", "pitch"}
    for c in failing:
        assert any(s.startswith("bias") for s in d.checks[c].signature), d.checks[c]
    line = summary_line(d)
    assert "roll" in line and "pitch" in line and "attitude offset" in line


def test_untested_says_why_and_exits_1(tmp_path: Path) -> None:
    case = _case("clean", 101, 1.0)
    val = [LogInput(i.name, i.log.between(0.0, 1.5)) for i in case.validate]
    d = diagnose(VEHICLE, case.train, val, options=DiagnoseOptions(prep=GRID))
    assert d.verdict == "untested" and "validation" in summary_line(d)
    paths = []
    for name, inp in (("t.csv", case.train[0]), ("v.csv", val[0])):
        inp.log.to_csv(tmp_path / name)
        paths.append(str(tmp_path / name))
    rc = cli_main(["-q", "diagnose", "--vehicle", str(VEHICLE_PATH), "--train", paths[0],
                   "--validate", paths[1], "--out", str(tmp_path / "o"), "--no-plots"])  # fmt: skip
    assert rc == 1
    assert (tmp_path / "o" / "report.md").read_text().startswith("**Untested:")


def test_a_short_hover_with_a_gross_thrust_error_is_a_finding() -> None:
    # 5 s hovers, the motors 1.5 times weaker per command than the vehicle file says: the
    # hover command is far off (no fixed minimum flight time refuses it)
    truth = truth_from_vehicle(VEHICLE)
    truth = dataclasses.replace(
        truth, thrust=dataclasses.replace(truth.thrust, a_T=1.5 * truth.thrust.a_T)
    )
    spec = FlightSpec(duration=5.0, box=0.0, z_range=(1.2, 1.2), low_z=(1.2, 1.2),
                      attitude_step=0.0, thrust_step=0.0)  # fmt: skip
    logs = [
        LogInput(f"hover{i}", fly(truth, VEHICLE, np.random.default_rng(i), spec)[0])
        for i in range(2)
    ]
    d = diagnose(VEHICLE, logs[:1], logs[1:], options=DiagnoseOptions(prep=GRID))
    assert d.verdict in ("discrepancy", "ambiguous"), summary_line(d)
    assert d.findings[0].effect in ("thrust_offset", "thrust_scale", "mass"), d.findings
    assert d.findings[0].fit_after > d.findings[0].fit_before + 10.0
