"""Strict TOML configuration of the emulator: the truth vehicle, battery, sensors, autopilot,
effects and the wind-field reference (DESIGN.md "Vehicle parameters").

Loaded into frozen dataclasses; a missing or unknown key, a wrong type or a value out of range
raises :class:`ConfigError` naming file, key, value and range. This loader mirrors
``companion.config`` on purpose: the emulator imports nothing of ours, so that it stays
replaceable by a real PX4 (the packages share files, not code).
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

from sim_autopilot.errors import SimAutopilotError

T = TypeVar("T")


class ConfigError(SimAutopilotError, ValueError):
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
    if "int_choices" in meta and value not in meta["int_choices"]:
        raise ConfigError(f"{where} = {value!r}: allowed values are {list(meta['int_choices'])}")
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
    return cls(**values)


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


# --- the truth vehicle: the same sections as a vehicle file -------------------------------


@dataclass(frozen=True, slots=True)
class AttitudeTruth:
    """Inner-loop attitude response, first order plus transport delay per axis (eq. 1-9)."""

    k_roll: float = bounded(0.3, 2.0)
    k_pitch: float = bounded(0.3, 2.0)
    tau_roll: float = bounded(0.005, 1.0, "s")
    tau_pitch: float = bounded(0.005, 1.0, "s")
    delay: float = bounded(0.0, 0.5, "s")


@dataclass(frozen=True, slots=True)
class ThrustTruth:
    """Truth thrust map, inverted by the emulator: T_d = (T_c - T_h - b_T (U - U_ref)) / a_T."""

    a_T: float = bounded(1e-4, 1.0, "1/(m/s^2)")
    b_T: float = bounded(-1.0, 1.0, "1/V")
    T_h: float = bounded(-0.5, 0.99)  # <= 0: thrust linear in the command (PX4 SIH: T_h = 0)
    U_ref: float = bounded(1.0, 60.0, "V")


@dataclass(frozen=True, slots=True)
class BodyTruth:
    """Rigid body: mass without payload [kg], linear drag [kg/s], radius [m]."""

    mass: float = bounded(0.01, 50.0, "kg")
    drag_kD: float = bounded(0.0, 10.0, "kg/s")
    radius: float = bounded(0.01, 5.0, "m")


@dataclass(frozen=True, slots=True)
class BatteryConfig:
    """LiPo pack: open-circuit voltage vs state of charge per cell, internal-resistance sag.

    Current drawn: ``idle_current + hover_current * (F / F_hover)^1.5`` (momentum theory),
    ``F_hover`` the thrust that holds the body mass.
    """

    cells: int = bounded(1, 14)
    capacity_Ah: float = bounded(0.01, 100.0, "Ah")
    internal_resistance: float = bounded(0.0, 1.0, "ohm")
    idle_current: float = bounded(0.0, 50.0, "A")
    hover_current: float = bounded(0.0, 300.0, "A")
    soc_initial: float = bounded(0.0, 1.0)
    soc_low: float = bounded(0.0, 1.0)
    soc_critical: float = bounded(0.0, 1.0)


@dataclass(frozen=True, slots=True)
class SensorsConfig:
    """Gaussian noise on the estimates the autopilot streams (1 sigma)."""

    position_noise: float = bounded(0.0, 1.0, "m")
    velocity_noise: float = bounded(0.0, 1.0, "m/s")
    attitude_noise: float = bounded(0.0, 0.2, "rad")
    # slow drift of the estimated altitude (baro/GPS, as PX4's EKF2 on SIH): a seeded
    # Ornstein-Uhlenbeck offset of stationary standard deviation z_drift and time constant
    # z_drift_tau; 0 switches it off
    z_drift: float = bounded(0.0, 2.0, "m", 0.0)
    z_drift_tau: float = bounded(0.1, 1000.0, "s", 20.0)
    # horizontal position and velocity errors of the estimate, each axis its own seeded
    # Ornstein-Uhlenbeck offset (PX4 EKF2 on SIH in an MPCC lap: about 0.06 m over 1-3 s and
    # 0.12 m/s over 0.55 s, sim_autopilot/autopilot/estimator.py); 0 switches them off
    xy_drift: float = bounded(0.0, 2.0, "m", 0.0)
    xy_drift_tau: float = bounded(0.05, 1000.0, "s", 1.5)
    v_drift: float = bounded(0.0, 2.0, "m/s", 0.0)
    v_drift_tau: float = bounded(0.05, 1000.0, "s", 0.55)


@dataclass(frozen=True, slots=True)
class AutopilotConfig:
    """PX4-like parameters of the emulated autopilot."""

    offboard_loss_timeout: float = bounded(0.1, 60.0, "s")  # COM_OF_LOSS_T
    takeoff_altitude: float = bounded(0.2, 100.0, "m")  # MIS_TAKEOFF_ALT
    land_speed: float = bounded(0.1, 5.0, "m/s")  # MPC_LAND_SPEED
    max_tilt: float = bounded(0.05, 1.4, "rad")
    # COM_OBL_RC_ACT: 0 Position (no RC: descends and lands), 3 Return, 4 Land, 5 Hold
    offboard_loss_action: int = field(default=0, metadata={"int_choices": (0, 3, 4, 5)})
    rtl_return_alt: float = bounded(0.0, 500.0, "m", 30.0)  # RTL_RETURN_ALT (SIH quad: 30)
    cruise_speed: float = bounded(0.5, 20.0, "m/s", 5.0)  # MPC_XY_CRUISE
    acceptance_radius: float = bounded(0.05, 200.0, "m", 2.0)  # NAV_ACC_RAD (SIH quad: 2)


# --- effects: physical discrepancies hidden in the truth, each off by default ---------------


@dataclass(frozen=True, slots=True)
class ThrustLag:
    """Motor spin-up: thrust follows its command with a first-order lag (tau = 0: no lag)."""

    enabled: bool = False
    tau: float = bounded(0.0, 1.0, "s", 0.05)


@dataclass(frozen=True, slots=True)
class QuadraticDrag:
    """Extra aerodynamic drag ``-c |v| v`` (N) on top of the linear drag."""

    enabled: bool = False
    coefficient: float = bounded(0.0, 5.0, "kg/m", 0.05)


@dataclass(frozen=True, slots=True)
class GroundEffect:
    """Cheeseman-Bennett thrust gain ``1 / (1 - (R / 4z)^2)`` near the ground (z >= R/2;
    R = 0: no effect)."""

    enabled: bool = False
    rotor_radius: float = bounded(0.0, 1.0, "m", 0.12)


@dataclass(frozen=True, slots=True)
class AttitudeBias:
    """A constant offset of the attained roll and pitch (mis-calibrated IMU or CG offset)."""

    enabled: bool = False
    roll: float = bounded(-0.3, 0.3, "rad", 0.03)
    pitch: float = bounded(-0.3, 0.3, "rad", -0.02)


@dataclass(frozen=True, slots=True)
class RateLimit:
    """The inner loop cannot tilt faster than ``max_rate`` on roll and pitch."""

    enabled: bool = False
    max_rate: float = bounded(0.05, 20.0, "rad/s", 1.5)


@dataclass(frozen=True, slots=True)
class ThrustCurve:
    """Nonlinear thrust curve: ``T_d_true = T_d_lin * (1 + curvature * (T_c - T_c_ref))``."""

    enabled: bool = False
    curvature: float = bounded(-3.0, 3.0, "", 0.5)
    T_c_ref: float = bounded(0.0, 1.0, "", 0.6)


@dataclass(frozen=True, slots=True)
class VoltageDependence:
    """Thrust scales as ``(U / U_ref)^exponent`` instead of the linear b_T term of eq. 1-11."""

    enabled: bool = False
    exponent: float = bounded(0.0, 4.0, "", 2.0)


@dataclass(frozen=True, slots=True)
class AttitudeResponse:
    """Second-order roll and pitch loop ``y'' = omega_n^2 (target - y) - 2 zeta omega_n y'``
    in place of the first-order lag (the truth's tau is then unused)."""

    enabled: bool = False
    natural_frequency: float = bounded(2.0, 200.0, "rad/s", 15.0)
    damping: float = bounded(0.1, 3.0, "", 0.7)


@dataclass(frozen=True, slots=True)
class EffectsConfig:
    """The catalog of physical discrepancy effects (sim_autopilot/physics/effects.py)."""

    thrust_lag: ThrustLag = field(default_factory=ThrustLag)
    quadratic_drag: QuadraticDrag = field(default_factory=QuadraticDrag)
    ground_effect: GroundEffect = field(default_factory=GroundEffect)
    attitude_bias: AttitudeBias = field(default_factory=AttitudeBias)
    rate_limit: RateLimit = field(default_factory=RateLimit)
    thrust_curve: ThrustCurve = field(default_factory=ThrustCurve)
    voltage_dependence: VoltageDependence = field(default_factory=VoltageDependence)
    attitude_response: AttitudeResponse = field(default_factory=AttitudeResponse)


@dataclass(frozen=True, slots=True)
class WindRef:
    """Which wind field the truth flies in: a path relative to the emulator file."""

    file: str


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """An emulator (truth) file: a vehicle plus battery, sensors, autopilot, effects, wind."""

    attitude: AttitudeTruth
    thrust: ThrustTruth
    body: BodyTruth
    battery: BatteryConfig
    sensors: SensorsConfig
    autopilot: AutopilotConfig
    wind: WindRef
    effects: EffectsConfig = field(default_factory=EffectsConfig)
    source: str = ""  # the file it was loaded from (set by the loader, not a TOML key)


def load_emulator(path: Path | str) -> EmulatorConfig:
    """Load an emulator file; ``wind.file`` is resolved relative to it."""
    path = Path(path)
    table = read_toml(path)
    if "source" in table:
        raise ConfigError(f"{path}: top level: unknown key(s) ['source']")
    cfg = from_table(EmulatorConfig, table, str(path))
    wind_path = (path.parent / cfg.wind.file).resolve()
    return dataclasses.replace(cfg, wind=WindRef(str(wind_path)), source=str(path))
