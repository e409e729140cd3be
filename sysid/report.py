"""What ``sysid fit`` writes: the identified vehicle file, ``fit.json``, ``report.md``, plots.

- :func:`vehicle_toml`: the identified vehicle in the schema of ``config/vehicle/*.toml``
  (DESIGN.md); every value says in a comment whether it was identified (with its interval and
  fit) or copied from the prior vehicle file, and why;
- :func:`fit_json`: the machine-readable result (``attitude.roll|pitch.{k, tau, delay, k_ci,
  tau_ci, delay_ci, fit_train, fit_validation}``, ``thrust.{a_T, b_T, T_h, fit_train,
  fit_validation}`` with ``thrust.no_voltage``, fits in percent; non-finite numbers as null);
- :func:`table_1_1`, :func:`table_1_3`: markdown tables in the thesis' layout, next to the
  thesis' numbers (:data:`THESIS_TABLE_1_1`, :data:`THESIS_TABLE_1_3`) and, when given, the
  emulator truth;
- :func:`plot_all`: PNG figures of measured vs model, training and validation, as the thesis'
  figures 1-2 to 1-6 (matplotlib figures made without pyplot, so no backend or global state
  is touched);
- :func:`write_outputs`: all of them into one folder.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import ConfigError, load_vehicle
from sysid.fit import ThrustMapFit
from sysid.identify import AttitudeResult, FlightData, Identification, ThrustResult, Trace

THESIS_TABLE_1_1: dict[str, float] = {
    "k_roll": 0.954,
    "k_pitch": 0.950,
    "tau_roll": 0.065,
    "tau_pitch": 0.074,
    "delay": 0.08,
    "a_T": 0.0329,
    "b_T": -0.0456,
    "T_h": 0.2911,
}
"""Thesis Table 1-1 (identified in simulation). The delay is the text's 0.08 s (4 samples at
50 Hz); the table prints 0.1, the real drone's value (SEED_NOTES.md)."""

THESIS_TABLE_1_3: dict[str, tuple[float, float]] = {
    "Roll sim": (95.12, 91.16),
    "Roll real": (95.89, 92.37),
    "Pitch real": (95.76, 87.08),
    "Thrust sim": (84.59, 57.86),
    "Thrust real": (65.85, 10.82),
}
"""Thesis Table 1-3: fit [%] (training, validation)."""

PARAMS: tuple[tuple[str, str, str], ...] = (
    ("k_roll", "k_phi", "-"),
    ("k_pitch", "k_theta", "-"),
    ("tau_roll", "tau_phi", "s"),
    ("tau_pitch", "tau_theta", "s"),
    ("delay", "beta", "s"),
    ("a_T", "a_T", "1/(m/s^2)"),
    ("b_T", "b_T", "1/V"),
    ("T_h", "T_h", "-"),
)
"""(vehicle-file key, thesis symbol, unit) in the order of Table 1-1."""

TOLERANCES: dict[str, tuple[float, str]] = {
    "k_roll": (0.02, "rel"),
    "k_pitch": (0.02, "rel"),
    "tau_roll": (0.10, "rel"),
    "tau_pitch": (0.10, "rel"),
    "delay": (1.0, "samples"),
    "a_T": (0.05, "rel"),
    "b_T": (0.05, "rel"),
    "T_h": (0.05, "rel"),
}
"""The issue's check on emulator data with known truth: k within 2 %, tau within 10 %, the
delay within one sample, a_T, b_T, T_h within 5 %."""


def within_tolerance(key: str, value: float, truth: float, dt: float) -> bool:
    """Whether ``value`` meets :data:`TOLERANCES` for ``key`` against ``truth``."""
    tol, kind = TOLERANCES[key]
    if kind == "samples":
        return abs(value - truth) <= tol * dt + 1e-9
    return abs(value - truth) <= tol * abs(truth)


def _num(v: float | None) -> float | None:
    if v is None or not math.isfinite(v):
        return None
    return float(v)


def _pair(p: tuple[float, float] | None) -> list[float | None] | None:
    return None if p is None else [_num(p[0]), _num(p[1])]


