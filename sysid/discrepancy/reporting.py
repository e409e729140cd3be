"""The files of a diagnosis: ``report.json``, ``report.md`` (a one-line finding on top, tables)
and PNG plots (measured vs simulated vs extended, residual vs signature variable, residual
correlations with their confidence bands as MATLAB ``resid``, fit % before and after).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.telemetry.schemas import finite_or_null
from sysid.discrepancy.catalog import CATALOG
from sysid.discrepancy.diagnose import CHANNELS, Diagnosis, Finding
from sysid.discrepancy.model import acc_windows, simulate_attitude

UNITS = {
    "roll": "rad",
    "pitch": "rad",
    "acc_x": "m/s^2",
    "acc_y": "m/s^2",
    "acc_z": "m/s^2",
    "pos_x": "m",
    "pos_y": "m",
    "pos_z": "m",
}


def _fmt(v: float, digits: int = 4) -> str:
    if not math.isfinite(v):
        return "inf" if v > 0 else "-inf" if v < 0 else "nan"
    return f"{v:.{digits}g}"


def finding_line(f: Finding) -> str:
    """A finding in one line: name, axis, parameters with intervals, the validation gain."""
    parts = []
    for k, v in f.parameters.items():
        ci = f.ci.get(k)
        if ci is None:
            parts.append(f"{k} = {_fmt(v)}")
        else:
            parts.append(f"{k} = {_fmt(v)} [{_fmt(ci[0])}, {_fmt(ci[1])}]")
    axis = f" ({f.axis})" if f.axis else ""
    return (
        f"{f.effect}{axis}: {', '.join(parts)}; {f.channel} validation fit "
        f"{f.fit_before:.1f} % -> {f.fit_after:.1f} %"
    )


def _floors(d: Diagnosis) -> str:
    return ", ".join(
        f"{c} fit {k.fit:.1f} % (noise floor {k.fit_floor:.1f} %)" for c, k in d.checks.items()
    )


def summary_line(d: Diagnosis) -> str:
    """The one-line verdict on top of report.md (starts with the verdict's word)."""
    tested = len(CATALOG) - len(d.untestable)
    extra = f"; {len(d.untestable)} could not be tested" if d.untestable else ""
    if d.verdict == "untested":
        return "Untested: " + " | ".join(d.reason or ["no usable data"])
    if d.verdict == "none":
        return (
            "None: no discrepancy; every channel's residual is white, uncorrelated with its "
            f"input and at the noise floor ({_floors(d)}); {tested} causes tested{extra}."
        )
    if d.verdict == "unexplained":
        return (
            f"Unexplained: no catalogued cause passes the gates ({tested} tested{extra}), but "
            + " | ".join(d.reason)
        )
    top = d.findings[0]
    left = [c for c, k in d.checks.items() if not k.passed]
    residue = f"; residue left on {', '.join(left)}" if left else ""
    if d.verdict == "ambiguous":
        flights = [CATALOG[top.effect].separating_flight(r) for r in top.rivals]
        sep = "; ".join(f for f in flights if f)
        return (
            f"Ambiguous: {top.effect} or {' or '.join(top.rivals)} explain the data equally "
            f"well (best: {finding_line(top)}){residue}"
            + (f"; to separate them fly {sep}" if sep else "")
        )
    more = f" (+{len(d.findings) - 1} more)" if len(d.findings) > 1 else ""
    return f"Discrepancy: {finding_line(top)}{more}{residue}"


def report_dict(
    d: Diagnosis, inputs: Mapping[str, Sequence[str]], outputs: Mapping[str, str]
) -> dict[str, Any]:
    """The content of report.json."""
    findings = []
    for f in d.findings:
        findings.append(
            {
                "effect": f.effect,
                "axis": f.axis,
                "parameters": f.parameters,
                "ci": f.ci,
                "null": f.null,
                "fit_before": f.fit_before,
                "fit_after": f.fit_after,
                "channel": f.channel,
                "evidence": f.evidence,
                "ambiguous_with": list(f.rivals),
            }
        )
    gain = {
        s: {c: v["after"] - v["before"] for c, v in chans.items()} for s, chans in d.fit.items()
    }
    sel = d.selection
    out: dict[str, Any] = finite_or_null(
        {
            "verdict": d.verdict,
            "summary": summary_line(d),
            "findings": findings,
            "parameter_updates": d.parameter_updates,
            "ambiguous": [list(p) for p in d.ambiguous],
            "untestable": [{"effect": e, "reason": r} for e, r in d.untestable],
            "reason": d.reason,
            "checks": {
                c: {**dataclasses.asdict(k), "passed": k.passed} for c, k in d.checks.items()
            },
            "power": d.power,
            "timing_offset_within_resolution": d.timing_offset,
            "notes": d.notes,
            "fit": d.fit,
            "gain": gain,
            "regimes": d.regimes,
            "correlation": d.correlation,
            "screened_out": {} if sel is None else sel.screened_out,
            "base_refit": {}
            if sel is None
            else {g: {k: f.P[k] for k in f.free} for g, f in sel.base_refit.items()},
            "selection_log": d.log,
            "inputs": dict(inputs),
            "outputs": dict(outputs),
        }
    )
    return out


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def report_md(d: Diagnosis, rep: Mapping[str, Any], plots: Sequence[str]) -> str:
    """report.md: the one-line finding, then findings, fit, regimes, gates, untestable."""
    L = [f"**{summary_line(d)}**", "", "# Discrepancy analysis", ""]
    inp = rep["inputs"]
    L.append(
        f"Vehicle `{inp.get('vehicle', ['?'])[0]}`"
        + (f", emulator `{inp['emulator'][0]}`" if inp.get("emulator") else "")
        + f"; training {len(inp.get('train', []))} log(s), validation "
        f"{len(inp.get('validate', []))}, held out {len(inp.get('holdout', []))}."
    )
    L.append("")
    if d.findings:
        L.append("## Findings (strongest first)")
        L.append("")
        rows = []
        for f in d.findings:
            ev = f.evidence
            rows.append(
                [
                    f.effect,
                    f.axis or "",
                    ", ".join(f"{k} = {_fmt(v)}" for k, v in f.parameters.items()),
                    "; ".join(
                        f"[{_fmt(c[0])}, {_fmt(c[1])}]" for c in f.ci.values() if c is not None
                    ),
                    f.channel,
                    f"{f.fit_before:.1f} -> {f.fit_after:.1f}",
                    _fmt(float(ev.get("strength_bic", float("nan"))), 4),
                    ", ".join(f.rivals) or "-",
                ]
            )
        L += _table(
            [
                "effect",
                "axis",
                "parameters",
                "95 % CI",
                "channel",
                "validation fit %",
                "strength (BIC)",
                "ambiguous with",
            ],
            rows,
        )
        L.append("")
        for f in d.findings:
            L.append(f"- **{f.effect}**: {CATALOG[f.effect].explains}.")
            ev = f.evidence
            if "gates" in ev:
                g = ", ".join(f"{k} {'ok' if v else 'FAIL'}" for k, v in ev["gates"].items())
                L.append(
                    f"  Gates: {g}. Likelihood ratio {_fmt(ev['likelihood_ratio'])} (critical "
                    f"{_fmt(ev['likelihood_ratio_critical'])}, n_eff {_fmt(ev['n_eff'])} of "
                    f"{_fmt(ev['n'])}); validation gain {_fmt(ev['validation_gain'] or 0.0)} "
                    f"%-points (bootstrap sd {_fmt(ev['validation_gain_bootstrap_std'] or 0.0)}); "
                    f"signature ({ev['signature']}) chi2 {_fmt(ev['signature_stat_before'])} -> "
                    f"{_fmt(ev['signature_stat_after'])}."
                )
            if f.effect == "wind":
                L.append(
                    "  Hand it over to the GP disturbance map (companion gp): the radial-basis "
                    "map here only shows that a position-dependent force is there."
                )
        L.append("")
    if d.parameter_updates:
        L.append("## Parameter updates")
        L.append("")
        L += _table(
            ["file", "key", "old", "new", "effect"],
            [
                [u["file"], u["key"], _fmt(u["old"], 5), _fmt(u["new"], 5), u["effect"]]
                for u in d.parameter_updates
            ],
        )
        L.append("")
    if d.fit:
        L.append("## Fit % per channel (before: the simulation as given; after: extended)")
        L.append("")
        sets = list(d.fit)
        chans = [c for c in CHANNELS if any(c in d.fit[s] for s in sets)]
        rows = []
        for c in chans:
            row = [c]
            for s in sets:
                v = d.fit[s].get(c)
                row.append("-" if v is None else f"{v['before']:.1f} -> {v['after']:.1f}")
            rows.append(row)
        L += _table(["channel", *sets], rows)
        L.append("")
        L.append(
            "roll, pitch: free-run replay of the recorded commands; acc_*: mean acceleration "
            "over 0.1 s predicted from the measured state (one step); pos_*: displacement "
            "over 1 s predicted from the measured position and velocity with the simulated "
            "attitude (closed-loop data diverge in a free run)."
        )
        L.append("")
    if d.regimes:
        L.append("## Residual RMS by regime (validation logs, before -> after)")
        L.append("")
        for c, regs in d.regimes.items():
            L.append(f"### {c} [{UNITS[c]}]")
            L.append("")
            rows = []
            for rname, which in regs.items():
                b = which.get("before", [])
                a = which.get("after", [])
                cells = [
                    f"{_fmt(x['lo'], 3)}..{_fmt(x['hi'], 3)}: mean {_fmt(x['mean'], 2)}, rms "
                    f"{_fmt(x['rms'], 2)} -> {_fmt(y['rms'], 2)}"
                    for x, y in zip(b, a, strict=False)
                ]
                rows.append([rname, "<br>".join(cells)])
            L += _table(["regime", "bins (range: mean before, rms before -> after)"], rows)
            L.append("")
    if d.correlation:
        L.append("## Residual whiteness (validation logs)")
        L.append("")
        rows = []
        for c, e in d.correlation.items():
            band = e.get("band", float("nan"))

            def frac(key: str, entry: Mapping[str, Any] = e, b: float = band) -> str:
                v = entry.get(key)
                if v is None:
                    return "-"
                arr = np.abs(np.asarray(v[1:] if key.startswith("auto") else v))
                return f"{100.0 * float(np.mean(arr > b)):.0f} %"

            rows.append(
                [
                    c,
                    e["input"],
                    _fmt(band, 3),
                    frac("auto_before"),
                    frac("auto_after"),
                    frac("cross_before"),
                    frac("cross_after"),
                ]
            )
        L += _table(
            [
                "channel",
                "input",
                "99 % band",
                "autocorr outside (before)",
                "(after)",
                "cross-corr outside (before)",
                "(after)",
            ],
            rows,
        )
        L.append("")
    if d.checks:
        L.append("## Residual checks (validation logs, extended model)")
        L.append("")
        L.append(
            "White: autocorrelation within the band at lags 1-25 (acceleration: from lag 2, lag 1 "
            "down to -0.5); uncorrelated: cross-correlation with the input within the band at lags "
            "1-25, the input leading (lags <= 0 carry the controller's feedback of the measured "
            "noise; the band is the 99 % band, or the correlation whose explained part is below "
            "half a noise floor); at "
            "the floor: RMS within 1.41 noise floors (a model error no larger than the noise; "
            "the floor is estimated from the data)."
        )
        L.append("")
        rows = [
            [c, f"{k.rms:.3g}", f"{k.floor:.3g}", f"{k.fit:.1f} / {k.fit_floor:.1f}",
             f"{k.auto_max:.2f}", f"{k.cross_max:.2f}", f"{k.band:.2f}",
             "pass" if k.passed else "FAIL", "; ".join(k.signature) or "-"]
            for c, k in d.checks.items()
        ]  # fmt: skip
        L += _table(
            ["channel", "RMS", "noise floor", "fit / floor fit %", "max autocorr",
             "max cross-corr", "band", "checks", "signature left"],
            rows,
        )  # fmt: skip
        if d.timing_offset:
            L.append("")
            L.append(
                f"Checked with the delay moved by {1000 * d.timing_offset:+.1f} ms, within the "
                "commands' timing resolution (a constant timing offset of the logs)."
            )
        L.append("")
    if d.reason and d.verdict in ("unexplained", "untested"):
        L.append("## Why " + d.verdict)
        L.append("")
        L += [f"- {r}" for r in d.reason]
        L.append("")
    if d.ambiguous:
        L.append("## Ambiguous")
        L.append("")
        for one, other in d.ambiguous:
            flight = CATALOG[one].separating_flight(other)
            more = f" A flight that would: {flight}." if flight else ""
            L.append(f"- {one} / {other}: the data do not tell them apart.{more}")
        L.append("")
    if d.untestable:
        L.append("## Causes that could not be tested")
        L.append("")
        L += _table(["effect", "why"], [[e, r] for e, r in d.untestable])
        L.append("")
    if d.notes:
        L.append("## Notes")
        L.append("")
        L += [f"- {n}" for n in d.notes]
        L.append("")
    sel = d.selection
    if sel is not None and sel.screened_out:
        L.append("## Screened out (structural causes not needed beyond a base refit)")
        L.append("")
        L += [f"- {c}: {r}" for c, r in sel.screened_out.items()]
        L.append("")
    if plots:
        L.append("## Plots")
        L.append("")
        L += [f"![{p}]({p})" for p in plots]
        L.append("")
    return "\n".join(L)


# -- plots ----------------------------------------------------------------------------------------


def make_plots(d: Diagnosis, out: Path) -> list[str]:
    """Write the PNG plots; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names: list[str] = []
    ctx = d.ctx
    val = d.tracks.get("validate", [])
    if ctx is None or not val:
        return names
    P0, P1 = d.nominal, d.extended
    # fit % before / after
    if d.fit:
        fig, ax = plt.subplots(figsize=(8, 3.5))
        sets = [s for s in ("validate", "holdout") if s in d.fit]
        chans = [c for c in CHANNELS if c in d.fit.get("validate", {})]
        x = np.arange(len(chans))
        wdt = 0.8 / max(2 * len(sets), 1)
        for i, s in enumerate(sets):
            b = [d.fit[s].get(c, {}).get("before", np.nan) for c in chans]
            a = [d.fit[s].get(c, {}).get("after", np.nan) for c in chans]
            ax.bar(x + (2 * i) * wdt, b, wdt, label=f"{s}: as given")
            ax.bar(x + (2 * i + 1) * wdt, a, wdt, label=f"{s}: extended")
        ax.set_xticks(x + 0.4 - wdt / 2, chans)
        ax.set_ylabel("fit [%]")
        ax.set_ylim(min(0.0, ax.get_ylim()[0]), 100)
        ax.legend(fontsize=7)
        ax.set_title("fit % per channel")
        fig.tight_layout()
        fig.savefig(out / "fit.png", dpi=110)
        plt.close(fig)
        names.append("fit.png")
    tr = max(val, key=lambda t: t.duration)
    shown = {f.channel for f in d.findings} or {"roll", "acc_z"}
    for ch_group in sorted(shown):
        chans = [c for c in ch_group.split("+") if c in CHANNELS]
        if chans == ["attitude"]:
            chans = ["roll", "pitch"]
        fig, axes = plt.subplots(len(chans), 1, figsize=(9, 2.6 * len(chans)), squeeze=False)
        for ax, c in zip(axes[:, 0], chans, strict=True):
            if c in ("roll", "pitch"):
                if c not in tr.measured:
                    continue
                s0 = simulate_attitude(tr, P0)[c]
                s1 = simulate_attitude(tr, P1)[c]
                t = tr.t - tr.t[0]
                m = tr.att_mask
                sl = np.flatnonzero(m)[: int(15.0 / tr.h)]
                ax.plot(t[sl], tr.cols[c][sl], "k.", ms=2, label="measured")
                ax.plot(t[sl], s0[sl], "C0-", lw=1, label="simulated (as given)")
                ax.plot(t[sl], s1[sl], "C3--", lw=1, label="extended")
            else:
                if not len(tr.win_start):
                    continue
                i = ("acc_x", "acc_y", "acc_z").index(c)
                meas, p0 = acc_windows(tr, P0, ctx)
                _, p1 = acc_windows(tr, P1, ctx)
                t = tr.t[tr.win_start] - tr.t[0]
                k = min(len(t), int(30.0 / (tr.h * tr.window)))
                ax.plot(t[:k], meas[:k, i], "k.", ms=3, label="measured")
                ax.plot(t[:k], p0[:k, i], "C0-", lw=1, label="simulated (as given)")
                ax.plot(t[:k], p1[:k, i], "C3--", lw=1, label="extended")
            ax.set_ylabel(f"{c} [{UNITS[c]}]")
            ax.legend(fontsize=7, loc="upper right")
        axes[-1, 0].set_xlabel(f"time [s] ({tr.name})")
        fig.tight_layout()
        fname = f"replay_{ch_group.replace('+', '_')}.png"
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
        names.append(fname)
    sel = d.selection
    if sel is not None:
        for f in d.findings:
            names += _signature_plot(d, f, out, plt)
    for c, e in d.correlation.items():
        if "auto_before" not in e:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(9, 3))
        band = e["band"]
        lags = np.asarray(e["lags"])
        axes[0].plot(lags, e["auto_before"], "C0o-", ms=3, label="as given")
        if "auto_after" in e:
            axes[0].plot(lags, e["auto_after"], "C3s--", ms=3, label="extended")
        axes[0].axhspan(-band, band, color="0.85")
        axes[0].set_title(f"{c}: residual autocorrelation")
        axes[0].set_xlabel("lag [samples]")
        xl = np.asarray(e["cross_lags"])
        axes[1].plot(xl, e["cross_before"], "C0o-", ms=3, label="as given")
        if "cross_after" in e:
            axes[1].plot(xl, e["cross_after"], "C3s--", ms=3, label="extended")
        axes[1].axhspan(-band, band, color="0.85")
        axes[1].set_title(f"{c}: cross-correlation with {e['input']}")
        axes[1].set_xlabel("lag [samples]")
        axes[1].legend(fontsize=7)
        fig.tight_layout()
        fname = f"correlation_{c}.png"
        fig.savefig(out / fname, dpi=110)
        plt.close(fig)
        names.append(fname)
    return names


def _signature_plot(d: Diagnosis, f: Finding, out: Path, plt: Any) -> list[str]:
    """Residual (as given and extended) binned against the cause's signature variable."""
    sl = d.selector
    if sl is None:
        return []
    val = d.tracks.get("validate", [])
    try:
        e0, x0, _ = sl.signature_samples(f.effect, d.nominal, val)
        e1, x1, _ = sl.signature_samples(f.effect, d.extended, val)
    except (KeyError, ValueError):
        return []
    if not e0:
        return []
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for es, xs, style, lab in ((e0, x0, "C0o-", "as given"), (e1, x1, "C3s--", "extended")):
        e = np.concatenate(es)
        x = np.concatenate(xs)
        if float(np.ptp(x)) == 0.0:
            x = np.concatenate([np.arange(len(p), dtype=float) for p in es])
        edges = np.unique(np.quantile(x, np.linspace(0, 1, 13)))
        idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        xm = [float(np.mean(x[idx == b])) for b in range(len(edges) - 1) if np.any(idx == b)]
        em = [float(np.mean(e[idx == b])) for b in range(len(edges) - 1) if np.any(idx == b)]
        ax.plot(xm, em, style, ms=4, label=lab)
    ax.axhline(0.0, color="0.5", lw=0.8)
    sig = CATALOG[f.effect].signature
    ax.set_xlabel(sig)
    ax.set_ylabel(f"residual, {f.channel}")
    ax.set_title(f"{f.effect}: residual vs {sig} (validation, binned means)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    name = f"signature_{f.effect}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return [name]


def write_report(
    d: Diagnosis,
    out: Path,
    inputs: Mapping[str, Sequence[str]],
    outputs: Mapping[str, str],
    plots: bool = True,
) -> dict[str, Path]:
    """Write report.json, report.md and the plots into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    names = make_plots(d, out) if plots else []
    rep = report_dict(d, inputs, {**outputs, "plots": ", ".join(names)})
    (out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    (out / "report.md").write_text(report_md(d, rep, names))
    return {"json": out / "report.json", "md": out / "report.md"}
