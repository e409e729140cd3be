"""Which causes explain the discrepancy: screening, forward selection with gates, backward pass,
ambiguity.

Per sub-model (attitude; translational), on the training logs:

1. **base refit**: all testable base parameters of the sub-model free at once (delay, gains,
   time constants; a_T, T_h, b_T, k_D; not the mass, which with a_T and k_D is not
   identifiable). Structural causes are **screened**: one survives when adding it to the refit
   base, or to the simulation as given, passes the likelihood-ratio gate (it explains something
   no readjustment of the vehicle file's values can, or something on its own; a structural
   effect partly collinear with several base parameters, e.g. a thrust curve with a_T, T_h and
   the voltage sag, passes the second). Parameter causes always go on.
2. **forward selection** from the simulation as given: every candidate is fitted together with
   the causes already accepted; candidates are tried in the order of their information
   criterion and the first that passes every gate is accepted:

   - likelihood ratio ``2 dLL > chi2_q(1 - alpha / K)`` (``q`` its parameter count, ``K`` the
     candidates left: Bonferroni), with the effective sample sizes of the residuals;
   - information criterion ``2 dLL - q ln(n_eff) > 0`` (BIC with the effective sample size);
   - a parameter interval at level ``1 - alpha / K`` excludes the null value;
   - on the validation logs, the fit % gain of its channel exceeds ``boot_z`` standard
     deviations of a block bootstrap and ``min_gain``;
   - on the validation logs, its residual signature (the residual binned by its signature
     variable) is gone after adding it.
3. **backward pass**: a cause whose removal no longer fails the likelihood-ratio and
   information-criterion gates is removed (one at a time, weakest first).
4. **ambiguity**: for each accepted cause, every other candidate of its sub-model replaces it;
   when the criteria differ by less than ``ambiguity_bic`` and the validation logs do not tell
   the two apart either (bootstrap), the pair is ambiguous.

Strength (the order of the findings) is the information criterion of removing the cause from
the final model.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy import stats
from scipy.spatial import cKDTree

from sysid.discrepancy.catalog import CATALOG, PARAMETER_CAUSES, Cause, Gates
from sysid.discrepancy.data import FloatArray, Track, window_mean
from sysid.discrepancy.fitting import (
    GROUP_CHANNELS,
    Evaluator,
    FitResult,
    Fitter,
    delta_loglik,
    roughness_scale,
)
from sysid.discrepancy.model import (
    Context,
    acc_windows,
    simulate_attitude,
    thrust_per_body_mass,
    thrust_series,
)
from sysid.discrepancy.stats import (
    BootGain,
    binned_test,
    block_bootstrap_gain,
    effective_size,
    mean_test,
)

logger = logging.getLogger(__name__)

ACC_INDEX = {"acc_x": 0, "acc_y": 1, "acc_z": 2}

BASE_REFIT_KEYS: dict[str, tuple[str, ...]] = {
    "attitude": ("delay", "k_roll", "k_pitch", "tau_roll", "tau_pitch"),
    "acc": ("a_T", "T_h", "b_T", "kD"),
}


def change_window(tr: Track) -> tuple[float, float]:
    """Where a payload change may lie in a log [s]: after the first tenth of its airborne time
    (earlier, a step is indistinguishable from a constant mass) up to just past its end (no
    change in this log)."""
    t0 = float(tr.t[tr.segments[0][0]])
    t1 = float(tr.t[tr.segments[-1][1] - 1])
    return t0 + 0.1 * (t1 - t0), t1 + tr.h


def primary_channels(cause: Cause, axes: Sequence[str]) -> tuple[str, ...]:
    """The channels whose fit % judges a cause."""
    if cause.group == "attitude":
        return tuple(axes)
    return {"acc_z": ("acc_z",), "acc_xy": ("acc_x", "acc_y"), "acc": GROUP_CHANNELS["acc"]}[
        cause.channel
    ]


@dataclass(frozen=True, slots=True)
class Problem:
    """Everything fixed during a selection: tracks, context, nominal parameters, bounds."""

    train: list[Track]
    validate: list[Track]
    ctx: Context
    nominal: dict[str, float]
    radius: float
    axes: tuple[str, ...]
    """Attitude axes that can be replayed (measured angle and command)."""
    acc_channels: tuple[str, ...]
    """Acceleration channels that can be predicted."""
    testable: tuple[str, ...]
    """Causes that can be tested on these data, in catalog order."""
    timing_resolution: float = 0.0
    """The commands' timing resolution [s] (:mod:`.timing`), the worst of the logs."""
    floors: Mapping[str, float] = field(default_factory=dict)
    """Noise floor per channel on the validation logs (:mod:`.floor`)."""


