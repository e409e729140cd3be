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
from collections.abc import Callable, Mapping, Sequence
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
    Residuals,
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


def practically_significant(
    gain: float,
    timing_change: float | None,
    timing_resolution: float,
    effect_ratio: Callable[[], float],
    gates: Gates,
) -> bool:
    """The practical-significance gate: a finding raises its channel's validation fit by
    ``gates.practical_gain`` %-points, or its fitted parameters move the prediction of one of
    its channels by ``gates.practical_floor`` noise floors (``effect_ratio``, called only when
    needed: it replays every log). A cause with timing parameters must also move one of them
    by more than the commands' ``timing_resolution`` [s] (``timing_change`` [s]: their
    largest move, None when it has none): a constant timing offset of a log looks like a
    delay. A timing move alone is not enough (README: with it, a 15 s clean RotorPy control
    named ``thrust_lag``)."""
    if timing_change is not None and timing_change <= timing_resolution:
        return False
    return gain >= gates.practical_gain or effect_ratio() >= gates.practical_floor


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
        """Every cause's bounds, from the catalog: its parameters' (:meth:`ParamSpec.bounds`),
        its per-log event keys' and its other keys' (the ``bounds`` hook)."""
        prob = self.prob
        out: dict[str, tuple[float, float]] = {}
        for cause in CATALOG.values():
            for ps in cause.all_params:
                out[ps.key] = ps.bounds(prob.nominal, prob.ctx.m_body)
            if cause.event is not None:
                for tr in prob.train + prob.validate:
                    (key,) = cause.event.keys([tr])
                    out[key] = cause.event.window(tr)
            if cause.bounds is not None:
                out.update(cause.bounds(prob))
        return out

    def keys(self, cause: str) -> tuple[str, ...]:
        """Model parameters a cause frees: its ``keys`` hook, or its parameters on the testable
        axes and its ``also_free`` keys; then its per-log event keys on the training logs."""
        c = CATALOG[cause]
        if c.keys is not None:
            out = list(c.keys(self))
        else:
            out = [ps.key for ps in c.params if ps.axis is None or ps.axis in self.prob.axes]
            out.extend(k for k in c.also_free if k.rsplit("_", 1)[-1] in self.prob.axes)
        if c.event is not None:
            out.extend(c.event.keys(self.prob.train))
        return tuple(out)

    def q(self, cause: str) -> int:
        return len(self.keys(cause))

    def starts(self, cause: str, P: Mapping[str, float]) -> list[dict[str, float]]:
        """Starting points of a cause's parameters (the catalog's ``starts``; the fit refines
        the best)."""
        c = CATALOG[cause]
        return c.starts(self, P) if c.starts is not None else []

    # -- what the catalog's hooks see (causes.spec.FitView) --------------------------------------

    def train_residuals(self, P: Mapping[str, float], channels: Sequence[str]) -> Residuals:
        """Residuals of ``channels`` on the training logs under ``P``."""
        return self.ev_train.residuals(P, channels)

    def acc_windows(self, tr: Track, P: Mapping[str, float]) -> tuple[FloatArray, FloatArray]:
        """(measured, predicted) window-mean accelerations of ``tr`` [m/s^2]."""
        return acc_windows(tr, P, self.prob.ctx)

    def thrust_windows(self, tr: Track, P: Mapping[str, float]) -> FloatArray:
        """Window-mean thrust acceleration of the vehicle's mass under ``P`` [m/s^2]."""
        return window_mean(thrust_series(tr, P, self.prob.ctx), tr.win_start, tr.window)

    def params_with(self, P: Mapping[str, float], causes: Sequence[str]) -> dict[str, float]:
        """``P`` with the keys of ``causes`` present, at null: 0, or for an event's keys the
        end of its window (no event in the log)."""
        Q = dict(P)
        for c in causes:
            event = CATALOG[c].event
            for k in self.keys(c):
                if k not in Q:
                    if event is not None and k.startswith(event.prefix):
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
            if CATALOG[c].solve is None:  # a linear cause is solved, not started
                starts.extend(self.starts(c, P0))
        linear = [c for c in sorted(causes) if CATALOG[c].solve is not None]
        if linear:
            res = self._fit_with_linear(group, linear, P0, free, starts)
        else:
            res = fitter.fit(P0, free, starts) if free else fitter.evaluate(P0)
        self._cache[key] = res
        return res

    def _solve(self, linear: Sequence[str], P: Mapping[str, float]) -> dict[str, float]:
        Q = dict(P)
        for c in linear:
            solve = CATALOG[c].solve
            if solve is not None:
                Q.update(solve(self, Q))
        return Q

    def _fit_with_linear(
        self,
        group: str,
        linear: Sequence[str],
        P0: Mapping[str, float],
        free: Sequence[str],
        starts: Sequence[Mapping[str, float]],
    ) -> FitResult:
        """Causes that enter linearly (the wind map, the catalog's ``solve``): their keys are
        solved by least squares, the other free parameters fitted in turn (three rounds)."""
        fitter = self.fitters[group]
        lin = {k for c in linear for k in self.keys(c)}
        others = [k for k in free if k not in lin]
        P = self._solve(linear, P0)
        cov_o = np.zeros((0, 0))
        for it in range(3 if others else 1):
            if others:
                r = fitter.fit(
                    P, others, [s for s in starts if not (set(s) & lin)] if it == 0 else []
                )
                P = dict(r.P)
                cov_o = r.cov
            P = self._solve(linear, P)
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
        """The keys of event causes (a payload change) on logs they were not fitted on (the
        catalog's ``event.adapt``): an event's time is not a property of the vehicle."""
        Q = dict(P)
        for cause in CATALOG.values():
            if cause.event is not None:
                Q = cause.event.adapt(self, Q, tracks)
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

        An event (a payload change) gets its time fitted on each validation log (not a vehicle
        property); to keep the comparison fair both residuals then lose their mean per log,
        i.e. the step must beat a free offset per log, which has as many parameters.
        """
        chans = self._primary(cause)
        y, e0, p0 = self.val_residuals(P0, chans)
        _, e1, p1 = self.val_residuals(P1, chans)
        if CATALOG[cause].event is not None:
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
                if c.signature_of is not None:
                    x = c.signature_of(tr, i, P_sig, ctx)
                elif sig == "thrust acceleration":
                    x = window_mean(thrust_series(tr, P_sig, ctx), ws, w)
                elif sig == "thrust command rate":
                    Td = thrust_per_body_mass(tr.Tc, tr.U, P_sig, ctx)
                    x = window_mean(np.gradient(Td, tr.h), ws, w)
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
        if CATALOG[cand.cause].solve is not None:
            # a linear map of many coefficients: their joint test is the likelihood ratio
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
        """The practical-significance gate (:func:`practically_significant`) of ``cand``;
        its figures go to ``cand.ci_detail``."""
        by_key = {ps.key: ps for ps in CATALOG[cand.cause].all_params}
        res = self.prob.timing_resolution
        devs = [
            abs(cand.fit.P[k] - cand.base.P.get(k, self.prob.nominal.get(k, 0.0)))
            for k in self._ci_keys(cand.cause)
            if k in by_key and by_key[k].timing
        ]
        timing_change = max(devs) if devs else None
        if timing_change is not None:
            cand.ci_detail["timing change / timing resolution"] = (timing_change, res)

        def effect_ratio() -> float:
            chans = self._primary(cand.cause)
            moved = self.prediction_change(cand.base.P, cand.fit.P, chans)
            floors = np.array([self.prob.floors.get(c, np.nan) for c in chans])
            ratio = float(np.nanmax(moved / floors)) if np.isfinite(floors).any() else math.inf
            cand.ci_detail["effect / noise floor"] = (ratio, self.gates.practical_floor)
            return ratio

        gain = cand.gain.gain if cand.gain is not None else 0.0
        return practically_significant(gain, timing_change, res, effect_ratio, self.gates)

    def prediction_change(
        self, P0: Mapping[str, float], P1: Mapping[str, float], channels: Sequence[str]
    ) -> FloatArray:
        """RMS change of each channel's prediction from ``P0`` to ``P1`` over every log the
        selection holds (training and validation: the size of an effect is not a test of it,
        and an effect that shows in some flights only is as large as it is there)."""
        sq = np.zeros(len(channels))
        n = 0
        for ev, tracks in ((self.ev_train, self.prob.train), (self.ev_val, self.prob.validate)):
            r0 = ev.residuals(self.adapt_events(P0, tracks), channels)
            r1 = ev.residuals(self.adapt_events(P1, tracks), channels)
            d = np.column_stack([r0.cat(c) - r1.cat(c) for c in channels])
            sq += np.sum(d * d, axis=0)
            n += d.shape[0]
        return np.sqrt(sq / max(n, 1))

    def _ci_keys(self, cause: str) -> tuple[str, ...]:
        """The keys whose interval must exclude the null: not ``also_free``, not an event's."""
        c = CATALOG[cause]
        extra = set(c.also_free)
        prefix = c.event.prefix if c.event is not None else None
        return tuple(
            k
            for k in self.keys(cause)
            if k not in extra and not (prefix is not None and k.startswith(prefix))
        )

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
                for c in causes
                if c in PARAMETER_CAUSES and CATALOG[c].refit
                for k in self.keys(c)
            ]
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

    def _reduces_to(self, alt: str, c: str, f: FitResult) -> bool:
        """True when ``alt`` frees every parameter of ``c`` (it nests it: a second-order loop
        with its time constants free nests a time-constant change) and its own parameters'
        intervals hold their null: then it is ``c`` with nothing added, not a rival."""
        if not set(self.keys(c)) <= set(self.keys(alt)):
            return False
        z = float(stats.norm.isf(self.gates.alpha / 2.0))
        for k in self._ci_keys(alt):
            null = self.prob.nominal.get(k, 0.0)
            if abs(f.P[k] - null) > z * f.se(k):
                return False
        return True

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
            if bic_c - cand.bic >= self.gates.ambiguity_bic or self._reduces_to(alt, c, f):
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