def read_truth(path: Path) -> dict[str, float]:
    """The attitude and thrust truth of an emulator file (TOML ``[attitude]``, ``[thrust]``)."""
    with path.open("rb") as fh:
        doc = tomllib.load(fh)
    out: dict[str, float] = {}
    for section, keys in (
        ("attitude", ("k_roll", "k_pitch", "tau_roll", "tau_pitch", "delay")),
        ("thrust", ("a_T", "b_T", "T_h", "U_ref")),
    ):
        table = doc.get(section)
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: no [{section}] table")
        for k in keys:
            v = table.get(k)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ConfigError(f"{path}: {section}.{k} = {v!r}: expected a number")
            out[k] = float(v)
    return out


# -- values ---------------------------------------------------------------------------------------


def identified_values(ident: Identification) -> dict[str, float | None]:
    """Each Table 1-1 parameter as identified (each axis' own best fit), None if not."""
    out: dict[str, float | None] = dict.fromkeys(THESIS_TABLE_1_1)
    for axis, res in ident.attitude.items():
        out[f"k_{axis}"] = res.fit.k
        out[f"tau_{axis}"] = res.fit.tau
    if ident.vehicle_delay_samples is not None:
        out["delay"] = ident.vehicle.attitude.delay
    if ident.thrust is not None:
        m = ident.thrust.map
        out["a_T"], out["T_h"] = m.a_T, m.T_h
        out["b_T"] = None if ident.thrust.b_T_from_prior else m.b_T
    return out


def _ci(ident: Identification, key: str) -> tuple[float, float] | None:
    for axis, res in ident.attitude.items():
        if key == f"k_{axis}":
            return res.fit.k_ci
        if key == f"tau_{axis}":
            return res.fit.tau_ci
    if key == "delay" and ident.attitude:
        los = [r.fit.delay_ci[0] for r in ident.attitude.values()]
        his = [r.fit.delay_ci[1] for r in ident.attitude.values()]
        return min(los), max(his)
    if ident.thrust is not None:
        m = ident.thrust.map
        return {"a_T": m.a_T_ci, "b_T": m.b_T_ci, "T_h": m.T_h_ci}.get(key)
    return None


# -- vehicle.toml ---------------------------------------------------------------------------------


def _fmt(v: float) -> str:
    s = f"{v:.6g}"
    return s if any(c in s for c in ".en") else s + ".0"


