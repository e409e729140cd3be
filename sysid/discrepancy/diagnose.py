"""``diagnose``: replay measured flights through the simulation, show where it goes wrong, name
the cause, extend the model and measure the gain.

Inputs: the vehicle file (the base parameters), optionally an emulator file (its effects are
part of the simulation under test), training logs (fits), validation logs (gates) and held-out
logs (only the final fit %: selection never sees them). Output: a :class:`Diagnosis`, written by
:mod:`.reporting` and :mod:`.extend`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy import stats
from scipy.optimize import minimize_scalar

from companion.config import VehicleParams
from sim_autopilot.config import EffectsConfig, EmulatorConfig
from sysid.discrepancy.catalog import CATALOG, CAUSE_NAMES, GATES, Gates, file_updates
from sysid.discrepancy.checks import ChannelCheck, check_channel, extension_hint, resolvable
from sysid.discrepancy.clocks import align_clocks, timing_resolution
from sysid.discrepancy.data import (
    FloatArray,
    LogInput,
    PrepOptions,
    Track,
    grid_step,
    prepare_all,
    window_mean,
)
from sysid.discrepancy.fitting import (
    ACC_CHANNELS,
    ATT_CHANNELS,
    POS_CHANNELS,
    Evaluator,
    FitResult,
)
from sysid.discrepancy.floor import noise_floor, timing_floor
from sysid.discrepancy.model import (
    AXES,
    Context,
    acc_windows,
    make_context,
    nominal_params,
    predict_acc,
    simulate_attitude,
    wind_acc,
)
from sysid.discrepancy.selection import Problem, Selection, Selector, primary_channels
from sysid.discrepancy.stats import (
    autocorr,
    confidence_band,
    crosscorr,
    effective_size,
    fit_percent,
    regime_table,
)
from sysid.discrepancy.testability import Testability, assess

logger = logging.getLogger(__name__)

Verdict = Literal["discrepancy", "none", "ambiguous", "unexplained", "untested"]
"""``none``: every channel's residual passes the checks of :mod:`.checks` (white,
uncorrelated with its input, at the noise floor) and nothing passes the gates;
``discrepancy``: one or more named causes pass every gate; ``ambiguous``: the strongest finding
has a rival the data cannot tell from it; ``unexplained``: residuals fail their checks but no
catalogued cause passes (the report names the channels, the signature left and the kind of
model extension to try); ``untested``: the data cannot test the causes (why, and what flight
would)."""
CHANNELS: tuple[str, ...] = ATT_CHANNELS + ACC_CHANNELS + POS_CHANNELS
CORR_INPUT = {
    "roll": "roll_cmd",
    "pitch": "pitch_cmd",
    "acc_x": "pitch_cmd",
    "acc_y": "roll_cmd",
    "acc_z": "thrust_cmd",
}
"""The input each channel's residual is cross-correlated with (as MATLAB resid)."""


@dataclass(frozen=True, slots=True)
class DiagnoseOptions:
    """``gates`` of the selection, ``prep`` of the logs, ``seed`` of the bootstrap, ``causes``
    the catalog's causes to consider (None: all)."""

    gates: Gates = GATES
    prep: PrepOptions = field(default_factory=PrepOptions)
    seed: int = 0
    causes: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        bad = [c for c in self.causes or () if c not in CATALOG]
        if bad:
            raise ValueError(f"causes {bad}: unknown; allowed {list(CAUSE_NAMES)}")


@dataclass(frozen=True, slots=True)
class Finding:
    """One named cause (report.json ``findings[i]``)."""

    effect: str
    axis: str | None
    parameters: dict[str, float]
    ci: dict[str, tuple[float, float] | None]
    null: dict[str, float]
    fit_before: float
    fit_after: float
    channel: str
    evidence: dict[str, Any]
    rivals: tuple[str, ...] = ()
    vehicle_stand_in: dict[str, float] = field(default_factory=dict)
    """For a cause the vehicle file cannot hold: the vehicle-file values (``"body.drag_kD"``)
    of its first rival that it can, fitted on the same data (quadratic drag ties with linear
    drag on slow flights: the companion's model then flies the linear fit); empty otherwise."""


