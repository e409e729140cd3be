"""The whole identification (:func:`identify`): read, classify, fit, validate, assemble.

The fitted parts go into one vehicle file: parameters not identified are the prior's, and
:attr:`Identification.copied` names them; an identified part outside the vehicle file's ranges
is not used (``not_identified`` says why).

Errors: a log that cannot be read is an error naming the file (the loaders'
:class:`~companion.telemetry.flightlog.FlightLogError`); a model part that cannot be identified
from the logs given (nothing excites it, a single mass, ...) is not an error: it is listed in
``not_identified`` with the reason, and its parameters stay those of the prior vehicle.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.config import (
    AttitudeParams,
    ConfigError,
    ThrustParams,
    VehicleParams,
    from_table,
)
from companion.telemetry.flightlog import FlightLogError
from sysid.errors import SysidError
from sysid.fit import (
    FitError,
)
from sysid.fit.thrust import HoverForm
from sysid.identify.attitude import AttitudeResult, common_delay, fit_attitude_axis
from sysid.identify.classify import FlightData, load_flight
from sysid.identify.thrust import ThrustResult, fit_thrust
from sysid.logs import RepairPolicy

logger = logging.getLogger(__name__)


PARTS: tuple[str, ...] = ("roll", "pitch", "thrust")
"""The model parts ``sysid fit`` identifies."""


class IdentifyError(SysidError, ValueError):
    """Inputs ``sysid fit`` cannot work with (no logs, grids that differ, ...)."""


@dataclass(frozen=True, slots=True)
class FitOptions:
    """What ``sysid fit`` works on (see :func:`identify`)."""

    vehicle: Path
    train: tuple[Path, ...]
    validate: tuple[Path, ...] = ()
    column_map: Path | None = None
    dt: float = 0.02
    thrust_form: HoverForm = "exact"
    max_delay_s: float = 0.3
    parts: tuple[str, ...] = PARTS
    policy: RepairPolicy = field(default_factory=RepairPolicy)


@dataclass(frozen=True, slots=True)
class Identification:
    """The result of :func:`identify`.

    ``prior`` the ``--vehicle`` parameters, ``vehicle`` the identified vehicle (parameters not
    identified are the prior's; ``copied`` names them), ``attitude`` per identified axis,
    ``thrust`` or None, ``not_identified`` part -> reason, ``vehicle_delay_samples`` the one
    delay of the vehicle file, ``vehicle_axes`` the (k, tau) written per axis, ``notes``
    anything the report must say.
    """

    options: FitOptions
    prior: VehicleParams
    vehicle: VehicleParams
    train: tuple[FlightData, ...]
    validate: tuple[FlightData, ...]
    attitude: Mapping[str, AttitudeResult]
    thrust: ThrustResult | None
    not_identified: Mapping[str, str]
    copied: tuple[str, ...]
    vehicle_delay_samples: int | None
    vehicle_axes: Mapping[str, tuple[float, float]]
    notes: tuple[str, ...] = ()


def _load_all(paths: Sequence[Path], opts: FitOptions, what: str) -> tuple[FlightData, ...]:
    out = []
    for i, p in enumerate(paths, 1):
        logger.info("reading %s log %d/%d: %s", what, i, len(paths), p)
        f = load_flight(p, dt=opts.dt, column_map=opts.column_map, policy=opts.policy)
        logger.info("  %s: %s", ", ".join(f.kinds) or "not used", f.reason)
        out.append(f)
    return tuple(out)


def _why_not(axis: str, flights: Sequence[FlightData], what: str) -> str:
    if not flights:
        return f"no {what} logs"
    lines = [f"{f.path.name}: {f.reason}" for f in flights]
    return f"no {what} log excites {axis} (" + "; ".join(lines) + ")"


def _thrust_in_range(t: ThrustResult, prior: VehicleParams) -> tuple[ThrustResult | None, str]:
    """The thrust result if its map fits the vehicle file's ranges, else (None, reason)."""
    m = t.map
    table = {"a_T": m.a_T, "b_T": m.b_T, "T_h": m.T_h, "U_ref": prior.thrust.U_ref}
    try:
        from_table(ThrustParams, table, "identified thrust map")
    except ConfigError as exc:
        u_med = float(np.median(t.samples.U))
        hint = ""
        if abs(u_med - prior.thrust.U_ref) > 0.3 * prior.thrust.U_ref:
            hint = (
                f"; the logs' voltage (median {u_med:.2f} V) is far from the prior's U_ref "
                f"({prior.thrust.U_ref:g} V), so T_h (the command at U_ref) is an extrapolation: "
                "give --vehicle a file with this pack's U_ref"
            )
        return None, (
            f"fitted a_T {m.a_T:.5g}, b_T {m.b_T:.5g}, T_h {m.T_h:.5g} ({t.source}), but {exc}"
            + hint
        )
    return t, ""


def _axis_in_range(res: AttitudeResult, prior: VehicleParams) -> str:
    """Empty if the axis' k, tau, delay fit the vehicle file's ranges, else the reason."""
    a = prior.attitude
    table = {
        "k_roll": a.k_roll,
        "k_pitch": a.k_pitch,
        "tau_roll": a.tau_roll,
        "tau_pitch": a.tau_pitch,
        "delay": res.fit.delay,
        f"k_{res.axis}": res.fit.k,
        f"tau_{res.axis}": res.fit.tau,
    }
    try:
        from_table(AttitudeParams, table, f"identified {res.axis}")
    except ConfigError as exc:
        return (
            f"fitted k {res.fit.k:.4g}, tau {res.fit.tau:.4g} s, delay {res.fit.delay:.3g} s, "
            f"but {exc}"
        )
    return ""


def identify(opts: FitOptions, prior: VehicleParams) -> Identification:
    """Read, classify, fit and validate (module docstring). Raises for unreadable logs."""
    unknown = [p for p in opts.parts if p not in PARTS]
    if unknown:
        raise IdentifyError(f"unknown model part(s) {unknown}; allowed: {list(PARTS)}")
    if not opts.train:
        raise IdentifyError("no training logs")
    train = _load_all(opts.train, opts, "training")
    validate = _load_all(opts.validate, opts, "validation")
    not_identified: dict[str, str] = {}
    notes: list[str] = []
    attitude: dict[str, AttitudeResult] = {}
    for axis in ("roll", "pitch"):
        if axis not in opts.parts:
            continue
        tr = [f for f in train if axis in f.kinds]
        va = [f for f in validate if axis in f.kinds]
        if not tr:
            not_identified[axis] = _why_not(axis, train, "training")
            continue
        logger.info("%s: fitting first order plus delay on %d log(s)", axis, len(tr))
        try:
            res = fit_attitude_axis(axis, tr, va, dt=opts.dt, max_delay_s=opts.max_delay_s)
        except (FitError, FlightLogError) as exc:
            not_identified[axis] = f"fit failed: {exc}"
            continue
        attitude[axis] = res
        fv = "n/a" if res.fit_validation is None else f"{res.fit_validation:.1f} %"
        logger.info(
            "%s: k %.4f, tau %.4f s, delay %.3f s; fit %.1f %% train, %s validation",
            axis,
            res.fit.k,
            res.fit.tau,
            res.fit.delay,
            res.fit.fit_train,
            fv,
        )
        if not va:
            notes.append(f"{axis}: no validation log excites {axis}: validation fit not computed")
        if res.fit.delay_samples == round(opts.max_delay_s / opts.dt):
            notes.append(f"{axis}: the delay is at the search limit; raise --max-delay")
    thrust: ThrustResult | None = None
    if "thrust" in opts.parts:
        logger.info("thrust: fitting the thrust map")
        try:
            thrust, why = fit_thrust(train, validate, prior, form=opts.thrust_form)
        except FitError as exc:
            thrust, why = None, f"fit failed: {exc}"
        if thrust is None:
            not_identified["thrust"] = why
        else:
            if why:
                notes.append(f"thrust: {why}")
            if thrust.validation_kind is None:
                notes.append("thrust: no validation hover or thrust log: validation not computed")
    if thrust is not None:
        thrust, why = _thrust_in_range(thrust, prior)
        if thrust is None:
            not_identified["thrust"] = why
    for axis in list(attitude):
        why = _axis_in_range(attitude[axis], prior)
        if why:
            not_identified[axis] = why
            del attitude[axis]
    # the vehicle file: one delay for both axes
    copied: list[str] = []
    axes: dict[str, tuple[float, float]] = {}
    d_vehicle: int | None = None
    if attitude:
        d_vehicle = common_delay(attitude)
        for axis, res in attitude.items():
            if res.fit.delay_samples == d_vehicle:
                axes[axis] = (res.fit.k, res.fit.tau)
                continue
            tr = [f for f in train if axis in f.kinds]
            refit = fit_attitude_axis(
                axis, tr, (), dt=opts.dt, max_delay_s=opts.max_delay_s, delay_samples=d_vehicle
            )
            axes[axis] = (refit.fit.k, refit.fit.tau)
            notes.append(
                f"{axis}: its own best delay is {res.fit.delay:.3f} s, the vehicle file's common "
                f"delay {d_vehicle * opts.dt:.3f} s; k, tau refitted at it for the vehicle file: "
                f"k {refit.fit.k:.4f}, tau {refit.fit.tau:.4f} s (fit {refit.fit.fit_train:.1f} %)"
            )
    a = prior.attitude
    k_roll, tau_roll = axes.get("roll", (a.k_roll, a.tau_roll))
    k_pitch, tau_pitch = axes.get("pitch", (a.k_pitch, a.tau_pitch))
    for axis in ("roll", "pitch"):
        if axis not in axes:
            copied += [f"attitude.k_{axis}", f"attitude.tau_{axis}"]
    if d_vehicle is None:
        copied.append("attitude.delay")
    attitude_out = AttitudeParams(
        k_roll=k_roll,
        k_pitch=k_pitch,
        tau_roll=tau_roll,
        tau_pitch=tau_pitch,
        delay=a.delay if d_vehicle is None else round(d_vehicle * opts.dt, 12),
    )
    if thrust is not None:
        thrust_out = ThrustParams(
            a_T=thrust.map.a_T, b_T=thrust.map.b_T, T_h=thrust.map.T_h, U_ref=prior.thrust.U_ref
        )
        if thrust.b_T_from_prior:
            copied.append("thrust.b_T")
    else:
        thrust_out = prior.thrust
        copied += ["thrust.a_T", "thrust.b_T", "thrust.T_h"]
    copied += ["thrust.U_ref", "body.mass", "body.drag_kD", "body.radius"]
    vehicle = VehicleParams(attitude=attitude_out, thrust=thrust_out, body=prior.body)
    return Identification(
        options=opts,
        prior=prior,
        vehicle=vehicle,
        train=train,
        validate=validate,
        attitude=attitude,
        thrust=thrust,
        not_identified=not_identified,
        copied=tuple(copied),
        vehicle_delay_samples=d_vehicle,
        vehicle_axes=axes,
        notes=tuple(notes),
    )
