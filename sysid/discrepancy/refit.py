"""The simulation as given, refitted by the analysis itself on clean flights.

A source whose truth is another engine (RotorPy, PX4 SIH) has no vehicle file of ours: one is
identified from its clean flights. Our identification tools fit the thesis' model class; what
they leave, the analysis' own rounds take: each round diagnoses the clean training and
validation flights, moves the vehicle file's parameters to its findings
(:func:`.extend.vehicle_params_of`) and writes the effects a vehicle file cannot hold into an
emulator file (:func:`.extend.emulator_toml`), until a round finds nothing to change.

:func:`refit_on_clean` first refits the attitude on the command timeline
(:mod:`.timeline_fit`): the rounds only move what passes the analysis' gates, and a first
order plus delay fitted elsewhere (on the grid, on other flights) can be off by just less
than that, which a clean case's flights then find in one case out of a few. The flights it
is given should be more than a case's, for the same reason.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path

from companion.config import VehicleParams
from sim_autopilot.config import EmulatorConfig, load_emulator
from sysid.discrepancy.catalog import CATALOG
from sysid.discrepancy.data import LogInput
from sysid.discrepancy.diagnose import DiagnoseOptions, diagnose
from sysid.discrepancy.extend import emulator_toml, vehicle_params_of
from sysid.discrepancy.timeline_fit import fit_attitude_on_timeline

WIND_NONE = "wind_none.toml"
"""The wind file an identified emulator file names (no wind)."""


def emulator_of(text: str) -> EmulatorConfig:
    """The emulator file ``text`` (its wind: none) as a configuration."""
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / WIND_NONE).write_text('kind = "none"\n')
        path = Path(tmp) / "emulator.toml"
        path.write_text(text)
        return load_emulator(path)


def refit_rounds(
    vehicle: VehicleParams,
    train: Sequence[LogInput],
    validate: Sequence[LogInput],
    rounds: int,
    emulator_text: str | None = None,
) -> tuple[VehicleParams, str | None, list[str]]:
    """At most ``rounds`` rounds of the analysis on clean flights (module docstring), from
    ``vehicle`` and the emulator file ``emulator_text`` (None: no effects). Returns the
    vehicle, the emulator file's text (None while no effect was found) and a note per round."""
    notes: list[str] = []
    emulator = None if emulator_text is None else emulator_of(emulator_text)
    for r in range(rounds):
        d = diagnose(vehicle, train, validate, emulator=emulator, options=DiagnoseOptions(seed=r))
        notes.append(f"diagnose round {r}: {d.verdict} {[f.effect for f in d.findings]}")
        updated = vehicle_params_of(d)
        structural = [f.effect for f in d.findings if CATALOG[f.effect].vehicle_file is None]
        if updated == vehicle and not structural:
            break
        vehicle = updated
        notes.append(f"  updated: {vehicle}")
        if structural:
            emulator_text = emulator_toml(d, emulator, WIND_NONE)
            emulator = emulator_of(emulator_text)
            notes.append(f"  emulator effects: {structural}")
    return vehicle, emulator_text, notes


def refit_on_clean(
    vehicle: VehicleParams,
    train: Sequence[LogInput],
    validate: Sequence[LogInput],
    rounds: int,
) -> tuple[VehicleParams, str | None, list[str]]:
    """The attitude refitted on the command timeline of every clean flight, then
    :func:`refit_rounds` (module docstring)."""
    vehicle = fit_attitude_on_timeline(vehicle, [*train, *validate])
    note = f"attitude on the command timeline of {len(train) + len(validate)} flights: "
    refitted, emulator_text, notes = refit_rounds(vehicle, train, validate, rounds)
    return refitted, emulator_text, [note + str(vehicle.attitude), *notes]