@dataclass
class Diagnosis:
    """The outcome (see :mod:`.reporting` for the files)."""

    verdict: Verdict
    findings: list[Finding]
    ambiguous: list[tuple[str, str]]
    untestable: list[tuple[str, str]]
    notes: list[str]
    parameter_updates: list[dict[str, Any]]
    fit: dict[str, dict[str, dict[str, float]]]
    regimes: dict[str, dict[str, dict[str, list[dict[str, float]]]]]
    correlation: dict[str, dict[str, Any]]
    nominal: dict[str, float]
    extended: dict[str, float]
    ctx: Context | None
    tracks: dict[str, list[Track]]
    selection: Selection | None
    rejected: list[tuple[str, str]]
    vehicle: VehicleParams
    effects: EffectsConfig | None
    log: list[str] = field(default_factory=list)
    selector: Selector | None = None
    checks: dict[str, ChannelCheck] = field(default_factory=dict)
    """Residual checks per channel on the validation logs, with the extended model."""
    power: dict[str, dict[str, float]] = field(default_factory=dict)
    """Per channel: effective samples, the smallest effect resolvable, the effect shown."""
    reason: list[str] = field(default_factory=list)
    """Why the verdict (untested: what is missing; unexplained: what is left and what to try)."""
    timing_offset: float = 0.0
    """The delay change [s] within the timing resolution fitted for the checks (a nuisance)."""
    clocks_explained: bool = False
    """Whether the clocks' errors alone were taken to explain every lattice log's shift, so that
    no common shift was handed to the analysis (:func:`.clocks.align_clocks`)."""

    @property
    def top(self) -> Finding | None:
        return self.findings[0] if self.findings else None


def _merge(nominal: Mapping[str, float], sel: Selection) -> dict[str, float]:
    """The extended parameters: each sub-model's keys from its final fit."""
    P = dict(nominal)
    for group, fit in sel.final.items():
        for k, v in fit.P.items():
            att_key = k in ("delay",) or k.endswith(("_roll", "_pitch")) or k == "inv_rate"
            if (group == "attitude") == att_key:
                P[k] = v
    return P


Interval = tuple[float, float] | None


