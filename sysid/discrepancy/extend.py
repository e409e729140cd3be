"""Write the extended simulation: an emulator file with the found effects switched on and fitted,
and the updated vehicle file (the schema of config/vehicle/*.toml).

- Parameter mismatches change the base sections (both files). ``mass`` (a constant payload)
  is folded into both as ``body.mass = m_tot`` and ``a_T * m_tot / m_b``: the emulator and the
  companion normalise thrust by the file's mass, so this reproduces the payload's dynamics
  (for the battery current of the heavier vehicle run the emulator with ``--payload``).
- Structural effects become ``[effects.*]`` tables of the emulator file (the vehicle file has
  no place for them: the companion's nominal model does not know them). Where such a finding
  ties with a parameter cause (quadratic drag with linear drag on slow flights), the vehicle
  file takes that rival's fit on the same data instead (``Finding.vehicle_stand_in``): the
  nearest the companion's model comes to the finding, marked in the file's header.
- ``payload_change`` and ``wind`` are not file parameters: the first is an event (emulator
  ``--payload`` / PARAM_SET ``SIM_PAYLOAD_KG`` at the time found), the second is handed over to
  the GP disturbance map; both are written as comments.

What each cause writes is its catalog entry's (:mod:`.causes`): ``vehicle_file`` (the base
values it sets), ``emulator_table`` (the ``[effects.*]`` table it switches on) or ``note``
(the comment lines of a finding no file can hold).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from companion.config import AttitudeParams, BodyParams, ThrustParams, VehicleParams
from sim_autopilot.config import EmulatorConfig
from sim_autopilot.physics.effects import enabled_effects
from sysid.discrepancy.catalog import CATALOG
from sysid.discrepancy.diagnose import Diagnosis, Finding

DEFAULT_BATTERY = (
    "cells = 4\ncapacity_Ah = 5.0\ninternal_resistance = 0.030\nidle_current = 1.0\n"
    "hover_current = 16.0\nsoc_initial = 1.0\nsoc_low = 0.20\nsoc_critical = 0.10\n"
)
DEFAULT_SENSORS = "position_noise = 0.002\nvelocity_noise = 0.003\nattitude_noise = 0.001\n"
DEFAULT_AUTOPILOT = (
    "offboard_loss_timeout = 1.0\ntakeoff_altitude = 2.5\nland_speed = 0.7\nmax_tilt = 0.87\n"
)


def _f(v: float) -> str:
    s = f"{v:.6g}"
    return s if any(c in s for c in ".en") else s + ".0"


VEHICLE_LAYOUT: dict[str, tuple[str, ...]] = {
    "attitude": ("k_roll", "k_pitch", "tau_roll", "tau_pitch", "delay"),
    "thrust": ("a_T", "b_T", "T_h", "U_ref"),
    "body": ("mass", "drag_kD", "radius"),
}
"""The base sections of a vehicle file (config/vehicle/*.toml), in their order."""


def base_values(d: Diagnosis, stand_ins: bool = False) -> dict[str, dict[str, float]]:
    """The base sections after the findings: each parameter cause's ``vehicle_file`` values,
    of the nominal model, overwritten by the found causes' fitted ones (``stand_ins``: then by
    the structural findings' stand-ins where no found cause set the key, as the vehicle file
    takes them); then ``a_T`` rescaled by the mass ratio (the companion and the emulator
    normalise thrust by the file's mass)."""
    v = d.vehicle
    m_b = v.body.mass
    found = {f.effect for f in d.findings}
    vals: dict[str, float] = {"thrust.U_ref": v.thrust.U_ref, "body.radius": v.body.radius}
    for cause in CATALOG.values():
        if cause.vehicle_file is not None:
            vals.update(cause.vehicle_file(d.nominal, m_b))
    owned: set[str] = set()
    for name, cause in CATALOG.items():
        if cause.vehicle_file is not None and name in found:
            fitted = cause.vehicle_file(d.extended, m_b)
            vals.update(fitted)
            owned.update(fitted)
    if stand_ins:
        for f in d.findings:
            vals.update({k: x for k, x in f.vehicle_stand_in.items() if k not in owned})
    vals["thrust.a_T"] = vals["thrust.a_T"] * vals["body.mass"] / m_b
    return {sec: {k: vals[f"{sec}.{k}"] for k in keys} for sec, keys in VEHICLE_LAYOUT.items()}


def _sections(vals: Mapping[str, Mapping[str, float]], changed: set[str]) -> list[str]:
    lines: list[str] = []
    for sec in ("attitude", "thrust", "body"):
        lines.append(f"[{sec}]")
        for k, x in vals[sec].items():
            mark = "  # changed by the discrepancy analysis" if f"{sec}.{k}" in changed else ""
            lines.append(f"{k} = {_f(x)}{mark}")
        lines.append("")
    return lines


def _changed(d: Diagnosis, file: str) -> set[str]:
    return {str(u["key"]) for u in d.parameter_updates if u["file"] == file}


def _event_comments(findings: Sequence[Finding]) -> list[str]:
    """The catalog's ``note`` of each finding no file can hold (an event, a wind map)."""
    out: list[str] = []
    for f in findings:
        note = CATALOG[f.effect].note
        if note is not None:
            out += note(f.parameters)
    return out


def vehicle_toml(d: Diagnosis, source: str) -> str:
    """The updated vehicle file."""
    head = [
        f"# Updated by `sysid diagnose` from {source}: the base parameters the discrepancy",
        "# analysis changed are marked; see report.json (parameter_updates) for the evidence.",
    ]
    struct = [f.effect for f in d.findings if CATALOG[f.effect].vehicle_file is None]
    if struct:
        head.append(
            "# Effects found that a vehicle file cannot hold (see the extended emulator file): "
            + ", ".join(struct)
        )
    for f in d.findings:
        if f.vehicle_stand_in:
            rival = next(r for r in f.rivals if CATALOG[r].vehicle_file is not None)
            head.append(
                f"# {', '.join(sorted(f.vehicle_stand_in))}: {rival}'s fit on the same data, "
                f"standing in for {f.effect} (they tie there)"
            )
    head.append("")
    return "\n".join(head + _sections(base_values(d, True), _changed(d, "vehicle")))


def emulator_toml(d: Diagnosis, emulator: EmulatorConfig | None, wind_file: str) -> str:
    """The extended emulator file: base sections updated, found effects on and fitted, other
    sections (battery, sensors, autopilot, effects already on) kept from ``emulator``."""
    P1 = d.extended
    found = {f.effect: f for f in d.findings}
    lines = [
        "# Extended simulation written by `sysid diagnose`: the emulator with the effects the",
        "# discrepancy analysis found switched on and fitted (see report.json).",
        *_event_comments(d.findings),
        "",
    ]
    lines += _sections(base_values(d), _changed(d, "emulator"))
    if emulator is not None:
        b, s, a = emulator.battery, emulator.sensors, emulator.autopilot
        battery = "".join(
            f"{k} = {_f(getattr(b, k)) if k != 'cells' else b.cells}\n"
            for k in (
                "cells",
                "capacity_Ah",
                "internal_resistance",
                "idle_current",
                "hover_current",
                "soc_initial",
                "soc_low",
                "soc_critical",
            )
        )
        sensors = "".join(
            f"{k} = {_f(getattr(s, k))}\n"
            for k in ("position_noise", "velocity_noise", "attitude_noise")
        )
        autopilot = "".join(
            f"{k} = {_f(getattr(a, k))}\n"
            for k in (
                "offboard_loss_timeout",
                "takeoff_altitude",
                "land_speed",
                "max_tilt",
            )
        )
    else:
        battery, sensors, autopilot = DEFAULT_BATTERY, DEFAULT_SENSORS, DEFAULT_AUTOPILOT
    lines += ["[battery]", battery, "[sensors]", sensors, "[autopilot]", autopilot]
    lines += ["[wind]", f'file = "{wind_file}"', ""]
    eff = emulator.effects if emulator is not None else None
    tables: dict[str, dict[str, float]] = {}
    if eff is not None:
        for name in enabled_effects(eff):
            cfg = getattr(eff, name)
            if cfg.enabled:
                tables[name] = {
                    k: float(getattr(cfg, k)) for k in cfg.__dataclass_fields__ if k != "enabled"
                }
    written: set[str] = set()
    for name, cause in CATALOG.items():  # the catalog's emulator_table of each found effect
        table = cause.emulator_table
        entry = table(P1, d.ctx) if (table and name in found and d.ctx is not None) else None
        if entry is not None:
            tables[entry[0]] = entry[1]
            written.add(entry[0])
    for name, kv in tables.items():
        mark = "  # found by the discrepancy analysis" if name in written else ""
        lines.append(f"[effects.{name}]{mark}")
        lines.append("enabled = true")
        lines += [f"{k} = {_f(v)}" for k, v in kv.items()]
        lines.append("")
    return "\n".join(lines)


def write_extended(
    d: Diagnosis,
    out: Path,
    vehicle_source: str,
    emulator: EmulatorConfig | None,
) -> dict[str, Path]:
    """Write ``out/extended_emulator.toml``, ``out/updated_vehicle.toml`` (and the wind file
    the emulator file refers to when none is given)."""
    out.mkdir(parents=True, exist_ok=True)
    if emulator is not None and emulator.wind.file:
        wind_file = emulator.wind.file
    else:
        (out / "wind_none.toml").write_text(
            '# No wind (the analysis hands wind to the GP).\nkind = "none"\n'
        )
        wind_file = "wind_none.toml"
    paths = {"emulator": out / "extended_emulator.toml", "vehicle": out / "updated_vehicle.toml"}
    paths["emulator"].write_text(emulator_toml(d, emulator, wind_file))
    paths["vehicle"].write_text(vehicle_toml(d, vehicle_source))
    return paths


def vehicle_params_of(d: Diagnosis) -> VehicleParams:
    """The base parameters of the extended simulation (with :func:`emulator_toml`'s effects;
    :func:`vehicle_toml` writes them with the stand-ins)."""
    v = base_values(d)
    return VehicleParams(
        AttitudeParams(**v["attitude"]), ThrustParams(**v["thrust"]), BodyParams(**v["body"])
    )
