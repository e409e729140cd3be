"""The discrepancy analysis on the real Crazyflie logs (CrazyPAD, NanoBench), read in place.

    python -m sysid.discrepancy.real [--data ../shared/data/real] --out DIR

There is no Crazyflie vehicle file in config/: each dataset's nominal vehicle is identified
here first, with :mod:`sysid.fit`, from *training* flights only, and written to
``DIR/vehicles/`` (mass: the nominal airframe, 27 g for NanoBench's Crazyflie 2.1, 30 g for
CrazyPAD's with its positioning deck; linear drag 0: not known, left for the analysis to find;
attitude: first order plus delay fitted on NanoBench, copied for CrazyPAD, whose logs cannot
test it). Then each scenario is diagnosed against it:

- ``crazypad_normal``: the other normal flight's controller_data (thrust command and body-z
  specific force, no voltage, no velocity) for training, normal motor_data flights (thrust
  command, voltage, estimated velocity: other flights of the same vehicle) for validation and
  hold-out;
- ``crazypad_W1``, ``crazypad_W3``, ``crazypad_W3_string``: the controller_data flight with the
  weight taped on (or hung on a thread) for training, the motor_data flight of the same
  condition for validation (the weights' masses are in the CrazyPAD paper, not in the data),
  diagnosed against the simulation the normal flights calibrated (``crazypad_normal``'s
  extended emulator and updated vehicle files), so that what is left is the weight;
- ``nanobench``: figure-8, linear ramp and star flights for training, a slower figure-8 and a
  Lissajous flight for validation, the slow circle held out.

Prints one line per scenario and writes each scenario's report into ``DIR/<scenario>/``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from companion.config import AttitudeParams, BodyParams, ThrustParams, VehicleParams, load_vehicle
from sim_autopilot.config import EmulatorConfig, load_emulator
from sysid.discrepancy.data import LogInput, PrepOptions
from sysid.discrepancy.diagnose import DiagnoseOptions, Diagnosis, diagnose
from sysid.discrepancy.extend import write_extended
from sysid.discrepancy.reporting import finding_line, summary_line, write_report
from sysid.fit import fit_axis, fit_thrust_map, thrust_data
from sysid.logs import FlightLog, airborne_segments, read_log
from windnav_config import config_path

REPO = Path(__file__).resolve().parents[2]
MAPS = Path(config_path("maps"))
U_REF_1S = 3.7  # [V] nominal 1S LiPo
SATURATED = 0.999
PREP = PrepOptions(thrust_min=0.05, z_min=0.03, margin_s=0.5, min_segment_s=2.0)


def _load(path: Path, map_name: str, window: tuple[float, float] | None = None) -> LogInput:
    loaded = read_log(path, MAPS / f"{map_name}.toml", 0.02)
    name = path.stem if window is None else f"{path.stem}@{window[0]:g}:{window[1]:g}"
    return LogInput(name, loaded.log, loaded.report.defaulted, window, loaded.stamps)


def _thrust(logs: Sequence[FlightLog]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    parts = []
    for log in logs:
        for leg in airborne_segments(log, thrust_min=0.15, z_min=0.2, margin_s=1.0):
            parts.append(thrust_data(log.between(*leg)))
    tc, td, u = (np.concatenate(x) for x in zip(*parts, strict=True))
    keep = tc < SATURATED
    return tc[keep], td[keep], u[keep]


def nanobench_vehicle(data: Path) -> VehicleParams:
    """Attitude from the fast figure-8, thrust map (with voltage) from the vertical ramps."""
    nb = data / "nanobench_crazyflie"
    fast = _load(nb / "B3_figure8_fast_rep2.csv", "nanobench").log
    seg = max(
        airborne_segments(fast, thrust_min=0.1, z_min=0.3, margin_s=2.0), key=lambda s: s[1] - s[0]
    )
    fits = {ax: fit_axis(fast.between(*seg), ax) for ax in ("roll", "pitch")}
    ramp = _load(nb / "B6_linear_ramp_rep2.csv", "nanobench").log  # the thrust flight
    tc, td, u = _thrust([ramp])
    tm = fit_thrust_map(tc, td, u, U_ref=U_REF_1S)
    delay = float(np.mean([f.delay for f in fits.values()]))
    return VehicleParams(
        AttitudeParams(
            fits["roll"].k,
            fits["pitch"].k,
            fits["roll"].tau,
            fits["pitch"].tau,
            round(delay / 0.02) * 0.02,
        ),
        ThrustParams(tm.a_T, tm.b_T, tm.T_h, U_REF_1S),
        BodyParams(0.027, 0.0, 0.065),
    )


def crazypad_vehicle(data: Path, attitude: AttitudeParams) -> VehicleParams:
    """Thrust map from a normal flight's controller_data (cmd_thrust against the body-z specific
    force: a direct thrust measurement), without a voltage term (none is logged there, and the
    firmware compensates the battery after this command); attitude copied."""
    cp = data / "crazypad_crazyflie"
    log = _load(cp / f"{CRAZYPAD_VEHICLE_FLIGHT}.csv", "crazypad_controller").log
    tc, td, _ = _thrust([log])
    tm = fit_thrust_map(tc, td, None, U_ref=U_REF_1S)
    return VehicleParams(
        attitude, ThrustParams(tm.a_T, 0.0, tm.T_h, U_REF_1S), BodyParams(0.030, 0.0, 0.065)
    )


NANOBENCH_TRAIN = ("B3_figure8_fast_rep2", "B6_linear_ramp_rep2", "B8_star_fast_rep1")
NANOBENCH_VALIDATE = ("B3_figure8_medium_rep2", "B10_lissajous_fast_rep1")
NANOBENCH_HOLDOUT = ("B2_circle_slow_rep2",)
CRAZYPAD_VEHICLE_FLIGHT = "controller_data__normal_flight__E8_log00"
CRAZYPAD_WEIGHTS = ("crazypad_W1", "crazypad_W3", "crazypad_W3_string")
CRAZYPAD = {
    "crazypad_normal": (
        ["controller_data__normal_flight__E8_log02"],
        ["motor_data__normal_flight__E8_log00"],
        ["motor_data__normal_flight__E8_log05"],
    ),
    "crazypad_W1": (
        ["controller_data__add_weight_W1_near_M3_M4__E8_log00"],
        ["motor_data__add_weight_W1_near_M3_M4__E8_log00"],
        [],
    ),
    "crazypad_W3": (
        ["controller_data__add_weight_W3_near_M3__E9_log01"],
        ["motor_data__add_weight_W3_near_M3__E9_log00"],
        [],
    ),
    "crazypad_W3_string": (
        ["controller_data__weight_on_string_W3_near_M3__E9_log03"],
        ["motor_data__weight_on_string_W3_near_M3__E9_log00"],
        [],
    ),
}


def _vehicle_toml(v: VehicleParams, note: str) -> str:
    a, t, b = v.attitude, v.thrust, v.body
    return (
        f"# {note}\n\n[attitude]\nk_roll = {a.k_roll:.6g}\nk_pitch = {a.k_pitch:.6g}\n"
        f"tau_roll = {a.tau_roll:.6g}\ntau_pitch = {a.tau_pitch:.6g}\ndelay = {a.delay:.6g}\n\n"
        f"[thrust]\na_T = {t.a_T:.6g}\nb_T = {t.b_T:.6g}\nT_h = {t.T_h:.6g}\n"
        f"U_ref = {t.U_ref:.6g}\n"
        f"\n[body]\nmass = {b.mass:.6g}\ndrag_kD = {b.drag_kD:.6g}\nradius = {b.radius:.6g}\n"
    )


def run(data: Path, out: Path, plots: bool = True) -> list[tuple[str, Diagnosis]]:
    """Identify the nominal vehicles, diagnose every scenario, write the reports."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "vehicles").mkdir(exist_ok=True)
    nb_v = nanobench_vehicle(data)
    cp_v = crazypad_vehicle(data, nb_v.attitude)
    files = {
        "nanobench": (
            nb_v,
            "NanoBench Crazyflie 2.1: attitude from B3_figure8_fast_rep2, thrust "
            "map from the training flights (sysid.fit); mass nominal, drag unknown (0)",
        ),
        "crazypad": (
            cp_v,
            "CrazyPAD Crazyflie 2.1: thrust map (no voltage term) from "
            f"{CRAZYPAD_VEHICLE_FLIGHT} (sysid.fit); attitude copied from NanoBench "
            "(not testable on CrazyPAD)",
        ),
    }
    for name, (v, note) in files.items():
        (out / "vehicles" / f"{name}.toml").write_text(_vehicle_toml(v, note))
    results: list[tuple[str, Diagnosis]] = []
    nb = data / "nanobench_crazyflie"
    cp = data / "crazypad_crazyflie"
    scenarios: list[
        tuple[str, VehicleParams, str, list[LogInput], list[LogInput], list[LogInput]]
    ] = []
    for name, (tr, va, ho) in CRAZYPAD.items():

        def load(n: str) -> LogInput:
            m = "crazypad_motor" if n.startswith("motor_data") else "crazypad_controller"
            return _load(cp / f"{n}.csv", m)

        scenarios.append(
            (
                name,
                cp_v,
                "crazypad",
                [load(n) for n in tr],
                [load(n) for n in va],
                [load(n) for n in ho],
            )
        )
    scenarios.append(
        (
            "nanobench",
            nb_v,
            "nanobench",
            [_load(nb / f"{n}.csv", "nanobench") for n in NANOBENCH_TRAIN],
            [_load(nb / f"{n}.csv", "nanobench") for n in NANOBENCH_VALIDATE],
            [_load(nb / f"{n}.csv", "nanobench") for n in NANOBENCH_HOLDOUT],
        )
    )
    opts = DiagnoseOptions(prep=PREP)
    calibrated: tuple[VehicleParams, EmulatorConfig, str, str] | None = None
    for name, v, vname, tr_l, va_l, ho_l in scenarios:
        vpath = str(out / "vehicles" / f"{vname}.toml")
        emu: EmulatorConfig | None = None
        epath = ""
        if name in CRAZYPAD_WEIGHTS and calibrated is not None:
            # against the simulation the normal flights calibrated: what is left is the weight
            v, emu, vpath, epath = calibrated
        d = diagnose(v, tr_l, va_l, emulator=emu, holdout=ho_l, options=opts)
        sub = out / name
        paths = write_extended(d, sub, vpath, emu)
        if name == "crazypad_normal":
            calibrated = (
                load_vehicle(paths["vehicle"]),
                load_emulator(paths["emulator"]),
                str(paths["vehicle"]),
                str(paths["emulator"]),
            )
        inputs = {
            "vehicle": [vpath],
            "emulator": [epath] if epath else [],
            "train": [i.name for i in tr_l],
            "validate": [i.name for i in va_l],
            "holdout": [i.name for i in ho_l],
        }
        write_report(d, sub, inputs, {k: str(p) for k, p in paths.items()}, plots=plots)
        results.append((name, d))
    return results


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sysid.discrepancy.real", description=__doc__)
    p.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data" / "real")
    p.add_argument("--out", type=Path, default=REPO / "results" / "discrepancy" / "real")
    p.add_argument("--no-plots", action="store_true")
    args = p.parse_args(argv)
    if not args.data.is_dir():
        print(f"no data at {args.data}", file=sys.stderr)
        return 2
    for name, d in run(args.data, args.out, plots=not args.no_plots):
        print(f"{name}: {summary_line(d)}")
        for f in d.findings[1:]:
            print(f"    also {finding_line(f)}")
        for s, chans in d.fit.items():
            cells = ", ".join(f"{c} {v['before']:.1f}->{v['after']:.1f}" for c, v in chans.items())
            print(f"    fit % {s}: {cells}")
    print(f"reports in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