def _report_params(
    cause: str,
    P: Mapping[str, float],
    se: Mapping[str, float],
    prob: Problem,
    z: float,
    sel_keys: Sequence[str],
) -> tuple[dict[str, float], dict[str, Interval], dict[str, float], str | None]:
    """Reported values, intervals and null values of a cause; the axes it applies to."""
    c = CATALOG[cause]
    nom = prob.nominal
    ctx = prob.ctx
    vals: dict[str, float] = {}
    cis: dict[str, tuple[float, float] | None] = {}
    nulls: dict[str, float] = {}
    axes: list[str] = []
    if cause == "wind":
        w = []
        for tr in prob.train:
            if len(tr.win_start):
                a = wind_acc(tr.p_mid[tr.win_start, 0], tr.p_mid[tr.win_start, 1], P, ctx)
                if a is not None:
                    w.append(np.linalg.norm(a, axis=1))
        rms = float(np.sqrt(np.mean(np.concatenate(w) ** 2))) if w else 0.0
        return {"rms_acc": rms}, {"rms_acc": None}, {"rms_acc": 0.0}, None
    if cause == "payload_change":
        dm = P["dm"]
        s = se.get("dm", math.inf)
        vals["delta_mass"] = dm
        cis["delta_mass"] = (dm - z * s, dm + z * s)
        nulls["delta_mass"] = 0.0
        for tr in prob.train:
            vals[f"t_change[{tr.name}]"] = P[f"t_change@{tr.index}"]
            cis[f"t_change[{tr.name}]"] = None
        return vals, cis, nulls, None
    keys = set(sel_keys)
    for ps in c.params:
        key = "volt_exp" if (cause == "thrust_voltage" and ctx.voltage_power) else ps.key
        if key not in keys:
            continue
        name = "exponent" if key == "volt_exp" else ps.name
        v = P[key]
        s = se.get(key, math.inf)
        lo, hi = v - z * s, v + z * s
        n0 = nom.get(key, 0.0)
        if ps.transform == "sqrt":
            vals[name] = math.sqrt(max(v, 0.0))
            cis[name] = (math.sqrt(max(lo, 0.0)), math.sqrt(max(hi, 0.0)))
            nulls[name] = math.sqrt(max(n0, 0.0))
        elif ps.transform == "rsqrt":
            vals[name] = 1.0 / math.sqrt(v) if v > 0 else math.inf
            cis[name] = (
                1.0 / math.sqrt(hi) if hi > 0 else math.inf,
                1.0 / math.sqrt(lo) if lo > 0 else math.inf,
            )
            nulls[name] = math.inf
            if v > 0 and ps.axis is not None:
                vals[f"zeta_{ps.axis}"] = P[f"tau_{ps.axis}"] / (2.0 * math.sqrt(v))
                cis[f"zeta_{ps.axis}"] = None
        elif ps.transform == "inverse":
            vals[name] = 1.0 / v if v > 0 else math.inf
            cis[name] = (1.0 / hi if hi > 0 else math.inf, 1.0 / lo if lo > 0 else math.inf)
            nulls[name] = 1.0 / n0 if n0 > 0 else math.inf
        elif key == "payload":
            vals[name] = ctx.m_body + v
            cis[name] = (ctx.m_body + lo, ctx.m_body + hi)
            nulls[name] = ctx.m_body + n0
        else:
            vals[name] = v
            cis[name] = (lo, hi)
            nulls[name] = n0
        if ps.axis is not None and not (lo <= n0 <= hi):
            axes.append(ps.axis)
    axis: str | None = None
    if c.group == "attitude":
        axis = ",".join(axes) if axes else ",".join(prob.axes)
    return vals, cis, nulls, axis


