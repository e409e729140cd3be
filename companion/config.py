"""Strict TOML configuration for the companion: the nominal vehicle file (DESIGN.md).

Every table is loaded into a frozen dataclass. A missing key, an unknown key, a wrong type or
a value outside its allowed range raises :class:`ConfigError` naming the file, the key, the
value and the allowed range. Ranges live in each field's metadata (``bounded(lo, hi)``); a
rule across keys lives in the class's ``__post_init__``, which raises :class:`ConfigError`
naming the keys (the loader adds the file and the table).

The emulator has its own loader (``sim_autopilot.config``) on purpose: the emulator must stay
replaceable by a real PX4, so the two packages share files, not code.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from companion.errors import CompanionError

T = TypeVar("T")


class ConfigError(CompanionError, ValueError):
    """A configuration file is malformed; the message names file, key, value and range."""


def bounded(lo: float, hi: float, unit: str = "", default: Any = dataclasses.MISSING) -> Any:
    """A dataclass field whose value must lie in ``[lo, hi]`` (inclusive); optional default."""
    return field(default=default, metadata={"range": (lo, hi), "unit": unit})


def one_of(*choices: str) -> Any:
    """A string dataclass field restricted to ``choices``."""
    return field(metadata={"choices": choices})


def _check_scalar(value: Any, kind: type, meta: Mapping[str, Any], where: str) -> Any:
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} = {value!r}: expected a number")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where} = {value!r}: must be finite")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r}: expected an integer")
    elif kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: expected true or false")
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r}: expected a string")
    else:
        raise TypeError(f"unsupported config field type {kind!r} at {where}")
    if "range" in meta:
        lo, hi = meta["range"]
        if not lo <= value <= hi:
            unit = f" {meta['unit']}" if meta.get("unit") else ""
            raise ConfigError(f"{where} = {value!r}: allowed range is [{lo}, {hi}]{unit}")
    if "choices" in meta and value not in meta["choices"]:
        raise ConfigError(f"{where} = {value!r}: allowed values are {list(meta['choices'])}")
    return value


def _check_value(value: Any, hint: Any, meta: Mapping[str, Any], where: str) -> Any:
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return _build(typing.cast(type, hint), value, where)
    if typing.get_origin(hint) is tuple:
        item = typing.get_args(hint)[0]
        if not isinstance(value, list):
            raise ConfigError(f"{where} = {value!r}: expected a list")
        return tuple(_check_value(v, item, meta, f"{where}[{i}]") for i, v in enumerate(value))
    return _check_scalar(value, hint, meta, where)


def _build(cls: type[T], table: Mapping[str, Any], where: str) -> T:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(typing.cast(Any, cls))}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where or 'top level'}: unknown key(s) {unknown}; allowed: {sorted(fields)}"
        )
    values: dict[str, Any] = {}
    for name, f in fields.items():
        if name in table:
            values[name] = _check_value(table[name], hints[name], f.metadata, f"{where}.{name}")
        elif f.default is not dataclasses.MISSING:
            values[name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            values[name] = f.default_factory()
        else:
            raise ConfigError(f"{where or 'top level'}: missing key '{name}'")
    try:
        return cls(**values)
    except ConfigError as exc:  # a rule across keys, checked by the class's __post_init__
        raise ConfigError(f"{where.lstrip('.') or 'top level'}: {exc}") from None


def from_table(cls: type[T], table: Mapping[str, Any], source: str) -> T:
    """Build dataclass ``cls`` strictly from a parsed TOML table read from ``source``.

    Error messages read ``<source>: <section>.<key> = <value>: <rule>``.
    """
    try:
        return _build(cls, table, "")
    except ConfigError as exc:
        raise ConfigError(f"{source}: {str(exc).lstrip('.')}") from None


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file; a syntax error becomes a :class:`ConfigError` naming the file."""
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


def load(cls: type[T], path: Path | str) -> T:
    """Load TOML file ``path`` strictly into dataclass ``cls``."""
    path = Path(path)
    return from_table(cls, read_toml(path), str(path))


# --- the vehicle file (DESIGN.md "Vehicle parameters": an interface) -----------------------


@dataclass(frozen=True, slots=True)
class AttitudeParams:
    """First order plus delay per axis (thesis eq. 1-9)."""

    k_roll: float = bounded(0.3, 2.0)
    k_pitch: float = bounded(0.3, 2.0)
    tau_roll: float = bounded(0.005, 1.0, "s")
    tau_pitch: float = bounded(0.005, 1.0, "s")
    delay: float = bounded(0.0, 0.5, "s")


@dataclass(frozen=True, slots=True)
class ThrustParams:
    """Thrust map ``T_c = a_T*T_d + b_T*(U - U_ref) + T_h`` (thesis eq. 1-11), T_d in m/s^2."""

    a_T: float = bounded(1e-4, 1.0, "1/(m/s^2)")
    b_T: float = bounded(-1.0, 1.0, "1/V")
    T_h: float = bounded(-0.5, 0.99)  # <= 0: thrust linear in the command (PX4 SIH: T_h = 0)
    U_ref: float = bounded(1.0, 60.0, "V")


@dataclass(frozen=True, slots=True)
class BodyParams:
    """Rigid body: mass [kg], linear drag k_D [kg/s], collision radius r_quad [m]."""

    mass: float = bounded(0.01, 50.0, "kg")
    drag_kD: float = bounded(0.0, 10.0, "kg/s")
    radius: float = bounded(0.01, 5.0, "m")


@dataclass(frozen=True, slots=True)
class VehicleParams:
    """The nominal vehicle the companion believes in (config/vehicle/*.toml)."""

    attitude: AttitudeParams
    thrust: ThrustParams
    body: BodyParams


def load_vehicle(path: Path | str) -> VehicleParams:
    """Load a vehicle file (exactly the sections and keys of DESIGN.md)."""
    return load(VehicleParams, path)
