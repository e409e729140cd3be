"""``companion px4-bank``: the discrepancy bank with PX4 SIH as the truth.

    companion px4-bank --connect udpin://127.0.0.1:14540 --out DIR
                       [--cases clean clean mass linear_drag thrust_scale thrust_lag]
                       [--duration 30] [--config VEHICLE] [--seed 0]

The third source of the bank (:mod:`sysid.discrepancy.bank` flies our emulator's physics,
:mod:`sysid.discrepancy.rotorpy_source` RotorPy's): a real PX4 (v1.16 SITL, SIH quadrotor,
real time) flown through the companion over MAVLink, its recordings read back as any user's
MCAP files. Every flight is the bank's program (:func:`sysid.routines.fly_bank_flight`:
takeoff, the random waypoints, low hover and additive attitude and thrust steps of
:mod:`sysid.discrepancy.synth`, landing), each a session of its own.

1. **The simulation as given** is identified on clean flights, never typed from SIH's
   parameters: the vehicle file ``--config`` (default ``vehicle/px4_sih_identified.toml``,
   identified by ``companion demo`` against this PX4), then refitted on :data:`ID_SETS` sets
   of three training and two validation flights (:func:`sysid.discrepancy.refit.refit_on_clean`:
   the attitude on the command timeline, then the analysis' own rounds). Written to
   ``DIR/simulation.json``.
2. **Each case** sets its hidden change as SIH parameters (SIH reads them again on every
   change), flies the bank's six flights (three training, two validation, one held out), asks
   ``diagnose`` to name it against the simulation as given, and is scored as the bank scores
   (:func:`sysid.discrepancy.bank.score`). The parameters are restored at the end.

Hidden changes (fixed magnitudes, no calibration: each flight costs real time; the effect
size in noise standard deviations is therefore not known and is reported as NaN):

================ ============================ ===============================================
cause            SIH change                   expected deviation
================ ============================ ===============================================
``mass``         ``SIH_MASS`` + 0.2 kg         mass +0.2 kg
``linear_drag``  ``SIH_KDV`` + 0.5 N/(m/s)     drag_kD +0.5 kg/s
``thrust_scale`` ``SIH_T_MAX`` x 1.1           a_T / 1.1 - a_T (rotor thrust is linear in SIH)
``thrust_lag``   ``SIH_T_TAU`` + 0.05 s        tau +0.05 s (SIH's motors also slow the
                                              attitude loop: the issue's motor time constant)
================ ============================ ===============================================
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from companion.config import VehicleParams, load_vehicle
from companion.errors import CompanionError
from companion.flight import mission
from companion.flight.loop import FlightError
from companion.flight.testbed import detect
from companion.link.mavlink_link import MavlinkLink
from companion.modes.arguments import add_vehicle_file_argument
from companion.modes.session import Session, SessionOptions
from sysid.discrepancy.bank import Case, Outcome, confusion, score
from sysid.discrepancy.cli import load_inputs
from sysid.discrepancy.data import LogInput, PrepOptions
from sysid.discrepancy.diagnose import DiagnoseOptions, diagnose
from sysid.discrepancy.refit import emulator_of, refit_on_clean
from sysid.discrepancy.synth import FlightSpec
from sysid.routines import BANK_TAKEOFF_M, RoutineError, fly_bank_flight
from windnav_config import config_path

PARTS = {"train": 3, "validate": 2, "holdout": 1}
"""Flights per part of a case, as the bank's."""
ID_SEED = 1_000_000  # the identification flights' seeds (never a case's)
ID_ROUNDS = 2
ID_SETS = 3
"""Sets of a case's training and validation flights the simulation is identified on (more
than a case holds: :mod:`sysid.discrepancy.refit`)."""
CONTROL_PERIOD = 0.05  # [s] the companion's loop (20 Hz)
SIH_LIFT_M = 1.5
"""How much higher than the bank's program the flights on SIH go [m]: PX4's EKF2 height is off
SIH's truth by up to about 1 m in flight (README, "Flying PX4 SITL"), so a program that goes
down to 0.5 m touches the ground while the log says it hovers. SIH has no ground effect for
the low hover to show, so nothing is lost by lifting it."""
FLIGHT_ATTEMPTS = 2
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Change:
    """A hidden change as SIH parameters: ``apply(defaults)`` the values to set, ``expected``
    (the simulation's vehicle) the deviations a right verdict recovers."""

    params: tuple[str, ...]
    apply: Callable[[dict[str, float]], dict[str, float]]
    expected: Callable[[VehicleParams], dict[str, float]]