def vehicle_toml(ident: Identification, prior_path: Path) -> str:
    """The identified vehicle file (DESIGN.md schema) with a provenance comment per value."""
    v, p = ident.vehicle, ident.prior
    copied = set(ident.copied)
    src = str(prior_path)

    def why_copied(key: str) -> str:
        part = key.split(".")[1]
        axis = "roll" if part.endswith("roll") else "pitch" if part.endswith("pitch") else None
        if axis is not None and axis in ident.not_identified:
            return f"copied from the prior: {axis} not identified"
        if key == "attitude.delay":
            return "copied from the prior: no attitude axis identified"
        if key.startswith("thrust.") and "thrust" in ident.not_identified:
            return "copied from the prior: thrust map not identified"
        if key == "thrust.b_T" and ident.thrust is not None:
            return "copied from the prior: " + ident.thrust.b_T_note
        if key == "thrust.U_ref":
            return "copied from the prior: the map's reference voltage"
        return "copied from the prior: not identified by sysid"

    def att(key: str) -> str:
        part = key.split(".")[1]
        if key in copied:
            return why_copied(key)
        if part == "delay":
            d = ident.vehicle_delay_samples or 0
            axes = ", ".join(ident.attitude)
            return f"identified ({axes}): {d} samples of {ident.options.dt:g} s"
        axis = "roll" if part.endswith("roll") else "pitch"
        res = ident.attitude[axis]
        own = res.fit.k if part.startswith("k_") else res.fit.tau
        val = getattr(v.attitude, part)
        lo, hi = res.fit.k_ci if part.startswith("k_") else res.fit.tau_ci
        extra = "" if math.isclose(val, own) else f"; own best fit {own:.6g} at its own delay"
        return (
            f"identified: 95% CI {lo:.5g}..{hi:.5g}, fit {res.fit.fit_train:.1f} % train"
            + ("" if res.fit_validation is None else f", {res.fit_validation:.1f} % validation")
            + extra
        )

    def thr(key: str) -> str:
        if key in copied:
            return why_copied(key)
        t = ident.thrust
        assert t is not None
        part = key.split(".")[1]
        ci = {"a_T": t.map.a_T_ci, "b_T": t.map.b_T_ci, "T_h": t.map.T_h_ci}[part]
        ci_s = "" if ci is None else f", 95% CI {ci[0]:.5g}..{ci[1]:.5g}"
        where = (
            f"hover with weights ({t.form} form)" if t.source == "hover" else "thrust from motion"
        )
        return f"identified from {where}{ci_s}"

    now = dt.datetime.now().astimezone().isoformat(timespec="seconds")
    lines = [
        f"# Identified by `sysid fit` ({now}) from {len(ident.train)} training log(s) on a "
        f"{ident.options.dt:g} s grid;",
        "# see fit.json and report.md beside this file. Values marked 'copied' were not",
        f"# identified: they are those of the prior vehicle file {src}.",
        "",
        "[attitude]          # first order plus delay, per axis (eq. 1-9)",
    ]
    for name in ("k_roll", "k_pitch", "tau_roll", "tau_pitch", "delay"):
        lines.append(
            f"{name} = {_fmt(getattr(v.attitude, name))}".ljust(24) + f"# {att('attitude.' + name)}"
        )
    lines += ["", "[thrust]            # T_c = a_T*T_d + b_T*(U - U_ref) + T_h   (eq. 1-11)"]
    for name in ("a_T", "b_T", "T_h", "U_ref"):
        lines.append(
            f"{name} = {_fmt(getattr(v.thrust, name))}".ljust(24) + f"# {thr('thrust.' + name)}"
        )
    lines += ["", "[body]              # not identified by sysid: copied from the prior"]
    for name in ("mass", "drag_kD", "radius"):
        lines.append(f"{name} = {_fmt(getattr(p.body, name))}".ljust(24) + f"# copied from {src}")
    return "\n".join(lines) + "\n"


# -- fit.json -------------------------------------------------------------------------------------


def _log_entry(f: FlightData) -> dict[str, Any]:
    return {
        "path": str(f.path),
        "used_for": list(f.kinds),
        "reason": f.reason,
        "rows": len(f.log),
        "duration_s": _num(f.log.duration),
        "excitation": {k: _num(v) for k, v in f.excitation.items()},
        "metadata": dict(f.metadata),
        "repairs": f.report.summary() if f.report.repaired else None,
    }


def _attitude_json(res: AttitudeResult, vehicle_kt: tuple[float, float]) -> dict[str, Any]:
    f = res.fit
    return {
        "k": _num(f.k),
        "tau": _num(f.tau),
        "delay": _num(f.delay),
        "delay_samples": f.delay_samples,
        "k_ci": _pair(f.k_ci),
        "tau_ci": _pair(f.tau_ci),
        "delay_ci": _pair(f.delay_ci),
        "confidence": f.confidence,
        "fit_train": _num(f.fit_train),
        "fit_validation": _num(res.fit_validation),
        "n_train": f.n,
        "train_logs": [{"path": t.path, "fit": _num(t.fit)} for t in res.train],
        "validation_logs": [{"path": t.path, "fit": _num(t.fit)} for t in res.validation],
        "vehicle_k": _num(vehicle_kt[0]),
        "vehicle_tau": _num(vehicle_kt[1]),
    }


def _map_json(m: ThrustMapFit) -> dict[str, Any]:
    return {
        "a_T": _num(m.a_T),
        "b_T": _num(m.b_T),
        "T_h": _num(m.T_h),
        "U_ref": m.U_ref,
        "a_T_ci": _pair(m.a_T_ci),
        "b_T_ci": _pair(m.b_T_ci),
        "T_h_ci": _pair(m.T_h_ci),
        "with_voltage": m.with_voltage,
        "fit_train": _num(m.fit_train),
        "rmse_train": _num(m.rmse),
        "n": m.n,
    }