class _Run:
    def __init__(
        self,
        vehicle: VehicleParams,
        emulator: EmulatorConfig | None,
        train: Sequence[LogInput],
        validate: Sequence[LogInput],
        holdout: Sequence[LogInput],
        opts: DiagnoseOptions,
    ) -> None:
        self.vehicle = vehicle
        self.effects = emulator.effects if emulator is not None else None
        self.opts = opts
        grid_step([*train, *validate, *holdout])
        tau = 0.5 * (vehicle.attitude.tau_roll + vehicle.attitude.tau_pitch)
        prep = opts.prep if opts.prep.attitude_tau is not None else _with_tau(opts.prep, tau)
        self.prep = prep
        train_tracks, rej1 = prepare_all(train, prep, 0)
        validate_tracks, rej2 = prepare_all(validate, prep, len(train))
        holdout_tracks, rej3 = prepare_all(holdout, prep, len(train) + len(validate))
        self.prepared = (train_tracks, validate_tracks, holdout_tracks)
        self.rejected = rej1 + rej2 + rej3

    def run(self, null_first: bool = True) -> Diagnosis:
        """The analysis, its clocks aligned with the simulation as given tested first
        (``null_first``) or with the logs' mean shift handed back (:func:`.clocks.align_clocks`)."""
        v = self.vehicle
        P0 = nominal_params(v, self.effects)
        self.train, self.validate, self.holdout = self.prepared
        T = assess(self.train, self.validate, v.body.radius, v.thrust.U_ref)
        notes = list(T.notes)
        (self.train, self.validate, self.holdout), clock, common = align_clocks(
            (self.train, self.validate, self.holdout), P0, T.axes, null_first=null_first
        )
        clocks_explained = null_first and bool(clock) and common == 0.0
        for tr in (*self.train, *self.validate, *self.holdout):
            if tr.shift:
                how = "lag" if tr.shift > 0 else "lead"
                notes.append(
                    f"log {tr.name}: the recorded position and velocity {how} the attitude by "
                    f"{abs(tr.shift) * tr.h * 1000:.0f} ms; shifted to align them (a recording "
                    "or estimator artefact: physics has no such offset)"
                )
        for name, why in self.rejected:
            notes.append(f"log {name} not used: {why}")
        for tr in (*self.train, *self.validate, *self.holdout):
            if tr.timing.kind != "grid":
                notes.append(f"log {tr.name}: {tr.timing.describe()}")
            if tr.name in clock:
                notes.append(
                    f"log {tr.name}: command clock moved {1000 * clock[tr.name]:+.1f} ms within "
                    f"its {1000 * tr.timing.window:.1f} ms phase window, to its attitude response "
                    + (
                        f"(less the logs' common {1000 * common:+.1f} ms, left to the analysis as "
                        "the vehicle's: the clocks alone do not explain it)"
                        if common
                        else "(the clocks' errors alone explain every log's shift)"
                    )
                )
        ctx = make_context(v, self.effects, self.train) if self.train else None
        tracks = {"train": self.train, "validate": self.validate, "holdout": self.holdout}
        if self.opts.causes is not None:
            left = tuple(c for c in T.testable if c not in self.opts.causes)
            T = dataclasses.replace(
                T,
                testable=tuple(c for c in T.testable if c in self.opts.causes),
                untestable=(*T.untestable, *((c, "not considered (excluded by the caller)")
                                              for c in left)),
            )  # fmt: skip
        power: dict[str, dict[str, float]] = {}
        if ctx is not None and T.testable:
            T, power = self._power(T, ctx, P0)
        if ctx is None or not T.testable:
            reasons = sorted({why for _, why in T.untestable})
            return Diagnosis(
                verdict="untested",
                findings=[],
                ambiguous=[],
                untestable=list(T.untestable),
                notes=notes,
                parameter_updates=[],
                fit={},
                regimes={},
                correlation={},
                nominal=P0,
                extended=dict(P0),
                ctx=ctx,
                tracks=tracks,
                selection=None,
                rejected=self.rejected,
                vehicle=v,
                effects=self.effects,
                power=power,
                reason=reasons,
            )
        res = timing_resolution([*self.train, *self.validate], clock)
        # per-change uncertainty (a lattice fixes the pattern; only its constant part is open)
        jit = max(tr.timing.change_uncertainty for tr in self.validate)
        prob = Problem(
            train=self.train,
            validate=self.validate,
            ctx=ctx,
            nominal=P0,
            radius=v.body.radius,
            axes=T.axes,
            acc_channels=T.acc_channels,
            testable=T.testable,
            timing_resolution=res,
            floors={
                c: timing_floor(self.validate, c, P0, noise_floor(self.validate, c), jit)
                for c in (*T.axes, *T.acc_channels)
            },
        )
        rng = np.random.default_rng(self.opts.seed)
        selector = Selector(prob, self.opts.gates, rng)
        sel = selector.run()
        P_ext = _merge(P0, sel)
        P_ext = selector.adapt_events(P_ext, self.validate + self.holdout)
        findings = self._findings(selector, sel, prob, P_ext)
        pairs = {(min(f.effect, r), max(f.effect, r)) for f in findings for r in f.rivals}
        ambiguous = sorted(pairs)
        checks, offset = self._checks(ctx, P_ext, T, prob)
        failing = [c for c, k in checks.items() if not k.passed]
        reason = [
            f"{c}: {'; '.join(checks[c].signature) or 'residual coloured or above the floor'}"
            f" -> try: {extension_hint(c, checks[c].signature)}"
            for c in failing
        ]
        if findings:
            verdict: Verdict = "ambiguous" if findings[0].rivals else "discrepancy"
        elif failing:
            verdict = "unexplained"
        else:
            verdict = "none"
        chans = (*T.axes, *T.acc_channels)
        pos = POS_CHANNELS if T.acc_channels == ACC_CHANNELS and len(T.axes) == 2 else ()
        fit = self._fit_table(ctx, P0, P_ext, (*chans, *pos), selector)
        regimes = self._regimes(ctx, P0, P_ext, chans, selector)
        corr = self._correlation(ctx, P0, P_ext, chans, selector)
        stand_ins = {f.effect: f.vehicle_stand_in for f in findings if f.vehicle_stand_in}
        updates = file_updates({f.effect for f in findings}, P0, P_ext, ctx, stand_ins)
        return Diagnosis(
            verdict=verdict,
            findings=findings,
            ambiguous=[(a, b) for a, b in ambiguous],
            untestable=list(T.untestable),
            notes=notes,
            parameter_updates=updates,
            fit=fit,
            regimes=regimes,
            correlation=corr,
            nominal=P0,
            extended=P_ext,
            ctx=ctx,
            tracks=tracks,
            selection=sel,
            rejected=self.rejected,
            vehicle=v,
            effects=self.effects,
            log=sel.log,
            selector=selector,
            checks=checks,
            power=power,
            reason=reason,
            timing_offset=offset,
            clocks_explained=clocks_explained,
        )

    def _power(
        self, T: Testability, ctx: Context, P0: Mapping[str, float]
    ) -> tuple[Testability, dict[str, dict[str, float]]]:
        """Can the training data resolve a cause of each sub-model? (:func:`.checks.resolvable`
        on the simulation as given.) A sub-model none of whose channels can is untested."""
        K = max(len(T.testable), 1)
        alpha = self.opts.gates.alpha / K
        groups = {"attitude": T.axes, "acc": T.acc_channels}
        power: dict[str, dict[str, float]] = {}
        why: dict[str, str] = {}
        airborne = sum(tr.duration for tr in self.train)
        for group, chans in groups.items():
            if not chans:
                continue
            r = Evaluator(self.train, ctx, chans).residuals(P0)
            lines = []
            ok_any = False
            for c in chans:
                e = r.cat(c)
                n_eff = effective_size(r.e[c], self.opts.gates.neff_max_lag)
                rms = float(np.sqrt(np.mean(e * e))) if len(e) else 0.0
                floor = noise_floor(self.train, c)
                if not math.isfinite(floor):
                    ok_any = True
                    continue
                ok, d_min = resolvable(n_eff, rms, floor, alpha)
                shown = math.sqrt(max(rms * rms - floor * floor, 0.0))
                power[c] = {"n_eff": n_eff, "resolvable_rms": d_min, "shown_rms": shown,
                            "floor": floor}  # fmt: skip
                ok_any = ok_any or ok
                need = d_min**2 / max(shown, floor) ** 2 * airborne
                lines.append(
                    f"{c}: {n_eff:.0f} effective samples resolve effects of RMS >= {d_min:.3g} "
                    f"(80 % power), the data show {shown:.3g} over a noise floor of {floor:.3g}; "
                    f"fly about {need:.0f} s airborne"
                )
            if not ok_any:
                for cause in T.testable:
                    if CATALOG[cause].group == group:
                        why[cause] = "the data cannot resolve it: " + "; ".join(lines)
        if not why:
            return T, power
        testable = tuple(c for c in T.testable if c not in why)
        untestable = tuple(
            sorted((*T.untestable, *why.items()), key=lambda x: CAUSE_NAMES.index(x[0]))
        )
        return dataclasses.replace(T, testable=testable, untestable=untestable), power

    def _checks(
        self, ctx: Context, P: Mapping[str, float], T: Testability, prob: Problem
    ) -> tuple[dict[str, ChannelCheck], float]:
        """Residual checks on the validation logs (:mod:`.checks`) of the extended model, its
        delay refitted within the commands' timing resolution (a constant timing offset of the
        logs is not the vehicle's, nor a defect of the simulation)."""
        Q = dict(P)
        res = prob.timing_resolution
        offset = 0.0
        if res > 0.0 and T.axes:
            ev = Evaluator(self.train, ctx, T.axes)
            d0 = P["delay"]

            def sse(d: float) -> float:
                r = ev.residuals({**Q, "delay": d})
                return sum(r.sse(c) for c in T.axes)  # both axes in rad

            opt = minimize_scalar(sse, bounds=(max(d0 - res, 0.0), d0 + res), method="bounded",
                                  options={"xatol": 1e-4})  # fmt: skip
            Q["delay"] = float(opt.x)
            offset = Q["delay"] - d0
        out: dict[str, ChannelCheck] = {}
        for c in (*T.axes, *T.acc_channels):
            y, e, u = _series(self.validate, Q, ctx, c)
            if len(e) < 10:
                continue
            _, reg = _regime_samples(self.validate, Q, ctx, c)
            h = self.validate[0].h * (1 if c in AXES else self.validate[0].window)
            floor = prob.floors.get(c, math.nan)
            out[c] = check_channel(c, y, e, u, floor, h, reg, self.opts.gates.practical_floor)
        return out, offset

    def _findings(
        self, selector: Selector, sel: Selection, prob: Problem, P_ext: Mapping[str, float]
    ) -> list[Finding]:
        out = []
        g = self.opts.gates
        z = float(stats.norm.isf((1.0 - g.ci_level) / 2.0))
        for c in sel.accepted:
            cause = CATALOG[c]
            final = sel.final[cause.group]
            keys = selector.keys(c)
            se = {k: final.se(k) for k in keys}
            vals, cis, nulls, axis = _report_params(c, final.P, se, prob, z, keys)
            chans = primary_channels(cause, prob.axes)
            chans = tuple(ch for ch in chans if ch in (*prob.axes, *prob.acc_channels))
            small = sel.drop_fits[c]
            y, e0, _ = selector.val_residuals(small.P, chans)
            _, e1, _ = selector.val_residuals(final.P, chans)
            ev = sel.evidence.get(c)
            evidence: dict[str, Any] = {
                "strength_bic": sel.strength[c],
                "signature": cause.signature,
                "explains": cause.explains,
                "kind": cause.kind,
            }
            if ev is not None:
                evidence.update(
                    {
                        "likelihood_ratio": ev.lr,
                        "likelihood_ratio_critical": ev.lr_crit,
                        "information_criterion_gain": ev.bic,
                        "n_eff": ev.fit.n_eff_total,
                        "n": float(sum(ev.fit.n.values())),
                        "gates": dict(ev.passed),
                        "validation_gain": None if ev.gain is None else ev.gain.gain,
                        "validation_gain_bootstrap_std": None if ev.gain is None else ev.gain.std,
                        "signature_stat_before": ev.signature_before[0],
                        "signature_p_before": ev.signature_before[1],
                        "signature_stat_after": ev.signature_after[0],
                        "signature_p_after": ev.signature_after[1],
                    }
                )
            rivals = tuple(r for r, _, _ in sel.rivals.get(c, []))
            if rivals:
                evidence["rivals"] = {
                    r: {"information_criterion": b, "parameters": _rival_params(r, f.P, selector)}
                    for r, b, f in sel.rivals[c]
                }
            stand_in = _vehicle_stand_in(c, sel.rivals.get(c, []), prob.ctx.m_body)
            if stand_in:
                evidence["vehicle_stand_in"] = stand_in
            out.append(
                Finding(
                    effect=c,
                    axis=axis,
                    parameters=vals,
                    ci=cis,
                    null=nulls,
                    fit_before=fit_percent(y, e0),
                    fit_after=fit_percent(y, e1),
                    channel="+".join(chans),
                    evidence=evidence,
                    rivals=rivals,
                    vehicle_stand_in=stand_in,
                )
            )
        return out

    def _fit_table(
        self,
        ctx: Context,
        P0: Mapping[str, float],
        P1: Mapping[str, float],
        chans: Sequence[str],
        selector: Selector,
    ) -> dict[str, dict[str, dict[str, float]]]:
        out: dict[str, dict[str, dict[str, float]]] = {}
        sets = (("train", self.train), ("validate", self.validate), ("holdout", self.holdout))
        for name, trs in sets:
            if not trs:
                continue
            ev = Evaluator(trs, ctx, chans)
            r0 = ev.residuals(P0)
            r1 = ev.residuals(selector.adapt_events(P1, trs))
            out[name] = {}
            for c in chans:
                y = r0.cat_y(c)
                if len(y) < 2:
                    continue
                out[name][c] = {
                    "before": fit_percent(y, r0.cat(c)),
                    "after": fit_percent(y, r1.cat(c)),
                    "rms_before": float(np.sqrt(np.mean(r0.cat(c) ** 2))),
                    "rms_after": float(np.sqrt(np.mean(r1.cat(c) ** 2))),
                    "n": float(len(y)),
                }
        return out

    def _regimes(
        self,
        ctx: Context,
        P0: Mapping[str, float],
        P1: Mapping[str, float],
        chans: Sequence[str],
        selector: Selector,
    ) -> dict[str, dict[str, dict[str, list[dict[str, float]]]]]:
        """Residual statistics by regime on the validation logs, before and after."""
        trs = self.validate
        P1a = selector.adapt_events(P1, trs)
        out: dict[str, dict[str, dict[str, list[dict[str, float]]]]] = {}
        for c in chans:
            for which, P in (("before", P0), ("after", P1a)):
                e_all, reg = _regime_samples(trs, P, ctx, c)
                for rname, x in reg.items():
                    out.setdefault(c, {}).setdefault(rname, {})[which] = regime_table(e_all, x)
        return out

    def _correlation(
        self,
        ctx: Context,
        P0: Mapping[str, float],
        P1: Mapping[str, float],
        chans: Sequence[str],
        selector: Selector,
    ) -> dict[str, dict[str, Any]]:
        """Residual autocorrelation and input-residual cross-correlation (validation logs)."""
        trs = self.validate
        P1a = selector.adapt_events(P1, trs)
        out: dict[str, dict[str, Any]] = {}
        lag = 25
        for c in chans:
            entry: dict[str, Any] = {"input": CORR_INPUT[c], "lags": list(range(lag + 1))}
            for which, P in (("before", P0), ("after", P1a)):
                _, e, u = _series(trs, P, ctx, c)
                if len(e) < lag + 5:
                    continue
                entry[f"auto_{which}"] = autocorr(e, lag).tolist()
                lags, xc = crosscorr(u, e, lag)
                entry["cross_lags"] = lags.tolist()
                entry[f"cross_{which}"] = xc.tolist()
                entry["band"] = confidence_band(len(e))
                entry["n"] = len(e)
            out[c] = entry
        return out