CHANGES: dict[str, Change] = {
    "clean": Change((), lambda d: {}, lambda v: {}),
    "mass": Change(
        ("SIH_MASS",), lambda d: {"SIH_MASS": d["SIH_MASS"] + 0.2}, lambda v: {"mass": 0.2}
    ),
    "linear_drag": Change(
        ("SIH_KDV",), lambda d: {"SIH_KDV": d["SIH_KDV"] + 0.5}, lambda v: {"drag_kD": 0.5}
    ),
    "thrust_scale": Change(
        ("SIH_T_MAX",),
        lambda d: {"SIH_T_MAX": d["SIH_T_MAX"] * 1.1},
        lambda v: {"a_T": v.thrust.a_T / 1.1 - v.thrust.a_T},
    ),
    "thrust_lag": Change(
        ("SIH_T_TAU",), lambda d: {"SIH_T_TAU": d["SIH_T_TAU"] + 0.05}, lambda v: {"tau": 0.05}
    ),
}
"""The causes PX4 SIH can hide (module docstring)."""
SIH_PARAMS = tuple(sorted({p for c in CHANGES.values() for p in c.params}))
DEFAULT_CASES = ("clean", "clean", "mass", "linear_drag", "thrust_scale", "thrust_lag")


def sih_flight_spec(duration_s: float) -> FlightSpec:
    """The bank's program for SIH: every height :data:`SIH_LIFT_M` above the one px4-bank
    flew before (the bank's waypoints at 0.8-2.4 m, its low hover raised to 0.5-0.6 m), so
    waypoints at 2.3-3.9 m and the low hover at 2.0-2.1 m; ``duration_s`` [s], commands on
    the companion's 20 Hz loop."""
    base = FlightSpec()
    return FlightSpec(
        duration=duration_s,
        z_range=(base.z_range[0] + SIH_LIFT_M, base.z_range[1] + SIH_LIFT_M),
        approach_z=base.approach_z + SIH_LIFT_M,
        low_z=(0.5 + SIH_LIFT_M, 0.6 + SIH_LIFT_M),
        control_period=CONTROL_PERIOD,
    )


class Px4BankError(CompanionError, RuntimeError):
    """The autopilot is not PX4 SIH, or did not take a parameter."""


@dataclass(frozen=True, slots=True)
class Px4BankOptions:
    """Where to fly, what to hide, where to write."""

    connect: str
    out: Path
    cases: tuple[str, ...] = DEFAULT_CASES
    vehicle: Path | None = None
    duration_s: float = 30.0
    seed: int = 0
    progress: bool = True
    reuse: bool = False
    """Diagnose the flights already in OUT instead of flying them again (those missing are
    flown)."""


def _set(link: MavlinkLink, values: dict[str, float]) -> None:
    for name, value in values.items():
        held = link.set_param(name, value)
        if held is None or abs(held - value) > 1e-4 * max(1.0, abs(value)):
            raise Px4BankError(f"PX4 did not take {name} = {value:g} (holds {held})")