@dataclass
class Candidate:
    """A cause evaluated against a model: its fit and its gates."""

    cause: str
    fit: FitResult
    base: FitResult
    q: int
    lr: float = 0.0
    lr_crit: float = 0.0
    bic: float = 0.0
    ci_excludes_null: bool = False
    ci_detail: dict[str, tuple[float, float]] = field(default_factory=dict)
    gain: BootGain | None = None
    signature_before: tuple[float, float] = (0.0, 1.0)
    signature_after: tuple[float, float] = (0.0, 1.0)
    passed: dict[str, bool] = field(default_factory=dict)

    @property
    def accepted(self) -> bool:
        return bool(self.passed) and all(self.passed.values())


@dataclass
class Selection:
    """The outcome of a selection: accepted causes (strongest first) and their evidence."""

    accepted: list[str]
    final: dict[str, FitResult]
    strength: dict[str, float]
    evidence: dict[str, Candidate]
    drop_fits: dict[str, FitResult]
    rivals: dict[str, list[tuple[str, float, FitResult]]]
    screened_out: dict[str, str]
    base_refit: dict[str, FitResult]
    log: list[str]


class Selector:
    """Runs the selection of one :class:`Problem` (module docstring)."""

    def __init__(self, prob: Problem, gates: Gates, rng: np.random.Generator) -> None:
        self.prob = prob
        self.gates = gates
        self.rng = rng
        ctx = prob.ctx
        self.h = prob.train[0].h
        chans = {"attitude": prob.axes, "acc": prob.acc_channels}
        self.group_channels = chans
        self.ev_train = Evaluator(prob.train, ctx, (*prob.axes, *prob.acc_channels))
        self.ev_val = Evaluator(prob.validate, ctx, (*prob.axes, *prob.acc_channels))
        r0 = self.ev_train.residuals(prob.nominal)
        self.sigma = {c: roughness_scale(r0.cat(c)) for c in (*prob.axes, *prob.acc_channels)}
        self.bounds = self._bounds()
        self.fitters = {
            g: Fitter(self.ev_train, chans[g], self.sigma, self.bounds, gates.neff_max_lag)
            for g in ("attitude", "acc")
            if chans[g]
        }
        self._cache: dict[tuple[str, frozenset[str]], FitResult] = {}
        self._support: cKDTree | None = None
        self.notes: list[str] = []

    # -- parameters ------------------------------------------------------------------------------

    def _bounds(self) -> dict[str, tuple[float, float]]:
        P0 = self.prob.nominal
        m = self.prob.ctx.m_body
        out: dict[str, tuple[float, float]] = {}
        for cause in CATALOG.values():
            for ps in cause.params:
                if ps.relative:  # the masses: multiples of the body's; others of the nominal
                    ref = m if ps.key in ("payload", "dm") else P0[ps.key]
                    out[ps.key] = (
                        min(ps.lower * ref, ps.upper * ref),
                        max(ps.lower * ref, ps.upper * ref),
                    )
                else:
                    out[ps.key] = (ps.lower, ps.upper)
        out["volt_exp"] = (0.0, 6.0)
        for tr in self.prob.train + self.prob.validate:
            out[f"t_change@{tr.index}"] = change_window(tr)
        for i in range(self.prob.ctx.wind.size):
            out[f"wind_x@{i}"] = (-50.0, 50.0)
            out[f"wind_y@{i}"] = (-50.0, 50.0)
        return out

    def keys(self, cause: str) -> tuple[str, ...]:
        """Model parameters a cause frees."""
        c = CATALOG[cause]
        if cause == "payload_change":
            return ("dm", *(f"t_change@{tr.index}" for tr in self.prob.train))
        if cause == "wind":
            k = self.prob.ctx.wind.size
            return tuple(f"wind_x@{i}" for i in range(k)) + tuple(f"wind_y@{i}" for i in range(k))
        if cause == "thrust_voltage" and self.prob.ctx.voltage_power:
            return ("volt_exp",)
        out = []
        for ps in c.params:
            if ps.axis is not None and ps.axis not in self.prob.axes:
                continue
            out.append(ps.key)
        out.extend(k for k in c.also_free if k.rsplit("_", 1)[-1] in self.prob.axes)
        return tuple(out)

    def q(self, cause: str) -> int:
        return len(self.keys(cause))

    def starts(self, cause: str, P: Mapping[str, float]) -> list[dict[str, float]]:
        """Starting points of a cause's parameters (the fit refines the best)."""
        m = self.prob.ctx.m_body
        r = self.prob.radius
        if cause == "delay":
            return [{"delay": float(d)} for d in np.arange(0.0, 0.3 + 1e-9, self.h / 2.0)]
        if cause == "rate_limit":
            return [{"inv_rate": 1.0 / v} for v in (0.3, 0.5, 0.8, 1.2, 2.0, 3.0, 5.0, 8.0)]
        if cause == "thrust_lag":
            return [{"lag_tau": v} for v in (0.01, 0.03, 0.08, 0.2)]
        if cause == "attitude_response":
            out = []
            for wn in (6.0, 10.0, 16.0, 25.0, 40.0):
                for zeta in (0.5, 0.8, 1.2):
                    out.append(
                        {k: (1.0 / wn**2 if k.startswith("c2") else 2.0 * zeta / wn)
                         for k in self.keys(cause)}
                    )  # fmt: skip
            return out
        if cause == "ground_effect":
            return [{"ge_R2": (f * r) ** 2} for f in (0.1, 0.25, 0.5, 1.0)]
        if cause == "quadratic_drag":
            return [{"quad_c": f * m} for f in (0.003, 0.02, 0.07, 0.2)]
        if cause == "thrust_curve":
            return [{"curvature": v} for v in (-1.0, -0.3, 0.3, 1.0)]
        if cause == "mass":
            return [{"payload": f * m} for f in (-0.2, 0.1, 0.3)]
        if cause == "payload_change":
            return [self._payload_start(P)]
        if cause == "wind":
            return [self._wind_start(P)]
        return []

    def _payload_start(self, P: Mapping[str, float]) -> dict[str, float]:
        """Change time per log from a scan of the vertical residual (a mass step scales the
        thrust acceleration), then the shared step by least squares."""
        ctx = self.prob.ctx
        m0 = ctx.m_body + P["payload"]
        out: dict[str, float] = {}
        num = den = 0.0
        for tr in self.prob.train:
            if not len(tr.win_start):
                out[f"t_change@{tr.index}"] = float(tr.t[-1])
                continue
            meas, pred = acc_windows(tr, P, ctx)
            r = meas[:, 2] - pred[:, 2]
            g = -window_mean(thrust_series(tr, P, ctx), tr.win_start, tr.window) / m0
            tw = tr.t[tr.win_start]
            # SSE reduction of r = beta g 1[t > tau] for tau at each window start
            rg = np.cumsum((r * g)[::-1])[::-1]
            gg = np.cumsum((g * g)[::-1])[::-1]
            gain = rg * rg / np.maximum(gg, 1e-12)
            gain[tw < change_window(tr)[0]] = 0.0  # a change at the very start is a mass
            i = int(np.argmax(gain))
            out[f"t_change@{tr.index}"] = float(tw[i])
            num += float(rg[i])
            den += float(gg[i])
        dm = num / den if den > 0 else 0.1 * ctx.m_body
        lo, hi = self.bounds["dm"]
        out["dm"] = min(max(dm, lo), hi)
        return out

    def _wind_features(self, tracks: Sequence[Track]) -> tuple[FloatArray, list[int]]:
        rows = []
        sizes = []
        for tr in tracks:
            if not len(tr.win_start):
                sizes.append(0)
                continue
            phi = self.prob.ctx.wind.features(tr.p_mid[:, 0], tr.p_mid[:, 1])
            rows.append(window_mean(phi, tr.win_start, tr.window))
            sizes.append(len(tr.win_start))
        return (np.concatenate(rows) if rows else np.zeros((0, self.prob.ctx.wind.size))), sizes

    def _wind_start(self, P: Mapping[str, float]) -> dict[str, float]:
        """Wind coefficients by ridge least squares on the horizontal residual."""
        ctx = self.prob.ctx
        Phi, _ = self._wind_features(self.prob.train)
        res = self.ev_train.residuals(P, ("acc_x", "acc_y"))
        out: dict[str, float] = {}
        A = Phi.T @ Phi + 1e-6 * len(Phi) * np.eye(Phi.shape[1])
        for axis in ("x", "y"):
            r = res.cat(f"acc_{axis}")
            base = np.array([P.get(f"wind_{axis}@{i}", 0.0) for i in range(ctx.wind.size)])
            coef = np.linalg.solve(A, Phi.T @ r) + base
            for i, v in enumerate(coef.tolist()):
                out[f"wind_{axis}@{i}"] = float(np.clip(v, -50.0, 50.0))
        return out

    def params_with(self, P: Mapping[str, float], causes: Sequence[str]) -> dict[str, float]:
        """``P`` with the keys of ``causes`` present (wind and change times start at null)."""
        Q = dict(P)
        for c in causes:
            for k in self.keys(c):
                if k not in Q:
                    if k.startswith("t_change@"):
                        Q[k] = self.bounds[k][1]
                    else:
                        Q[k] = 0.0
        return Q

    # -- fitting ---------------------------------------------------------------------------------

    def group_of(self, cause: str) -> str:
        return CATALOG[cause].group

    def fit_set(
        self,
        group: str,
        causes: frozenset[str],
        warm: Mapping[str, float] | None = None,
        extra_free: Sequence[str] = (),
    ) -> FitResult:
        """Fit the model with ``causes`` (of one group) free, others at the nominal values."""
        key = (group, causes | frozenset(f"+{k}" for k in extra_free))
        if key in self._cache:
            return self._cache[key]
        fitter = self.fitters[group]
        P0 = self.params_with(self.prob.nominal, sorted(causes))
        if warm is not None:
            for k, v in warm.items():
                if k in P0 and self._is_free(k, causes, extra_free):
                    P0[k] = v
        free: list[str] = []
        for c in sorted(causes):
            free.extend(k for k in self.keys(c) if k not in free)
        free.extend(k for k in extra_free if k not in free)
        starts: list[dict[str, float]] = []
        for c in sorted(causes):
            if c == "wind":
                continue  # solved linearly
            starts.extend(self.starts(c, P0))
        if "wind" in causes:
            res = self._fit_with_wind(P0, free, starts)
        else:
            res = fitter.fit(P0, free, starts) if free else fitter.evaluate(P0)
        self._cache[key] = res
        return res

    def _fit_with_wind(
        self, P0: Mapping[str, float], free: Sequence[str], starts: Sequence[Mapping[str, float]]
    ) -> FitResult:
        """The wind map enters linearly: its coefficients are solved by least squares, the other
        free parameters fitted in turn (three rounds)."""
        fitter = self.fitters["acc"]
        wind = set(self.keys("wind"))
        others = [k for k in free if k not in wind]
        P = dict(P0)
        P.update(self._wind_start(P))
        cov_o = np.zeros((0, 0))
        for it in range(3 if others else 1):
            if others:
                r = fitter.fit(
                    P, others, [s for s in starts if not (set(s) & wind)] if it == 0 else []
                )
                P = dict(r.P)
                cov_o = r.cov
            P.update(self._wind_start(P))
        k = len(free)
        cov = np.full((k, k), np.inf)
        idx = [free.index(o) for o in others]
        for a, ia in enumerate(idx):
            for b, ib in enumerate(idx):
                cov[ia, ib] = cov_o[a, b]
        return fitter.evaluate(P, free, cov)

    def _is_free(self, k: str, causes: frozenset[str], extra: Sequence[str]) -> bool:
        return k in extra or any(k in self.keys(c) for c in causes)

    # -- validation ------------------------------------------------------------------------------

    def adapt_events(self, P: Mapping[str, float], tracks: Sequence[Track]) -> dict[str, float]:
        """Change times of a payload change on logs it was not fitted on (one scan per log with
        the fitted step held): the event's time is not a property of the vehicle."""
        Q = dict(P)
        if Q.get("dm", 0.0) == 0.0:
            return Q
        ctx = self.prob.ctx
        for tr in tracks:
            key = f"t_change@{tr.index}"
            if key in Q and tr in self.prob.train:
                continue
            if not len(tr.win_start):
                Q[key] = float(tr.t[-1])
                continue
            lo, hi = change_window(tr)
            best = (math.inf, hi)
            tw = tr.t[tr.win_start]
            grid = np.concatenate([tw[tw >= lo], [hi]])
            for tc in grid[:: max(1, len(grid) // 200)]:
                Q[key] = float(tc)
                meas, pred = acc_windows(tr, Q, ctx)
                sse = float(np.sum((meas[:, 2] - pred[:, 2]) ** 2))
                if sse < best[0]:
                    best = (sse, float(tc))
            Q[key] = best[1]
        return Q

    def val_residuals(
        self, P: Mapping[str, float], channels: Sequence[str]
    ) -> tuple[FloatArray, FloatArray, list[FloatArray]]:
        """(measured, residual) rows of the validation logs for channels (stacked as columns
        per channel, rows aligned) and the residual pieces."""
        Q = self.adapt_events(P, self.prob.validate)
        r = self.ev_val.residuals(Q, channels)
        ys = np.column_stack([r.cat_y(c) for c in channels])
        es = np.column_stack([r.cat(c) for c in channels])
        pieces = [p for c in channels for p in r.e[c]]
        return ys, es, pieces

    def block_rows(self, channels: Sequence[str]) -> int:
        if all(c in GROUP_CHANNELS["attitude"] for c in channels):
            return max(1, round(self.gates.boot_block_s / self.h))
        w = self.prob.train[0].window
        return max(1, round(self.gates.boot_block_s / (self.h * w)))

    def validation_gain(
        self, cause: str, P0: Mapping[str, float], P1: Mapping[str, float]
    ) -> BootGain:
        """Fit % gain of ``P1`` over ``P0`` on the validation logs and its bootstrap spread.

        A payload change gets its change time fitted on each validation log (an event, not a
        vehicle property); to keep the comparison fair both residuals then lose their mean per
        log, i.e. the step must beat a free offset per log, which has as many parameters.
        """
        chans = self._primary(cause)
        y, e0, p0 = self.val_residuals(P0, chans)
        _, e1, p1 = self.val_residuals(P1, chans)
        if cause == "payload_change":
            e0 = np.concatenate([p - p.mean() for p in p0])[:, None]
            e1 = np.concatenate([p - p.mean() for p in p1])[:, None]
        return block_bootstrap_gain(
            y, e0, e1, self.block_rows(chans), self.gates.boot_samples, self.rng
        )

    def _primary(self, cause: str) -> tuple[str, ...]:
        c = CATALOG[cause]
        chans = primary_channels(c, self.prob.axes)
        avail = set(self.prob.axes) | set(self.prob.acc_channels)
        return tuple(ch for ch in chans if ch in avail)

    # -- signatures ------------------------------------------------------------------------------

    def signature_samples(
        self, cause: str, P: Mapping[str, float], tracks: Sequence[Track]
    ) -> tuple[list[FloatArray], list[FloatArray], list[FloatArray]]:
        """Residual pieces of the cause's channels under ``P``, its signature variable at the
        same samples, and the per-piece time or cell index where the signature needs one
        ("time": time within the log; "position": a 4 x 4 quantile cell of x, y)."""
        Q = self.adapt_events(P, tracks)
        ctx = self.prob.ctx
        c = CATALOG[cause]
        chans = self._primary(cause)
        es: list[FloatArray] = []
        xs: list[FloatArray] = []
        aux: list[FloatArray] = []
        P_sig = self.prob.nominal
        pos_x: list[FloatArray] = []
        pos_y: list[FloatArray] = []
        for tr in tracks:
            if c.group == "attitude":
                att = simulate_attitude(tr, Q)
                sim_nom = simulate_attitude(tr, P_sig)
                for ax in chans:
                    m = tr.att_mask
                    es.append(tr.cols[ax][m] - att[ax][m])
                    if c.signature == "commanded angle":
                        xs.append(tr.cols[f"{ax}_cmd"][m])
                    elif c.signature == "constant":
                        xs.append(np.zeros(int(m.sum())))
                    else:  # model attitude rate
                        xs.append(np.gradient(np.nan_to_num(sim_nom[ax]), tr.h)[m])
                    aux.append(tr.t[m] - tr.t[0])
                continue
            if not len(tr.win_start):
                continue
            meas, pred = acc_windows(tr, Q, ctx)
            res = meas - pred
            ws, w = tr.win_start, tr.window
            for ch in chans:
                i = ACC_INDEX[ch]
                sig = c.signature
                if sig == "thrust acceleration":
                    x = window_mean(thrust_series(tr, P_sig, ctx), ws, w)
                elif sig == "battery voltage":
                    x = window_mean(tr.U, ws, w)
                elif sig == "thrust command":
                    x = window_mean(tr.Tc, ws, w)
                elif sig == "thrust command rate":
                    Td = thrust_per_body_mass(tr.Tc, tr.U, P_sig, ctx)
                    x = window_mean(np.gradient(Td, tr.h), ws, w)
                elif sig == "altitude":
                    x = window_mean(tr.p_mid[:, 2], ws, w)
                elif sig == "velocity":
                    x = window_mean(tr.v_mid[:, i], ws, w)
                elif sig == "speed times velocity":
                    x = window_mean(tr.vv_mid[:, i], ws, w)
                elif sig == "time":
                    x = tr.t[ws] - tr.t[0]
                elif sig == "position":
                    # where the training flights went: a map says nothing elsewhere
                    keep = self._in_support(tr.p_mid[ws, :2])
                    pos_x.append(tr.p_mid[ws, 0][keep])
                    pos_y.append(tr.p_mid[ws, 1][keep])
                    es.append(res[keep, i])
                    xs.append(pos_x[-1])
                    aux.append(tr.t[ws][keep] - tr.t[0])
                    continue
                else:  # constant
                    x = np.zeros(len(ws))
                es.append(res[:, i])
                xs.append(x)
                aux.append(tr.t[ws] - tr.t[0])
        if c.signature == "position" and pos_x:
            allx, ally = np.concatenate(pos_x), np.concatenate(pos_y)
            qx = np.quantile(allx, [0.25, 0.5, 0.75])
            qy = np.quantile(ally, [0.25, 0.5, 0.75])
            # one cell index array per (track, channel) piece
            cells: list[FloatArray] = []
            for px, py in zip(pos_x, pos_y, strict=True):
                cid = (np.searchsorted(qx, px) * 4 + np.searchsorted(qy, py)).astype(np.float64)
                cells.append(cid)
            aux = cells
        return es, xs, aux

    def _in_support(self, xy: FloatArray) -> NDArray[np.bool_]:
        """Which positions lie within half a wind-basis width of a training window."""
        if self._support is None:
            pts = [tr.p_mid[tr.win_start, :2] for tr in self.prob.train if len(tr.win_start)]
            self._support = cKDTree(np.concatenate(pts) if pts else np.zeros((1, 2)))
        d, _ = self._support.query(xy)
        out: NDArray[np.bool_] = np.asarray(d <= 0.5 * self.prob.ctx.wind.width)
        return out

    def signature_test(
        self, cause: str, P: Mapping[str, float], tracks: Sequence[Track]
    ) -> tuple[float, float]:
        """(statistic, p) of the cause's residual signature under ``P`` on ``tracks``."""
        c = CATALOG[cause]
        es, xs, aux = self.signature_samples(cause, P, tracks)
        if not es:
            return 0.0, 1.0
        ratio = self._neff_ratio(es)
        if c.signature == "constant":
            return mean_test(np.concatenate(es), ratio)[:2]
        if c.signature in ("time", "position"):
            chi = 0.0
            dof = 0
            for e, a in zip(es, aux, strict=True):
                q = np.linspace(0.0, 1.0, 9 if c.signature == "time" else 17).tolist()
                s, _, d = binned_test(e, a, ratio, q)
                chi += s
                dof += d
            return chi, float(stats.chi2.sf(chi, max(dof, 1)))
        s, p, _ = binned_test(np.concatenate(es), np.concatenate(xs), ratio)
        return s, p

    def _neff_ratio(self, pieces: Sequence[FloatArray]) -> float:
        n = sum(len(p) for p in pieces)
        if n == 0:
            return 1.0
        return effective_size(pieces, self.gates.neff_max_lag) / n

    # -- gates -----------------------------------------------------------------------------------

    def judge(self, cand: Candidate, K: int, full: bool = True) -> Candidate:
        """Fill in the gates of a candidate (``K`` candidates compete)."""
        g = self.gates
        a = g.alpha / max(K, 1)
        cand.lr = 2.0 * delta_loglik(cand.base, cand.fit)
        cand.lr_crit = float(stats.chi2.isf(a, cand.q))
        cand.bic = cand.lr - cand.q * math.log(max(cand.fit.n_eff_total, 2.0))
        cand.passed["likelihood_ratio"] = cand.lr > cand.lr_crit
        cand.passed["information_criterion"] = cand.bic > 0.0
        if not full or not (
            cand.passed["likelihood_ratio"] and cand.passed["information_criterion"]
        ):
            return cand
        z = float(stats.norm.isf(a / 2.0))
        excl = False
        for k in self._ci_keys(cand.cause):
            se = cand.fit.se(k)
            v = cand.fit.P[k]
            null = self.prob.nominal.get(k, 0.0)
            lo, hi = v - z * se, v + z * se
            cand.ci_detail[k] = (lo, hi)
            if not (lo <= null <= hi):
                excl = True
        if cand.cause == "wind":  # many coefficients: their joint test is the likelihood ratio
            excl = cand.passed["likelihood_ratio"]
        cand.passed["interval_excludes_null"] = excl
        if not excl:
            return cand
        cand.gain = self.validation_gain(cand.cause, cand.base.P, cand.fit.P)
        gain_ok = cand.gain.gain > max(g.boot_z * cand.gain.std, g.min_gain)
        cand.passed["validation_gain"] = bool(gain_ok)
        if not gain_ok:
            return cand
        cand.passed["practical"] = self.practical(cand)
        if not cand.passed["practical"]:
            return cand
        before = self.signature_test(cand.cause, cand.base.P, self.prob.validate)
        after = self.signature_test(cand.cause, cand.fit.P, self.prob.validate)
        cand.signature_before, cand.signature_after = before, after
        gone = after[1] > g.signature_alpha or after[0] <= g.signature_drop * before[0]
        cand.passed["signature_gone"] = bool(gone)
        return cand

    def practical(self, cand: Candidate) -> bool:
        """The practical-significance gate (:class:`~.catalog.Gates`): the validation gain
        reaches ``practical_gain``, or the fitted parameters change the channel's prediction
        by ``practical_floor`` noise floors (RMS); a cause with timing parameters must in any
        case move one of them by more than the commands' timing resolution."""
        by_key = {ps.key: ps for ps in CATALOG[cand.cause].params}
        res = self.prob.timing_resolution
        devs = [
            abs(cand.fit.P[k] - cand.base.P.get(k, self.prob.nominal.get(k, 0.0)))
            for k in self._ci_keys(cand.cause)
            if k in by_key and by_key[k].timing
        ]
        if devs and max(devs) <= res:  # no timing parameter moved by more than the resolution
            cand.ci_detail["timing change / timing resolution"] = (max(devs), res)
            return False
        gain = cand.gain.gain if cand.gain is not None else 0.0
        if gain >= self.gates.practical_gain:
            return True
        chans = self._primary(cand.cause)
        _, e0, _ = self.val_residuals(cand.base.P, chans)
        _, e1, _ = self.val_residuals(cand.fit.P, chans)
        moved = np.sqrt(np.mean((e0 - e1) ** 2, axis=0))
        floors = np.array([self.prob.floors.get(c, np.nan) for c in chans])
        ratio = float(np.nanmean(moved / floors)) if np.isfinite(floors).any() else math.inf
        cand.ci_detail["effect / noise floor"] = (ratio, self.gates.practical_floor)
        return ratio >= self.gates.practical_floor

    def _ci_keys(self, cause: str) -> tuple[str, ...]:
        if cause == "payload_change":
            return ("dm",)
        extra = set(CATALOG[cause].also_free)
        return tuple(k for k in self.keys(cause) if k not in extra)

    # -- the selection ---------------------------------------------------------------------------

    def run(self) -> Selection:
        prob = self.prob
        log: list[str] = []
        K_total = len(prob.testable)
        base_refit: dict[str, FitResult] = {}
        screened_out: dict[str, str] = {}
        candidates: dict[str, list[str]] = {"attitude": [], "acc": []}
        for group in ("attitude", "acc"):
            causes = [c for c in prob.testable if self.group_of(c) == group]
            if not causes or group not in self.fitters:
                continue
            base_keys = [
                k
                for k in BASE_REFIT_KEYS[group]
                if any(k in self.keys(c) for c in causes if c in PARAMETER_CAUSES)
            ]
            if group == "acc" and prob.ctx.voltage_power and "thrust_voltage" in causes:
                base_keys = [k for k in base_keys if k != "b_T"] + ["volt_exp"]
            mb = self.fit_set(group, frozenset(), extra_free=base_keys)
            m0 = self.fit_set(group, frozenset())
            base_refit[group] = mb
            structural = [c for c in causes if c not in PARAMETER_CAUSES]
            n_struct = max(len(structural), 1)
            for c in structural:
                f = self.fit_set(group, frozenset({c}), warm=mb.P, extra_free=base_keys)
                cand = self.judge(Candidate(c, f, mb, self.q(c)), n_struct, full=False)
                alone = self.fit_set(group, frozenset({c}), warm=m0.P)
                solo = self.judge(Candidate(c, alone, m0, self.q(c)), n_struct, full=False)
                if cand.passed["likelihood_ratio"] or solo.passed["likelihood_ratio"]:
                    candidates[group].append(c)
                else:
                    screened_out[c] = (
                        f"explains nothing the simulation as given or a refit of its base "
                        f"parameters leaves (likelihood ratio {solo.lr:.1f} alone, {cand.lr:.1f} "
                        f"after the refit; critical {cand.lr_crit:.1f})"
                    )
            candidates[group] = [c for c in causes if c in PARAMETER_CAUSES] + candidates[group]
            log.append(f"{group}: screened in {candidates[group]}")

        accepted: dict[str, list[str]] = {"attitude": [], "acc": []}
        current: dict[str, FitResult] = {}
        evidence: dict[str, Candidate] = {}
        for group in ("attitude", "acc"):
            if group not in self.fitters:
                continue
            current[group] = self.fit_set(group, frozenset())
        for step in range(self.gates.max_effects):
            progress = False
            for group in ("attitude", "acc"):
                if group not in self.fitters or not candidates[group]:
                    continue
                S = frozenset(accepted[group])
                left = [c for c in candidates[group] if c not in S]
                if not left:
                    continue
                K = max(K_total - sum(len(v) for v in accepted.values()), 1)
                cands = []
                for c in left:
                    f = self.fit_set(group, S | {c}, warm=current[group].P)
                    cands.append(self.judge(Candidate(c, f, current[group], self.q(c)), K, False))
                cands.sort(key=lambda x: -x.bic)
                for cand in cands:
                    if not (
                        cand.passed["likelihood_ratio"] and cand.passed["information_criterion"]
                    ):
                        continue
                    cand = self.judge(cand, K, True)
                    log.append(
                        f"{group} step {step}: {cand.cause} lr {cand.lr:.1f} "
                        f"(crit {cand.lr_crit:.1f}) bic {cand.bic:.1f} gates {cand.passed}"
                    )
                    if cand.accepted:
                        accepted[group].append(cand.cause)
                        current[group] = cand.fit
                        evidence[cand.cause] = cand
                        progress = True
                        break
            if not progress:
                break

        # backward pass
        for group in ("attitude", "acc"):
            changed = True
            while changed and len(accepted[group]) > 0:
                changed = False
                S = frozenset(accepted[group])
                full = self.fit_set(group, S, warm=current[group].P)
                weakest: tuple[float, str] | None = None
                for c in sorted(S):
                    small = self.fit_set(group, S - {c}, warm=full.P)
                    cand = self.judge(Candidate(c, full, small, self.q(c)), len(S), False)
                    ok = cand.passed["likelihood_ratio"] and cand.passed["information_criterion"]
                    if not ok and (weakest is None or cand.bic < weakest[0]):
                        weakest = (cand.bic, c)
                if weakest is not None:
                    accepted[group].remove(weakest[1])
                    log.append(f"{group}: backward pass removes {weakest[1]}")
                    changed = True
                current[group] = self.fit_set(group, frozenset(accepted[group]), warm=full.P)

        strength: dict[str, float] = {}
        drop_fits: dict[str, FitResult] = {}
        rivals: dict[str, list[tuple[str, float, FitResult]]] = {}
        for group in ("attitude", "acc"):
            S = frozenset(accepted[group])
            if not S:
                continue
            full = current[group]
            for c in sorted(S):
                small = self.fit_set(group, S - {c}, warm=full.P)
                drop_fits[c] = small
                cand = self.judge(Candidate(c, full, small, self.q(c)), len(S), False)
                strength[c] = cand.bic
                ev = evidence.get(c)
                if ev is not None:
                    ev.lr, ev.bic = cand.lr, cand.bic
                rivals[c] = self._rivals(group, c, S, small, full, cand.bic, candidates[group])
        order = sorted(strength, key=lambda c: -strength[c])
        return Selection(
            accepted=order,
            final=current,
            strength=strength,
            evidence=evidence,
            drop_fits=drop_fits,
            rivals=rivals,
            screened_out=screened_out,
            base_refit=base_refit,
            log=log,
        )

    def _rivals(
        self,
        group: str,
        c: str,
        S: frozenset[str],
        small: FitResult,
        full: FitResult,
        bic_c: float,
        pool: Sequence[str],
    ) -> list[tuple[str, float, FitResult]]:
        out = []
        for alt in pool:
            if alt in S:
                continue
            f = self.fit_set(group, (S - {c}) | {alt}, warm=small.P)
            cand = self.judge(Candidate(alt, f, small, self.q(alt)), 1, False)
            if bic_c - cand.bic >= self.gates.ambiguity_bic:
                continue
            # the validation logs may still tell them apart
            chans = self._primary(c)
            y, e_alt, _ = self.val_residuals(f.P, chans)
            _, e_c, _ = self.val_residuals(full.P, chans)
            bg = block_bootstrap_gain(
                y, e_alt, e_c, self.block_rows(chans), self.gates.boot_samples, self.rng
            )
            if bg.gain > max(self.gates.boot_z * bg.std, self.gates.min_gain):
                continue
            out.append((alt, cand.bic, f))
        return out
