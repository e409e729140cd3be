"""The catalog of candidate causes of a sim-to-real discrepancy, and the selection gates.

Every cause is a parameterised extension of the replay simulation (:mod:`.model`) with a null
value (at which it changes nothing: the simulation as given), physical bounds, the channels it
acts on and the residual signature it explains. Names are fixed (they appear in report.json):

parameter mismatches (a value of the vehicle file is wrong)
    ``delay``                  attitude transport delay beta [s] (both axes);
    ``attitude_gain``          k_roll, k_pitch [-];
    ``attitude_time_constant`` tau_roll, tau_pitch [s];
    ``thrust_scale``           a_T of eq. 1-11 [1/(m/s^2)] (thrust per command);
    ``thrust_offset``          T_h [-] (command at zero thrust acceleration, U = U_ref);
    ``thrust_voltage``         b_T [1/V] (or the exponent of a power-law voltage map);
    ``mass``                   total mass in flight [kg] (a constant payload; thrust is
                               normalised by the vehicle file's mass, as in the emulator);
    ``linear_drag``            k_D [kg/s];

structural effects (something the simulation does not have; null = effect off)
    ``thrust_lag``             first-order motor lag tau [s];
    ``quadratic_drag``         -c |v| v [N], c [kg/m];
    ``ground_effect``          Cheeseman-Bennett gain 1 / (1 - (R / 4z)^2), rotor radius R [m];
    ``attitude_bias``          constant offset of the attained roll and pitch [rad];
    ``rate_limit``             largest roll/pitch rate [rad/s] (fitted as its inverse, null 0);
    ``thrust_curve``           T_d (1 + curvature (T_c - T_c_ref)), T_c_ref the nominal hover
                               command (so that the curve does not move the hover point);
    ``payload_change``         a mass step delta_mass [kg] at an unknown time in each log;
    ``wind``                   a horizontal force that depends on the position: fitted here as
                               a smooth map (Gaussian radial basis) only to show it; model it
                               with the GP disturbance map (companion.gp);
    ``attitude_response``      the attitude loop is second order: ``c y'' + tau y' + y = k u``
                               with ``c = 1 / omega_n^2`` [s^2] (null 0: first order), fitted
                               with the time constants ``tau = 2 zeta / omega_n`` (plus the
                               delay, a parameter of its own); reported as natural frequency
                               omega_n [rad/s] and damping zeta.

The definitions of the structural effects are those of the emulator
(:mod:`sim_autopilot.physics.effects`), so that a finding can be written into an emulator file.

Each cause is one entry of a family module of :mod:`sysid.discrepancy.causes` (attitude,
thrust, mass, drag, wind), which holds everything the analysis knows about it: its replay
parameters (null and emulator values), bounds, starts, testability rule, signature, bank
generator and what a finding writes into the vehicle or emulator file (:mod:`.causes.spec`).
Adding a cause is one entry in one of those modules (or a new module there).

:data:`GATES` holds the thresholds of the selection (:mod:`.selection`); tests must not import
them (they would test the thresholds against themselves).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from sysid.discrepancy.causes import discover
from sysid.discrepancy.causes.spec import Cause, Group, Kind, ParamSpec, Transform

if TYPE_CHECKING:
    from sysid.discrepancy.model import Context

__all__ = [
    "CATALOG",
    "CAUSE_NAMES",
    "GATES",
    "PARAMETER_CAUSES",
    "PARAM_SPECS",
    "STRUCTURAL_CAUSES",
    "Cause",
    "Gates",
    "Group",
    "Kind",
    "ParamSpec",
    "Transform",
    "fd_step",
    "file_updates",
]


def _registry() -> dict[str, Cause]:
    causes = discover()
    names = [c.name for c in causes]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate cause names in sysid.discrepancy.causes: {names}")
    return {c.name: c for c in causes}


CATALOG: dict[str, Cause] = _registry()
"""The catalog, by name, in reporting order (parameter mismatches first)."""
PARAMETER_CAUSES: tuple[str, ...] = tuple(n for n, c in CATALOG.items() if c.kind == "parameter")
STRUCTURAL_CAUSES: tuple[str, ...] = tuple(n for n, c in CATALOG.items() if c.kind == "structural")
CAUSE_NAMES: tuple[str, ...] = PARAMETER_CAUSES + STRUCTURAL_CAUSES
PARAM_SPECS: dict[str, ParamSpec] = {ps.key: ps for c in CATALOG.values() for ps in c.all_params}
"""Every cause's parameters (of every form), by model key."""


def _symmetric(c: Cause) -> Cause:
    """``c`` with its rivals' separating flights too (either entry may name the flight)."""
    own = {name for name, _ in c.separated_by}
    extra = tuple(
        (o.name, flight)
        for o in CATALOG.values()
        for name, flight in o.separated_by
        if name == c.name and o.name not in own
    )
    return dataclasses.replace(c, separated_by=c.separated_by + extra) if extra else c


CATALOG = {n: _symmetric(c) for n, c in CATALOG.items()}