class Bank:
    """One PX4 SIH, its defaults, the flights (see the module docstring)."""

    def __init__(self, opts: Px4BankOptions) -> None:
        self.opts = opts
        self.defaults: dict[str, float] = {}
        self.flights = 0

    def _session(self, vehicle: VehicleParams, record: Path, meta: dict[str, str]) -> Session:
        return Session(
            SessionOptions(
                vehicle=vehicle,
                connect=self.opts.connect,
                seed=self.opts.seed,
                record=record,
                force=True,
                zenoh=False,
                metadata=tuple({"mode": "px4-bank", **meta}.items()),
            )
        )

    def read_defaults(self, vehicle: VehicleParams) -> None:
        """Check that the autopilot is PX4 SIH and keep the SIH parameters the cases change."""
        probe = self.opts.out / "probe.mcap"
        with self._session(vehicle, probe, {"flight": "probe"}) as s:
            if detect(s.link).kind != "px4_sih":
                raise Px4BankError(f"{self.opts.connect}: not PX4 SIH (SIH_MASS did not answer)")
            for name in SIH_PARAMS:
                value = s.link.get_param(name)
                if value is None:
                    raise Px4BankError(f"PX4 SIH: {name} could not be read")
                self.defaults[name] = value
        probe.unlink(missing_ok=True)

    def fly(
        self,
        vehicle: VehicleParams,
        folder: Path,
        seed: int,
        sih: dict[str, float],
        parts: tuple[str, ...] = tuple(PARTS),
    ) -> dict[str, list[LogInput]]:
        """The flights of one case's ``parts`` with the SIH parameters ``sih`` (defaults
        otherwise)."""
        folder.mkdir(parents=True, exist_ok=True)
        spec = sih_flight_spec(self.opts.duration_s)
        logs: dict[str, list[LogInput]] = {}
        k = 0
        for part, n in PARTS.items():
            for _ in range(n):
                k += 1
                if part not in parts:
                    continue
                path = folder / f"{part}{k}.mcap"
                if not (self.opts.reuse and path.is_file()):
                    meta = {"flight": f"{part}{k}", "seed": str(seed), "sih": json.dumps(sih)}
                    self._fly_one(vehicle, path, meta, sih, spec, [seed, k])
                logs.setdefault(part, []).extend(load_inputs([str(path)], None, 0.02))
        return logs

    def _fly_one(
        self,
        vehicle: VehicleParams,
        path: Path,
        meta: dict[str, str],
        sih: dict[str, float],
        spec: FlightSpec,
        seed: list[int],
    ) -> None:
        """One flight, flown again once if it fails (a real-time simulator sometimes misses
        a takeoff: PX4 SIH once held short of the takeoff height for 30 s); a failed flight
        is landed before the next try."""
        for attempt in range(1, FLIGHT_ATTEMPTS + 1):
            try:
                with self._session(vehicle, path, meta) as s:
                    _set(s.link, {**self.defaults, **sih})
                    try:
                        rng = np.random.default_rng(seed)
                        fly_bank_flight(s.loop, vehicle, spec, rng, BANK_TAKEOFF_M + SIH_LIFT_M)
                    except (FlightError, RoutineError):
                        last = s.loop.last_state
                        if last is not None and last.armed and not s.loop.halted:
                            mission.land(s.loop)
                        raise
                self.flights += 1
                return
            except (FlightError, RoutineError) as exc:
                if attempt == FLIGHT_ATTEMPTS:
                    raise
                log.warning("%s: %s; flying it again", path, exc)

    def restore(self, vehicle: VehicleParams) -> None:
        probe = self.opts.out / "restore.mcap"
        with self._session(vehicle, probe, {"flight": "restore"}) as s:
            _set(s.link, self.defaults)
        probe.unlink(missing_ok=True)


def identify_simulation(
    bank: Bank, prior: VehicleParams
) -> tuple[VehicleParams, str | None, list[str]]:
    """The simulation as given (module docstring, step 1), from :data:`ID_SETS` sets of clean
    flights."""
    train: list[LogInput] = []
    validate: list[LogInput] = []
    for j in range(ID_SETS):
        folder = bank.opts.out / ("identification" + (f"_{j + 1}" if j else ""))
        logs = bank.fly(prior, folder, ID_SEED + j, {}, ("train", "validate"))
        train += logs["train"]
        validate += logs["validate"]
    return refit_on_clean(prior, train, validate, ID_ROUNDS)