def _thrust_json(t: ThrustResult) -> dict[str, Any]:
    out = _map_json(t.map)
    no_v = _map_json(t.no_voltage)
    no_v["fit_validation"] = _num(t.fit_validation_no_voltage)
    out.update(
        {
            "source": t.source,
            "form": t.form,
            "b_T_note": t.b_T_note,
            "b_T_from_prior": t.b_T_from_prior,
            "fit_validation": _num(t.fit_validation),
            "rmse_validation": _num(t.rmse_validation),
            "validation_kind": t.validation_kind,
            "fit_validation_other": {k: _num(v) for k, v in t.fit_validation_other.items()},
            "no_voltage": no_v,
            "from_motion": None if t.from_motion is None else _map_json(t.from_motion),
            "motion_free_b_T": None if t.motion_free is None else _map_json(t.motion_free),
            "train_logs": [
                {"path": x.path, "group": x.group, "fit": _num(x.fit), "samples": int(x.y.size)}
                for x in t.train
            ],
            "validation_logs": [
                {"path": x.path, "group": x.group, "fit": _num(x.fit), "samples": int(x.y.size)}
                for x in t.validation
            ],
        }
    )
    return out


def fit_json(
    ident: Identification,
    prior_path: Path,
    truth: Mapping[str, float] | None = None,
    timings: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """The machine-readable result (module docstring)."""
    att: dict[str, Any] = {}
    for axis in ("roll", "pitch"):
        res = ident.attitude.get(axis)
        att[axis] = None if res is None else _attitude_json(res, ident.vehicle_axes[axis])
    out: dict[str, Any] = {
        "format": "windnav-sysid-fit/1",
        "created": dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "grid_dt_s": ident.options.dt,
        "max_delay_s": ident.options.max_delay_s,
        "thrust_form": ident.options.thrust_form,
        "vehicle_prior": str(prior_path),
        "vehicle_out": "vehicle.toml",
        "logs": {
            "train": [_log_entry(f) for f in ident.train],
            "validate": [_log_entry(f) for f in ident.validate],
        },
        "attitude": att,
        "vehicle_delay": _num(ident.vehicle.attitude.delay),
        "thrust": None if ident.thrust is None else _thrust_json(ident.thrust),
        "not_identified": dict(ident.not_identified),
        "copied_from_prior": list(ident.copied),
        "notes": list(ident.notes),
    }
    if truth is not None:
        out["truth"] = dict(truth)
    if timings is not None:
        out["timings_s"] = {k: _num(v) for k, v in timings.items()}
    return out


# -- tables ---------------------------------------------------------------------------------------


def _cell(v: float | None, digits: int = 4) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}g}"


def _pct(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.2f}"


def table_1_1(ident: Identification, truth: Mapping[str, float] | None = None) -> str:
    """Identified parameters (each axis' own fit) next to the prior, the thesis, the truth."""
    values = identified_values(ident)
    head = "| parameter | identified | 95 % CI | prior (--vehicle) | thesis Table 1-1 |"
    rule = "|---|---|---|---|---|"
    if truth is not None:
        head += " truth | error vs truth | issue check |"
        rule += "---|---|---|"
    rows = [head, rule]
    prior = {
        **{k: getattr(ident.prior.attitude, k) for k in THESIS_TABLE_1_1 if k[0] in "kt"},
        "delay": ident.prior.attitude.delay,
        "a_T": ident.prior.thrust.a_T,
        "b_T": ident.prior.thrust.b_T,
        "T_h": ident.prior.thrust.T_h,
    }
    for key, sym, unit in PARAMS:
        v = values[key]
        ci = _ci(ident, key) if v is not None else None
        ci_s = "-" if ci is None else f"{ci[0]:.5g} .. {ci[1]:.5g}"
        row = (
            f"| {sym} [{unit}] | {_cell(v, 5)} | {ci_s} | {_cell(prior[key])} | "
            f"{_cell(THESIS_TABLE_1_1[key])} |"
        )
        if truth is not None:
            tv = truth.get(key)
            tol, kind = TOLERANCES[key]
            tol_s = f"{tol:g} sample" if kind == "samples" else f"{100 * tol:g} %"
            if tv is None:  # e.g. PX4 SIH: its attitude loop has no first-order truth
                err, check = "-", "no truth of this form"
            elif v is None:
                err, check = "-", "not identified"
            elif tv == 0.0:  # a relative error is undefined (PX4 SIH: b_T = T_h = 0)
                err, check = f"{v - tv:+.5f} (absolute)", "-"
            else:
                if key == "delay":
                    err = f"{(v - tv) / ident.options.dt:+.0f} samples"
                else:
                    err = f"{100.0 * (v - tv) / abs(tv):+.2f} %"
                ok = within_tolerance(key, v, tv, ident.options.dt)
                check = f"{'ok' if ok else 'MISS'} (+-{tol_s})"
            row += f" {_cell(tv)} | {err} | {check} |"
        rows.append(row)
    return "\n".join(rows)


