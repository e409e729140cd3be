"""Write the extended simulation: an emulator file with the found effects switched on and fitted,
and the updated vehicle file (the schema of config/vehicle/*.toml).

- Parameter mismatches change the base sections (both files). ``mass`` (a constant payload)
  is folded into both as ``body.mass = m_tot`` and ``a_T * m_tot / m_b``: the emulator and the
  companion normalise thrust by the file's mass, so this reproduces the payload's dynamics
  (for the battery current of the heavier vehicle run the emulator with ``--payload``).
- Structural effects become ``[effects.*]`` tables of the emulator file (the vehicle file has
  no place for them: the companion's nominal model does not know them).
- ``payload_change`` and ``wind`` are not file parameters: the first is an event (emulator
  ``--payload`` / PARAM_SET ``SIM_PAYLOAD_KG`` at the time found), the second is handed over to
  the GP disturbance map; both are written as comments.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from companion.config import AttitudeParams, BodyParams, ThrustParams, VehicleParams
from sim_autopilot.config import EmulatorConfig
from sim_autopilot.physics.effects import enabled_effects
from sysid.discrepancy.diagnose import Diagnosis, Finding
from sysid.discrepancy.model import second_order_of

DEFAULT_BATTERY = (
    "cells = 4\ncapacity_Ah = 5.0\ninternal_resistance = 0.030\nidle_current = 1.0\n"
    "hover_current = 16.0\nsoc_initial = 1.0\nsoc_low = 0.20\nsoc_critical = 0.10\n"
)
DEFAULT_SENSORS = "position_noise = 0.002\nvelocity_noise = 0.003\nattitude_noise = 0.001\n"
DEFAULT_AUTOPILOT = (
    "offboard_loss_timeout = 1.0\ntakeoff_altitude = 2.5\n"
    "land_speed = 0.7\nmax_tilt = 0.87\n"
)


def _f(v: float) -> str:
    s = f"{v:.6g}"
    return s if any(c in s for c in ".en") else s + ".0"


def base_values(d: Diagnosis) -> dict[str, dict[str, float]]:
    """The base sections after the findings (mass folded into a_T and body.mass)."""
    P0, P1 = d.nominal, d.extended
    v = d.vehicle
    found = {f.effect for f in d.findings}
    m_b = v.body.mass
    m_new = m_b + (P1["payload"] if "mass" in found else 0.0)
    a_T = P1["a_T"] if ("thrust_scale" in found or "mass" in found) else P0["a_T"]
    a_T = a_T * m_new / m_b

    def pick(effect: str, key: str) -> float:
        return P1[key] if effect in found else P0[key]

    return {
        "attitude": {
            "k_roll": pick("attitude_gain", "k_roll"),
            "k_pitch": pick("attitude_gain", "k_pitch"),
            "tau_roll": pick("attitude_time_constant", "tau_roll"),
            "tau_pitch": pick("attitude_time_constant", "tau_pitch"),
            "delay": pick("delay", "delay"),
        },
        "thrust": {
            "a_T": a_T,
            "b_T": pick("thrust_voltage", "b_T"),
            "T_h": pick("thrust_offset", "T_h"),
            "U_ref": v.thrust.U_ref,
        },
        "body": {"mass": m_new, "drag_kD": pick("linear_drag", "kD"), "radius": v.body.radius},
    }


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
    out: list[str] = []
    for f in findings:
        if f.effect == "payload_change":
            dm = f.parameters["delta_mass"]
            times = {k: v for k, v in f.parameters.items() if k.startswith("t_change")}
            out.append(
                f"# payload_change: a mass step of {dm:+.4g} kg in each log ({times}); not a file"
            )
            out.append("# parameter: fly the emulator with --payload or PARAM_SET SIM_PAYLOAD_KG.")
        if f.effect == "wind":
            out.append(
                f"# wind: a position-dependent horizontal force, RMS {f.parameters['rms_acc']:.3g}"
                " m/s^2 along the flown path;"
            )
            out.append("# hand it over to the GP disturbance map (companion gp), not to this file.")
    return out


def vehicle_toml(d: Diagnosis, source: str) -> str:
    """The updated vehicle file."""
    head = [
        f"# Updated by `sysid diagnose` from {source}: the base parameters the discrepancy",
        "# analysis changed are marked; see report.json (parameter_updates) for the evidence.",
    ]
    struct = [f.effect for f in d.findings if f.effect not in _VEHICLE_EFFECTS]
    if struct:
        head.append(
            "# Effects found that a vehicle file cannot hold (see the extended emulator file): "
            + ", ".join(struct)
        )
    head.append("")
    return "\n".join(head + _sections(base_values(d), _changed(d, "vehicle")))


_VEHICLE_EFFECTS = {
    "delay",
    "attitude_gain",
    "attitude_time_constant",
    "thrust_scale",
    "thrust_offset",
    "thrust_voltage",
    "mass",
    "linear_drag",
}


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
    if "thrust_lag" in found:
        tables["thrust_lag"] = {"tau": P1["lag_tau"]}
    if "quadratic_drag" in found:
        tables["quadratic_drag"] = {"coefficient": P1["quad_c"]}
    if "ground_effect" in found:
        tables["ground_effect"] = {"rotor_radius": math.sqrt(max(P1["ge_R2"], 0.0))}
    if "attitude_bias" in found:
        tables["attitude_bias"] = {"roll": P1["bias_roll"], "pitch": P1["bias_pitch"]}
    if "rate_limit" in found and P1["inv_rate"] > 0:
        tables["rate_limit"] = {"max_rate": min(1.0 / P1["inv_rate"], 20.0)}
    if "thrust_curve" in found and d.ctx is not None:
        tables["thrust_curve"] = {"curvature": P1["curvature"], "T_c_ref": d.ctx.T_c_ref}
    if "attitude_response" in found:
        wn, zeta = second_order_of(P1)
        tables["attitude_response"] = {"natural_frequency": wn, "damping": zeta}
    if "thrust_voltage" in found and d.ctx is not None and d.ctx.voltage_power:
        tables["voltage_dependence"] = {"exponent": P1["volt_exp"]}
    for name, kv in tables.items():
        mark = "  # found by the discrepancy analysis" if name in found else ""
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
    """The updated vehicle as parameters (what :func:`vehicle_toml` writes)."""
    v = base_values(d)
    return VehicleParams(
        AttitudeParams(**v["attitude"]), ThrustParams(**v["thrust"]), BodyParams(**v["body"])
    )