def run_case(
    bank: Bank, effect: str, seed: int, vehicle: VehicleParams, emulator_text: str | None
) -> Outcome:
    """Fly, diagnose and score one case."""
    change = CHANGES[effect]
    sih = change.apply(bank.defaults)
    logs = bank.fly(vehicle, bank.opts.out / f"{effect}_{seed}", seed, sih)
    t0 = time.perf_counter()
    d = diagnose(
        vehicle,
        logs["train"],
        logs["validate"],
        emulator=None if emulator_text is None else emulator_of(emulator_text),
        holdout=logs["holdout"],
        options=DiagnoseOptions(seed=seed, prep=PrepOptions(timing="infer")),
    )
    case = Case(
        effect,
        seed,
        logs["train"],
        logs["validate"],
        logs["holdout"],
        change.expected(vehicle),
        math.nan,
        math.nan,
        0.0,
        {"sih": sih},
    )
    return score(case, d, time.perf_counter() - t0)


def run_px4_bank(opts: Px4BankOptions) -> dict[str, Any]:
    """Identify the simulation, fly and score every case; the summary (also in OUT)."""
    unknown = sorted(set(opts.cases) - set(CHANGES))
    if unknown:
        raise ValueError(f"cases {unknown}: PX4 SIH can hide {sorted(CHANGES)}")
    opts.out.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    prior = load_vehicle(opts.vehicle or config_path("vehicle", "px4_sih_identified.toml"))
    bank = Bank(opts)
    bank.read_defaults(prior)
    outcomes: list[Outcome] = []
    try:
        vehicle, emulator_text, notes = identify_simulation(bank, prior)
        record = dataclasses.asdict(vehicle) | {"emulator_toml": emulator_text, "notes": notes}
        (opts.out / "simulation.json").write_text(json.dumps(record, indent=1) + "\n")
        bar = tqdm(list(enumerate(opts.cases)), desc="PX4 cases", disable=not opts.progress)
        for i, effect in bar:
            outcomes.append(run_case(bank, effect, opts.seed + i, vehicle, emulator_text))
            bar.set_postfix(last=f"{effect}: {outcomes[-1].status}")
    finally:
        bank.restore(prior)
    text = confusion(outcomes)
    (opts.out / "confusion.txt").write_text(text + "\n")
    print(text)
    summary = {
        "mode": "px4-bank",
        "connect": opts.connect,
        "simulation": str(opts.out / "simulation.json"),
        "outcomes": [dataclasses.asdict(o) for o in outcomes],
        "flights": bank.flights,
        "wall_time_s": time.monotonic() - wall0,
    }
    (opts.out / "px4_bank.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return summary


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``companion px4-bank`` flags."""
    p.add_argument("--connect", required=True, metavar="URL", help="PX4 SIH's offboard link")
    p.add_argument("--out", type=Path, required=True, help="results folder")
    p.add_argument(
        "--cases",
        nargs="+",
        choices=sorted(CHANGES),
        default=list(DEFAULT_CASES),
        help="one case each, in order (seed --seed + its index)",
    )
    add_vehicle_file_argument(p, "the prior vehicle file (default vehicle/px4_sih_identified.toml)")
    p.add_argument("--duration", type=float, default=30.0, help="each flight's program [s]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--reuse",
        action="store_true",
        help="diagnose the flights already recorded in OUT (fly only the missing ones)",
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", type=Path, default=None, metavar="OUT")
    p.add_argument("-v", "--verbose", action="store_true")


def options_from_args(args: argparse.Namespace) -> Px4BankOptions:
    """The options of parsed ``companion px4-bank`` flags."""
    return Px4BankOptions(
        connect=args.connect,
        out=args.out,
        cases=tuple(args.cases),
        vehicle=args.config,
        duration_s=args.duration,
        seed=args.seed,
        progress=not args.no_progress,
        reuse=args.reuse,
    )