def table_1_3(ident: Identification) -> str:
    """Fit [%] (training, validation) of roll, pitch, thrust next to the thesis' Table 1-3."""
    ours: dict[str, tuple[float | None, float | None]] = {}
    for axis in ("roll", "pitch"):
        res = ident.attitude.get(axis)
        ours[axis.capitalize()] = (
            (res.fit.fit_train, res.fit_validation) if res is not None else (None, None)
        )
    t = ident.thrust
    ours["Thrust"] = (t.map.fit_train, t.fit_validation) if t is not None else (None, None)
    cols = list(ours)
    thesis = list(THESIS_TABLE_1_3)
    head = "| | " + " | ".join(f"{c} (here)" for c in cols) + " | "
    head += " | ".join(f"thesis: {c}" for c in thesis) + " |"
    rule = "|---" * (1 + len(cols) + len(thesis)) + "|"
    rows = [head, rule]
    for i, name in enumerate(("training", "validation")):
        cells = [_pct(ours[c][i]) for c in cols] + [_pct(THESIS_TABLE_1_3[c][i]) for c in thesis]
        rows.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


# -- plots ----------------------------------------------------------------------------------------

MAX_PANELS = 4
MAX_POINTS = 20000


def _figure(rows: int, width: float = 9.0, height: float = 2.6) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, max(height * rows, 3.0)), layout="constrained")


def plot_attitude(traces: Sequence[Trace], axis: str, which: str, path: Path) -> bool:
    """Measured vs model angle [deg] per log (at most :data:`MAX_PANELS`); False if none."""
    if not traces:
        return False
    shown = traces[:MAX_PANELS]
    fig = _figure(len(shown))
    axs = fig.subplots(len(shown), 1, squeeze=False)[:, 0]
    for ax, tr in zip(axs, shown, strict=True):
        t = tr.t - tr.t[0]
        ax.step(t, np.degrees(tr.u), where="post", color="0.6", lw=0.8, label="command")
        ax.plot(t, np.degrees(tr.y), color="C0", lw=1.0, label="measured")
        ax.plot(t, np.degrees(tr.yhat), color="C1", lw=1.0, ls="--", label="model")
        ax.set_ylabel(f"{axis} [deg]")
        ax.set_title(f"{Path(tr.path).name}: fit {tr.fit:.1f} %", fontsize=9)
        ax.grid(alpha=0.3)
    axs[0].legend(loc="upper right", fontsize=8, ncols=3)
    axs[-1].set_xlabel("time since the start of the airborne span [s]")
    more = f" (first {MAX_PANELS} of {len(traces)} logs)" if len(traces) > MAX_PANELS else ""
    fig.suptitle(f"{axis}: measured vs first order plus delay, {which}{more}")
    fig.savefig(path, dpi=110)
    return True