def _vehicle_stand_in(
    cause: str, rivals: Sequence[tuple[str, float, FitResult]], m_body: float
) -> dict[str, float]:
    """:attr:`Finding.vehicle_stand_in` of ``cause`` from its ``rivals`` (name, BIC, fit)."""
    if CATALOG[cause].vehicle_file is not None:
        return {}
    for name, _, fit in rivals:
        writer = CATALOG[name].vehicle_file
        if writer is not None:
            return writer(fit.P, m_body)
    return {}


def _rival_params(cause: str, P: Mapping[str, float], sel: Selector) -> dict[str, float]:
    vals, _, _, _ = _report_params(cause, P, {}, sel.prob, 1.96, sel.keys(cause))
    return vals


def _with_tau(prep: PrepOptions, tau: float) -> PrepOptions:
    return dataclasses.replace(prep, attitude_tau=tau)


def _series(
    trs: Sequence[Track], P: Mapping[str, float], ctx: Context, c: str
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A channel's measurement, residual and input, concatenated over segments."""
    ys: list[FloatArray] = []
    es: list[FloatArray] = []
    us: list[FloatArray] = []
    for tr in trs:
        if c in AXES:
            sim = simulate_attitude(tr, P)[c]
            for a, b in tr.segments:
                sl = slice(a + 1, b)
                m = tr.att_mask[sl]
                ys.append(tr.cols[c][sl][m])
                es.append((tr.cols[c][sl] - sim[sl])[m])
                us.append(tr.cols[CORR_INPUT[c]][sl][m])
        else:
            if not len(tr.win_start):
                continue
            i = ACC_CHANNELS.index(c)
            meas, pred = acc_windows(tr, P, ctx)
            ys.append(meas[:, i])
            es.append(meas[:, i] - pred[:, i])
            us.append(tr.cols[CORR_INPUT[c]][tr.win_start])
    if not es:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    return np.concatenate(ys), np.concatenate(es), np.concatenate(us)


def _regime_samples(
    trs: Sequence[Track], P: Mapping[str, float], ctx: Context, c: str
) -> tuple[FloatArray, dict[str, FloatArray]]:
    """A channel's residual and the regime variables at its samples."""
    es: list[FloatArray] = []
    reg: dict[str, list[FloatArray]] = {
        k: []
        for k in ("speed", "altitude", "voltage", "thrust", "time", "position_x", "position_y")
    }
    for tr in trs:
        speed = np.sqrt(tr.cols["vx"] ** 2 + tr.cols["vy"] ** 2 + tr.cols["vz"] ** 2)
        if c in AXES:
            sim = simulate_attitude(tr, P)[c]
            idx = np.flatnonzero(tr.att_mask)
            es.append(tr.cols[c][idx] - sim[idx])
        else:
            if not len(tr.win_start):
                continue
            i = ACC_CHANNELS.index(c)
            pred = predict_acc(tr, P, ctx)
            idx = tr.win_start + tr.window // 2
            es.append(window_mean(tr.acc_meas[:, i] - pred[:, i], tr.win_start, tr.window))
        reg["speed"].append(speed[idx])
        reg["altitude"].append(tr.cols["z"][idx])
        reg["voltage"].append(tr.cols["voltage"][idx])
        reg["thrust"].append(tr.cols["thrust_cmd"][idx])
        reg["time"].append(tr.t[idx] - tr.t[0])
        reg["position_x"].append(tr.cols["x"][idx])
        reg["position_y"].append(tr.cols["y"][idx])
    if not es:
        return np.zeros(0), {k: np.zeros(0) for k in reg}
    return np.concatenate(es), {k: np.concatenate(v) for k, v in reg.items()}


def diagnose(
    vehicle: VehicleParams,
    train: Sequence[LogInput],
    validate: Sequence[LogInput],
    *,
    emulator: EmulatorConfig | None = None,
    holdout: Sequence[LogInput] = (),
    options: DiagnoseOptions | None = None,
) -> Diagnosis:
    """Run the discrepancy analysis (module docstring). The held-out logs only enter the final
    fit table. When the clocks as given explained every log's shift and the analysis still
    names an attitude cause, the file's attitude timing is rejected by the data and the
    analysis is run again with the logs' mean shift handed back (:mod:`.clocks`)."""
    run = _Run(vehicle, emulator, train, validate, holdout, options or DiagnoseOptions())
    d = run.run()
    if d.clocks_explained and any(CATALOG[f.effect].group == "attitude" for f in d.findings):
        first = ", ".join(f.effect for f in d.findings)
        d = run.run(null_first=False)
        d.notes.insert(
            0,
            f"the clocks as given left an attitude cause ({first}): the vehicle's attitude "
            "timing is not the file's, so the logs' mean shift was handed back and the "
            "analysis run again (this report)",
        )
    return d
