"""``sysid fit``: subprocess smoke on small flight-log CSVs written from a known model, the
outputs' keys, bad-log errors that name the file, and parts that cannot be identified.

The logs are made once per module (no emulator): roll and pitch first order plus delay driven
by a seeded random binary signal, with attitude noise; hover with weights at a few masses with
the voltage draining, the command from the thrust map plus noise. Known truth, so the smoke
also checks that the numbers come back.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_vehicle
from companion.telemetry.flightlog import FlightLog
from sysid.cli import main
from sysid.fit import simulate_foptd
from sysid.identify import FitOptions, identify
from sysid.signals import random_binary_signal
from tests.paths import ROOT, VEHICLE

DT = 0.02
K, TAU, DELAY = {"roll": 0.97, "pitch": 0.93}, {"roll": 0.068, "pitch": 0.071}, 4
A_T, B_T, T_H, U_REF, M_NOM, G = 0.0335, -0.0440, 0.2950, 14.5, 1.5, 9.81
TIMEOUT_S = 120.0


def _base(n: int) -> dict[str, np.ndarray]:
    t = DT * np.arange(n)
    zero = np.zeros(n)
    return {
        "t": t,
        "x": zero,
        "y": zero,
        "z": np.full(n, 1.5),
        "vx": zero,
        "vy": zero,
        "vz": zero,
        "roll": zero,
        "pitch": zero,
        "yaw": zero,
        "roll_cmd": zero,
        "pitch_cmd": zero,
        "yaw_rate_cmd": zero,
        "thrust_cmd": np.full(n, 0.6),
        "voltage": np.full(n, 15.5),
    }


def attitude_csv(
    path: Path, axis: str, seed: int, seconds: float = 40.0, delay: int = DELAY
) -> Path:
    rng = np.random.default_rng(seed)
    n = round(seconds / DT)
    cols = _base(n)
    u = random_binary_signal(rng, 15.0, seconds - 4.0, f_min_hz=0.25).sample(cols["t"] - 2.0)
    y = simulate_foptd(u, K[axis], TAU[axis], delay, DT) + rng.normal(0.0, 1e-3, n)
    cols[f"{axis}_cmd"], cols[axis] = u, y
    FlightLog(cols).to_csv(path)
    return path


def hover_csv(
    path: Path, mass: float, seed: int, seconds: float = 40.0, drain: bool = True
) -> Path:
    rng = np.random.default_rng(seed)
    n = round(seconds / DT)
    cols = _base(n)
    U = np.round(np.linspace(16.2, 14.3, n) - 0.3 * mass, 3)  # drain, and more sag when heavy
    if not drain:
        U = np.full(n, 15.5)
    T_d = G * (M_NOM + mass) / M_NOM
    cols["voltage"] = U
    cols["thrust_cmd"] = A_T * T_d + B_T * (U - U_REF) + T_H + rng.normal(0.0, 5e-4, n)
    cols["vz"] = rng.normal(0.0, 0.003, n)
    out = FlightLog({**cols, "mass_added": np.full(n, mass)})
    out.to_csv(path)
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Path]]:
    d = tmp_path_factory.mktemp("logs")
    return {
        "train": [
            attitude_csv(d / "roll_train.csv", "roll", 1),
            attitude_csv(d / "pitch_train.csv", "pitch", 2),
            *(hover_csv(d / f"hover_{m:+.1f}.csv", m, 10 + i) for i, m in enumerate((0, 0.3, 0.6))),
        ],
        "validate": [
            attitude_csv(d / "roll_val.csv", "roll", 3),
            attitude_csv(d / "pitch_val.csv", "pitch", 4),
            hover_csv(d / "hover_val_+0.45.csv", 0.45, 20),
        ],
    }


def run_cli(args: Sequence[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "sysid", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )


def fit_args(train: Sequence[Path], out: Path, validate: Sequence[Path] = ()) -> list[str]:
    args = ["fit", "--vehicle", str(VEHICLE), "--train", *map(str, train), "--out", str(out)]
    if validate:
        args += ["--validate", *map(str, validate)]
    return args


@pytest.mark.slow
def test_fit_smoke_writes_every_output(logs: dict[str, list[Path]], tmp_path: Path) -> None:
    out = tmp_path / "fit"
    proc = run_cli(fit_args(logs["train"], out, logs["validate"]))
    assert proc.returncode == 0, proc.stderr
    assert "reading training log 1/5" in proc.stderr  # progress on stderr
    doc = json.loads((out / "fit.json").read_text())
    for axis in ("roll", "pitch"):
        a = doc["attitude"][axis]
        for key in ("k", "tau", "delay", "k_ci", "tau_ci", "delay_ci", "fit_train"):
            assert a[key] is not None, (axis, key)
        assert a["fit_validation"] > 95.0
        assert a["k"] == pytest.approx(K[axis], rel=0.01)
        assert a["tau"] == pytest.approx(TAU[axis], rel=0.05)
        assert a["delay"] == pytest.approx(DELAY * DT)
        assert a["k_ci"][0] < a["k"] < a["k_ci"][1]
    th = doc["thrust"]
    for key in ("a_T", "b_T", "T_h", "fit_train", "fit_validation"):
        assert isinstance(th[key], float), key
    assert th["source"] == "hover" and th["form"] == "exact"
    assert th["a_T"] == pytest.approx(A_T, rel=0.01)
    assert th["b_T"] == pytest.approx(B_T, rel=0.02)
    assert th["T_h"] == pytest.approx(T_H, rel=0.01)
    nv = th["no_voltage"]
    assert {"a_T", "T_h", "fit_train", "fit_validation"} <= set(nv) and nv["b_T"] == 0.0
    assert doc["not_identified"] == {}
    vehicle = load_vehicle(out / "vehicle.toml")
    assert vehicle.attitude.k_roll == pytest.approx(doc["attitude"]["roll"]["k"], rel=1e-5)
    assert vehicle.thrust.a_T == pytest.approx(th["a_T"], rel=1e-5)
    assert vehicle.body == load_vehicle(VEHICLE).body
    text = (out / "vehicle.toml").read_text()
    assert "copied from" in text and "identified" in text
    report = (out / "report.md").read_text()
    assert "95.12" in report and "0.954" in report  # the thesis' numbers beside ours
    for png in (
        "attitude_roll_train.png",
        "attitude_roll_validation.png",
        "attitude_pitch_train.png",
        "attitude_pitch_validation.png",
        "thrust_train.png",
        "thrust_validation.png",
        "thrust_map.png",
    ):
        assert (out / png).read_bytes()[:4] == b"\x89PNG", png
        assert f"({png})" in report


@pytest.mark.slow
def test_console_script_is_installed() -> None:
    script = Path(sys.executable).parent / "sysid"
    proc = subprocess.run(
        [str(script), "fit", "--help"], capture_output=True, text=True, timeout=TIMEOUT_S
    )
    assert proc.returncode == 0, proc.stderr
    assert "--thrust-form" in proc.stdout


@pytest.mark.slow
def test_bad_log_is_an_error_naming_file_and_line(
    logs: dict[str, list[Path]], tmp_path: Path
) -> None:
    bad = tmp_path / "bad.csv"
    lines = logs["train"][0].read_text().splitlines()
    fields = lines[5].split(",")
    fields[3] = "abc"  # the z column
    lines[5] = ",".join(fields)
    bad.write_text("\n".join(lines) + "\n")
    proc = run_cli(fit_args([bad], tmp_path / "out"))
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and "line 6" in proc.stderr and "'z'" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "out" / "fit.json").exists()


@pytest.mark.parametrize(
    ("name", "content", "match"),
    [
        ("missing.csv", None, "no such file"),
        ("notes.txt", "hello\n", "unsupported log type"),
        ("empty.csv", "", "empty file"),
        ("header.csv", "t,x,y\n0,0,0\n", "the header is not the flight-log header"),
    ],
)
def test_unusable_logs_are_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, content: str | None, match: str
) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    assert main(["-q", *fit_args([path], tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and match in err


def test_axis_not_excited_is_named_with_the_reason(
    logs: dict[str, list[Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    roll, _, *hover = logs["train"]
    out = tmp_path / "out"
    assert main(["-q", *fit_args([roll, *hover], out)]) == 3
    err = capsys.readouterr().err
    assert "pitch not identified" in err and "pitch_cmd std 0.00 deg < 2" in err
    doc = json.loads((out / "fit.json").read_text())
    assert doc["attitude"]["pitch"] is None and doc["attitude"]["roll"] is not None
    assert "pitch" in doc["not_identified"]
    assert {"attitude.k_pitch", "attitude.tau_pitch"} <= set(doc["copied_from_prior"])
    prior = load_vehicle(VEHICLE)
    ident = load_vehicle(out / "vehicle.toml")
    assert ident.attitude.k_pitch == prior.attitude.k_pitch
    text = (out / "vehicle.toml").read_text()
    assert "k_pitch = 0.95" in text and "pitch not identified" in text


def test_single_mass_cannot_identify_the_thrust_slope(
    logs: dict[str, list[Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    roll, pitch, hover0, *_ = logs["train"]
    out = tmp_path / "out"
    assert main(["-q", *fit_args([roll, pitch, hover0], out)]) == 3
    err = capsys.readouterr().err
    assert "thrust not identified" in err and "single thrust level" in err
    doc = json.loads((out / "fit.json").read_text())
    assert doc["thrust"] is None
    assert load_vehicle(out / "vehicle.toml").thrust == load_vehicle(VEHICLE).thrust


def test_only_and_the_eq_1_12_form(logs: dict[str, list[Path]], tmp_path: Path) -> None:
    hover = logs["train"][2:]
    out = tmp_path / "out"
    code = main(["-q", *fit_args(hover, out), "--only", "thrust", "--thrust-form", "eq_1_12"])
    assert code == 0
    doc = json.loads((out / "fit.json").read_text())
    assert doc["thrust"]["form"] == "eq_1_12"
    # eq. 1-12 underestimates T_d with a payload: the slope comes out too steep
    assert doc["thrust"]["a_T"] > 1.1 * A_T
    assert doc["attitude"] == {"roll": None, "pitch": None} and doc["not_identified"] == {}


def test_same_logs_same_result(logs: dict[str, list[Path]], tmp_path: Path) -> None:
    docs = []
    for i in range(2):
        out = tmp_path / f"out{i}"
        assert main(["-q", *fit_args(logs["train"], out, logs["validate"])]) == 0
        doc = json.loads((out / "fit.json").read_text())
        doc.pop("created")
        docs.append(doc)
    a, b = docs
    assert a["attitude"] == b["attitude"] and a["thrust"] == b["thrust"]


def test_fit_json_has_no_nan(logs: dict[str, list[Path]], tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["-q", *fit_args(logs["train"][:2], out)]) == 3  # thrust not identified
    text = (out / "fit.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    doc = json.loads(text)
    assert doc["attitude"]["roll"]["fit_validation"] is None  # no validation logs
    assert not math.isnan(doc["attitude"]["roll"]["fit_train"])


def test_several_training_logs_are_fitted_jointly(
    logs: dict[str, list[Path]], tmp_path: Path
) -> None:
    roll_a, roll_b = logs["train"][0], logs["validate"][0]
    out = tmp_path / "out"
    assert main(["-q", *fit_args([roll_a, roll_b], out), "--only", "roll"]) == 0
    a = json.loads((out / "fit.json").read_text())["attitude"]["roll"]
    assert [x["path"] for x in a["train_logs"]] == [str(roll_a), str(roll_b)]
    assert a["k"] == pytest.approx(K["roll"], rel=0.005)
    assert a["tau"] == pytest.approx(TAU["roll"], rel=0.03)
    assert a["delay_samples"] == DELAY
    assert a["k_ci"][0] < a["k"] < a["k_ci"][1]
    # the pooled fit lies between the per-log fits
    per_log = [x["fit"] for x in a["train_logs"]]
    assert min(per_log) - 1e-9 <= a["fit_train"] <= max(per_log) + 1e-9


def test_axes_with_different_delays_share_one_in_the_vehicle_file(
    logs: dict[str, list[Path]], tmp_path: Path
) -> None:
    pitch_late = attitude_csv(tmp_path / "pitch_late.csv", "pitch", 5, delay=DELAY + 2)
    out = tmp_path / "out"
    assert (
        main(["-q", *fit_args([logs["train"][0], pitch_late], out), "--only", "roll", "pitch"]) == 0
    )
    doc = json.loads((out / "fit.json").read_text())
    roll, pitch = doc["attitude"]["roll"], doc["attitude"]["pitch"]
    assert roll["delay_samples"] == DELAY and pitch["delay_samples"] == DELAY + 2
    vehicle = load_vehicle(out / "vehicle.toml")
    # the common delay minimises the summed normalised costs: here between the two
    assert roll["delay"] <= vehicle.attitude.delay <= pitch["delay"]
    for axis, a in (("roll", roll), ("pitch", pitch)):
        if a["delay"] == vehicle.attitude.delay:
            assert a["vehicle_k"] == a["k"]
            continue
        assert any(n.startswith(f"{axis}: its own best delay") for n in doc["notes"])
        assert a["vehicle_k"] != a["k"]
        assert getattr(vehicle.attitude, f"k_{axis}") == pytest.approx(a["vehicle_k"], rel=1e-5)


@pytest.mark.parametrize("drains", [True, False])
def test_b_T_from_the_prior_is_an_explicit_field(tmp_path: Path, drains: bool) -> None:
    """Hover logs whose voltage drains identify b_T; a constant voltage holds the prior's, and
    the vehicle file then lists it as copied (the field says so, not the note's wording)."""
    paths = [
        hover_csv(tmp_path / f"hover_{i}.csv", m, 30 + i, drain=drains)
        for i, m in enumerate((0.0, 0.3, 0.6))
    ]
    prior = load_vehicle(VEHICLE)
    ident = identify(FitOptions(vehicle=VEHICLE, train=tuple(paths), parts=("thrust",)), prior)
    assert ident.thrust is not None
    assert ident.thrust.b_T_from_prior is not drains
    assert ("thrust.b_T" in ident.copied) is not drains
    if drains:
        assert ident.vehicle.thrust.b_T == pytest.approx(B_T, rel=0.02)
    else:
        assert ident.vehicle.thrust.b_T == prior.thrust.b_T