def plot_thrust(traces: Sequence[Trace], which: str, path: Path) -> bool:
    """Measured vs predicted ``T_c`` over the used samples of all logs, end to end."""
    if not traces:
        return False
    fig = _figure(2, height=2.8)
    ax, axr = fig.subplots(2, 1, sharex=True)
    offset = 0.0
    n_all = sum(tr.y.size for tr in traces)
    step = max(1, n_all // MAX_POINTS)
    for i, tr in enumerate(traces):
        x = offset + (tr.t - tr.t[0])
        sl = slice(None, None, step)
        ax.plot(x[sl], tr.y[sl], color="C0", lw=0.6, label="measured" if i == 0 else None)
        ax.plot(x[sl], tr.yhat[sl], color="C1", lw=1.0, label="model" if i == 0 else None)
        axr.plot(x[sl], (tr.y - tr.yhat)[sl], color="C2", lw=0.6)
        label = tr.group or Path(tr.path).stem
        ax.annotate(
            label,
            (x[0], 1.0),
            xycoords=("data", "axes fraction"),
            fontsize=7,
            rotation=90,
            va="top",
        )
        offset = float(x[-1]) + 5.0
        ax.axvline(offset - 2.5, color="0.8", lw=0.6)
    ax.set_ylabel("T_c [-]")
    axr.set_ylabel("measured - model")
    axr.set_xlabel("time over the used samples, logs end to end [s]")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    axr.grid(alpha=0.3)
    fits = [tr.fit for tr in traces if math.isfinite(tr.fit)]
    fig.suptitle(
        f"thrust map, {which}: {len(traces)} log(s)"
        + (f", per-log fit {min(fits):.1f}..{max(fits):.1f} %" if fits else "")
    )
    fig.savefig(path, dpi=110)
    return True


def plot_thrust_map(t: ThrustResult, path: Path) -> None:
    """``T_c - b_T (U - U_ref)`` against ``T_d`` with the identified line."""
    s, m = t.samples, t.map
    step = max(1, len(s) // MAX_POINTS)
    fig = _figure(1, width=6.5, height=4.5)
    ax = fig.subplots()
    adj = s.T_c - m.b_T * (s.U - m.U_ref)
    sc = ax.scatter(s.T_d[::step], adj[::step], c=s.U[::step], s=3, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="U [V]")
    xs = np.linspace(float(s.T_d.min()), float(s.T_d.max()), 50)
    ax.plot(xs, m.a_T * xs + m.T_h, color="C3", label=f"a_T {m.a_T:.4g}, T_h {m.T_h:.4g}")
    ax.set_xlabel("T_d [m/s^2]")
    ax.set_ylabel(f"T_c - b_T (U - {m.U_ref:g} V)   (b_T = {m.b_T:.4g} /V)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(f"thrust map from {t.source} ({t.form}), training samples", fontsize=10)
    fig.savefig(path, dpi=110)


def plot_all(ident: Identification, out: Path) -> list[str]:
    """Every figure into ``out``; returns the file names written."""
    names: list[str] = []
    for axis, res in ident.attitude.items():
        for which, traces in (("training", res.train), ("validation", res.validation)):
            name = f"attitude_{axis}_{'train' if which == 'training' else 'validation'}.png"
            if plot_attitude(traces, axis, which, out / name):
                names.append(name)
    t = ident.thrust
    if t is not None:
        if plot_thrust(t.train, "training", out / "thrust_train.png"):
            names.append("thrust_train.png")
        which = f"validation ({t.validation_kind})"
        if plot_thrust(t.validation, which, out / "thrust_validation.png"):
            names.append("thrust_validation.png")
        plot_thrust_map(t, out / "thrust_map.png")
        names.append("thrust_map.png")
    return names


# -- report.md ------------------------------------------------------------------------------------


def _logs_table(flights: Sequence[FlightData], which: str) -> list[str]:
    rows = []
    for f in flights:
        rep = "repaired: " + f.report.summary() if f.report.repaired else "-"
        rows.append(
            f"| {which} | `{f.path.name}` | {', '.join(f.kinds) or 'not used'} | {f.reason} | "
            f"{f.log.duration:.1f} s | {rep} |"
        )
    return rows


def report_md(
    ident: Identification,
    prior_path: Path,
    figures: Sequence[str],
    truth: Mapping[str, float] | None = None,
    title: str = "System identification",
) -> str:
    """The markdown report (tables, thrust details, logs, notes, figures)."""
    o = ident.options
    lines = [
        f"# {title}",
        "",
        f"Prior vehicle `{prior_path}`; {len(ident.train)} training and {len(ident.validate)} "
        f"validation log(s) on a {o.dt:g} s grid; delays searched 0..{o.max_delay_s:g} s; "
        f"hover thrust form `{o.thrust_form}`. Fit = (1 - NRMSE) x 100 % as MATLAB `compare` "
        "(over several logs: pooled, each log about its own mean).",
        "",
        "## Identified parameters (layout of thesis Table 1-1)",
        "",
        table_1_1(ident, truth),
        "",
        "Roll and pitch values are each axis' own best fit; the vehicle file has one delay for "
        f"both axes ({ident.vehicle.attitude.delay:g} s). Intervals are 95 % under a "
        "white-noise assumption (optimistic on coloured residuals).",
        "",
        "## Goodness of fit (layout of thesis Table 1-3), %",
        "",
        table_1_3(ident),
        "",
    ]
    t = ident.thrust
    if t is not None:
        nv = t.no_voltage
        lines += [
            "## Thrust map",
            "",
            f"- source: **{t.source}**"
            + (f" (hover with weights, `{t.form}` form)" if t.source == "hover" else "")
            + f", {t.map.n} samples; b_T {t.b_T_note}.",
            f"- map: T_c = {t.map.a_T:.5g} T_d {t.map.b_T:+.5g} (U - {t.map.U_ref:g}) "
            f"{t.map.T_h:+.5g}; RMSE {t.map.rmse:.4f} train"
            + ("" if t.rmse_validation is None else f", {t.rmse_validation:.4f} validation")
            + f" (validation on the {t.validation_kind or 'no'} logs).",
            f"- without the voltage term: T_c = {nv.a_T:.5g} T_d {nv.T_h:+.5g}; fit "
            f"{_pct(nv.fit_train)} % train, {_pct(t.fit_validation_no_voltage)} % validation.",
        ]
        if t.from_motion is not None:
            fm = t.from_motion
            lines.append(
                f"- thrust block wave (b_T held at {fm.b_T:.4g}): a_T {fm.a_T:.5g}, T_h "
                f"{fm.T_h:.5g}, fit {_pct(fm.fit_train)} %."
            )
        if t.motion_free is not None:
            mf = t.motion_free
            lines.append(
                f"- thrust block wave with a free b_T (diagnostic, confounded with the sag): "
                f"a_T {mf.a_T:.5g}, b_T {mf.b_T:.4g}, T_h {mf.T_h:.5g}, fit {_pct(mf.fit_train)} %."
            )
        for kind, v in t.fit_validation_other.items():
            lines.append(f"- the map on the validation {kind} logs: fit {_pct(v)} %.")
        lines.append("")
    if ident.not_identified:
        lines += ["## Not identified", ""]
        for part, why in ident.not_identified.items():
            lines.append(f"- **{part}**: {why}")
        lines.append("")
    if ident.notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in ident.notes] + [""]
    lines += [
        "## Logs",
        "",
        "| set | file | used for | why | log duration | repairs |",
        "|---|---|---|---|---|---|",
        *_logs_table(ident.train, "training"),
        *_logs_table(ident.validate, "validation"),
        "",
        "## Figures",
        "",
    ]
    lines += [f"![{name}]({name})" for name in figures] or ["(none)"]
    return "\n".join(lines) + "\n"


def write_outputs(
    ident: Identification,
    out: Path,
    prior_path: Path,
    *,
    truth: Mapping[str, float] | None = None,
    title: str = "System identification",
    timings: Mapping[str, float] | None = None,
) -> dict[str, Path]:
    """Write ``vehicle.toml``, ``fit.json``, ``report.md`` and the figures into ``out``.

    The vehicle file is read back with the strict loader: an identified value outside the
    schema's range is a :class:`~companion.config.ConfigError` naming it.
    """
    out.mkdir(parents=True, exist_ok=True)
    vehicle_path = out / "vehicle.toml"
    staged = out / "vehicle.toml.new"
    staged.write_text(vehicle_toml(ident, prior_path))
    try:
        load_vehicle(staged)
    except ConfigError as exc:  # identify() keeps values in range: a bug if this happens
        staged.unlink()
        raise ConfigError(f"the identified vehicle does not load: {exc}") from None
    staged.replace(vehicle_path)
    figures = plot_all(ident, out)
    fit_path = out / "fit.json"
    fit_path.write_text(
        json.dumps(fit_json(ident, prior_path, truth, timings), indent=2, allow_nan=False) + "\n"
    )
    report_path = out / "report.md"
    report_path.write_text(report_md(ident, prior_path, figures, truth, title))
    return {"vehicle": vehicle_path, "fit": fit_path, "report": report_path}