def fd_step(key: str, value: float, m_body: float, h: float) -> float:
    """The forward-difference step of model parameter ``key`` at ``value`` (``m_body`` [kg] the
    vehicle file's mass, ``h`` [s] the grid step)."""
    ps = PARAM_SPECS.get(key)
    if ps is not None:
        return ps.step(value, m_body)
    for c in CATALOG.values():
        if c.event is not None and key.startswith(c.event.prefix):
            return c.event.fd_step(h)
        if c.fd_step is not None:
            step = c.fd_step(key, h)
            if step is not None:
                return step
    raise KeyError(f"no cause owns the model parameter {key!r}")


def _changed(old: float, new: float) -> bool:
    return not math.isclose(old, new, rel_tol=1e-12, abs_tol=1e-15)


def file_updates(
    found: Collection[str],
    P0: Mapping[str, float],
    P1: Mapping[str, float],
    ctx: Context,
    stand_ins: Mapping[str, Mapping[str, float]] | None = None,
) -> list[dict[str, Any]]:
    """What findings change in the vehicle file and the emulator file (report.json's
    ``parameter_updates``), from the entries' writers: the ``vehicle_file`` values of the found
    causes (in both files; ``a_T`` rescaled by the mass ratio, as :func:`.extend.base_values`)
    and the fields of their ``emulator_table``, ``old`` under ``P0`` (the simulation as given;
    ``emulator_off`` where its table cannot be made) and ``new`` under ``P1``, where they
    differ. Each update names the ``effect`` that set it. ``stand_ins``: per structural finding,
    the vehicle-file values of its rival standing in for it (the vehicle file only; its keys
    no found cause sets; the effect reads ``"quadratic_drag (stand-in)"``)."""
    m_b = ctx.m_body
    out: list[dict[str, Any]] = []

    def add(file: str, key: str, old: float, new: float, effect: str) -> None:
        out.append({"file": file, "key": key, "old": old, "new": new, "effect": effect})

    old_v: dict[str, float] = {}
    for c in CATALOG.values():
        if c.vehicle_file is not None:
            old_v.update(c.vehicle_file(P0, m_b))
    new_v = dict(old_v)
    owner: dict[str, str] = {}
    for name, c in CATALOG.items():
        if c.vehicle_file is not None and name in found:
            vals = c.vehicle_file(P1, m_b)
            new_v.update(vals)
            owner.update(dict.fromkeys(vals, name))
    vehicle_v, vehicle_owner = dict(new_v), dict(owner)
    for name, stand_in in (stand_ins or {}).items():
        free = {k: x for k, x in stand_in.items() if k not in owner}
        vehicle_v.update(free)
        vehicle_owner.update(dict.fromkeys(free, f"{name} (stand-in)"))
    for file, values, owners in (
        ("vehicle", vehicle_v, vehicle_owner),
        ("emulator", new_v, owner),
    ):
        values["thrust.a_T"] = values["thrust.a_T"] * values["body.mass"] / m_b
        for key, effect in owners.items():
            if _changed(old_v[key], values[key]):
                add(file, key, old_v[key], values[key], effect)
    for name, c in CATALOG.items():
        if c.emulator_table is None or name not in found:
            continue
        new = c.emulator_table(P1, ctx)
        if new is None:
            continue
        old = c.emulator_table(P0, ctx)
        old_fields = old[1] if old is not None else c.emulator_off
        for k, v in new[1].items():
            if _changed(old_fields[k], v):
                add("emulator", f"effects.{new[0]}.{k}", old_fields[k], v, name)
    return out


@dataclass(frozen=True, slots=True)
class Gates:
    """Thresholds of the selection (see :mod:`.selection` for how each is used).

    ``alpha``: family-wise error rate of the likelihood-ratio test, Bonferroni-corrected by the
    number of candidates screened at each step; ``ci_level``: level of the reported intervals;
    ``boot_z``: the validation-fit gain must exceed ``boot_z`` bootstrap standard deviations
    (one-sided 5 %: the false alarms are held by the Bonferroni likelihood ratio before it);
    ``boot_samples``, ``boot_block_s``: the block bootstrap; ``signature_alpha``: a signature
    counts as gone when its bin test has p above this, or when its statistic fell to
    ``signature_drop`` of its value before; ``ambiguity_bic``: two causes are told apart when
    their information criteria differ by more than this (20:1 odds); ``max_effects``: forward
    selection stops after this many; ``neff_max_lag``: lags [samples] of the effective sample
    size; ``min_gain``: the least validation-fit gain [%-points] that counts.
    """

    alpha: float = 0.01
    ci_level: float = 0.95
    boot_z: float = 1.645
    boot_samples: int = 200
    boot_block_s: float = 1.0
    signature_alpha: float = 0.001
    signature_drop: float = 0.25
    ambiguity_bic: float = 6.0
    max_effects: int = 5
    neff_max_lag: int = 25
    min_gain: float = 0.05
    practical_gain: float = 1.0
    practical_floor: float = 0.5


GATES = Gates()
"""The gates diagnose uses unless told otherwise."""
