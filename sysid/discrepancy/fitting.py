"""Residuals of the replay per channel, and the least-squares fit of a set of free parameters.

Channels (residual = measured - simulated):

- ``roll``, ``pitch`` [rad]: free-run replay of the attitude on the airborne samples;
- ``acc_x``, ``acc_y``, ``acc_z`` [m/s^2]: window-mean acceleration, one-step prediction;
- ``pos_x``, ``pos_y``, ``pos_z`` [m]: displacement over the horizon (reported, not fitted).

A fit minimises the sum over the fitted channels of ``SSE_c / sigma_c^2`` (``sigma_c`` a fixed
noise scale per channel, from the roughness of the nominal residual, so that no channel
dominates by its units) with ``scipy.optimize.least_squares`` within the parameters' physical
bounds, from the best of a few starting points. Its log-likelihood is Gaussian with unknown
variance per channel and the *effective* sample size ``n_eff`` of that channel's residual::

    LL = - sum_c n_eff_c / 2 * ln(SSE_c / n_c)

Parameter covariance ``s^2 (J^T J)^-1`` inflated by ``n / n_eff`` (coloured residuals carry
less information than their sample count).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from sysid.discrepancy.catalog import fd_step
from sysid.discrepancy.data import FloatArray, Track
from sysid.discrepancy.model import (
    AXES,
    Context,
    acc_windows,
    predict_displacement,
    simulate_attitude,
)
from sysid.discrepancy.stats import effective_size

ATT_CHANNELS = ("roll", "pitch")
ACC_CHANNELS = ("acc_x", "acc_y", "acc_z")
POS_CHANNELS = ("pos_x", "pos_y", "pos_z")
GROUP_CHANNELS: dict[str, tuple[str, ...]] = {"attitude": ATT_CHANNELS, "acc": ACC_CHANNELS}


@dataclass(frozen=True, slots=True)
class Residuals:
    """Residual pieces (one per track) and measurements per channel."""

    e: dict[str, list[FloatArray]]
    y: dict[str, list[FloatArray]]

    def cat(self, channel: str) -> FloatArray:
        """All residuals of a channel, concatenated."""
        return np.concatenate(self.e[channel]) if self.e[channel] else np.zeros(0)

    def cat_y(self, channel: str) -> FloatArray:
        """All measurements of a channel, concatenated."""
        return np.concatenate(self.y[channel]) if self.y[channel] else np.zeros(0)

    def sse(self, channel: str) -> float:
        e = self.cat(channel)
        return float(e @ e)

    def n(self, channel: str) -> int:
        return int(sum(len(p) for p in self.e[channel]))


class Evaluator:
    """Residuals of the replay on a set of tracks (see the module docstring)."""

    def __init__(self, tracks: Sequence[Track], ctx: Context, channels: Iterable[str]) -> None:
        self.tracks = list(tracks)
        self.ctx = ctx
        self.channels = tuple(channels)

    def residuals(self, P: Mapping[str, float], channels: Iterable[str] | None = None) -> Residuals:
        """Residuals of ``channels`` (default all of this evaluator's) under ``P``."""
        want = tuple(self.channels if channels is None else channels)
        e: dict[str, list[FloatArray]] = {c: [] for c in want}
        y: dict[str, list[FloatArray]] = {c: [] for c in want}
        need_att = any(c in ATT_CHANNELS or c in POS_CHANNELS for c in want)
        need_acc = any(c in ACC_CHANNELS for c in want)
        need_pos = any(c in POS_CHANNELS for c in want)
        for tr in self.tracks:
            att = simulate_attitude(tr, P) if need_att else None
            if att is not None:
                for ax in AXES:
                    c = ax
                    if c in want:
                        m = tr.att_mask
                        e[c].append(tr.cols[ax][m] - att[ax][m])
                        y[c].append(tr.cols[ax][m])
            if need_acc and len(tr.win_start):
                meas, pred = acc_windows(tr, P, self.ctx)
                for i, c in enumerate(ACC_CHANNELS):
                    if c in want:
                        e[c].append(meas[:, i] - pred[:, i])
                        y[c].append(meas[:, i])
            if need_pos and len(tr.pos_start):
                dm, dp = predict_displacement(tr, P, self.ctx, att)
                for i, c in enumerate(POS_CHANNELS):
                    if c in want:
                        e[c].append(dm[:, i] - dp[:, i])
                        y[c].append(dm[:, i])
        return Residuals(e, y)


def roughness_scale(e: FloatArray) -> float:
    """Noise scale of a residual from its second differences (insensitive to smooth model
    error): ``std(e[k] - (e[k-1] + e[k+1]) / 2) / sqrt(1.5)`` for white noise."""
    if len(e) < 5:
        return float(np.std(e)) or 1.0
    d = e[1:-1] - 0.5 * (e[:-2] + e[2:])
    s = float(np.std(d)) / math.sqrt(1.5)
    return s if s > 0.0 else (float(np.std(e)) or 1.0)


@dataclass(frozen=True, slots=True)
class FitResult:
    """A fitted model: all parameters, the free ones, residuals and statistics per channel."""

    P: dict[str, float]
    free: tuple[str, ...]
    channels: tuple[str, ...]
    res: Residuals
    sse: dict[str, float]
    n: dict[str, int]
    n_eff: dict[str, float]
    cov: FloatArray
    success: bool
    message: str = ""
    extra: dict[str, float] = field(default_factory=dict)

    def loglik(self, n_eff: Mapping[str, float] | None = None) -> float:
        """Gaussian log-likelihood with the effective sample sizes (own, or given)."""
        ne = self.n_eff if n_eff is None else n_eff
        total = 0.0
        for c in self.channels:
            if self.n[c] == 0:
                continue
            total -= 0.5 * ne[c] * math.log(max(self.sse[c], 1e-300) / self.n[c])
        return total

    def se(self, key: str) -> float:
        """Standard error of a free parameter (inf if not free or singular)."""
        if key not in self.free:
            return math.inf
        i = self.free.index(key)
        v = float(self.cov[i, i])
        return math.sqrt(v) if v >= 0.0 and math.isfinite(v) else math.inf

    @property
    def n_eff_total(self) -> float:
        return float(sum(self.n_eff[c] for c in self.channels))


def delta_loglik(small: FitResult, big: FitResult) -> float:
    """``LL(big) - LL(small)`` with the big model's effective sample sizes."""
    total = 0.0
    for c in big.channels:
        if big.n[c] == 0 or small.n.get(c, 0) == 0:
            continue
        total += 0.5 * big.n_eff[c] * math.log(max(small.sse[c], 1e-300) / max(big.sse[c], 1e-300))
    return total


class Fitter:
    """Least-squares fits of parameter subsets on one group of channels."""

    def __init__(
        self,
        ev: Evaluator,
        channels: Sequence[str],
        sigma: Mapping[str, float],
        bounds: Mapping[str, tuple[float, float]],
        neff_max_lag: int,
    ) -> None:
        self.ev = ev
        self.channels = tuple(channels)
        self.sigma = dict(sigma)
        self.bounds = dict(bounds)
        self.neff_max_lag = neff_max_lag
        self.h = ev.tracks[0].h if ev.tracks else 0.02

    def vector(self, P: Mapping[str, float]) -> FloatArray:
        """Stacked weighted residual of the group's channels."""
        r = self.ev.residuals(P, self.channels)
        parts = [r.cat(c) / self.sigma[c] for c in self.channels]
        return np.concatenate(parts) if parts else np.zeros(0)

    def cost(self, P: Mapping[str, float]) -> float:
        v = self.vector(P)
        return float(v @ v)

    def evaluate(
        self, P: Mapping[str, float], free: Sequence[str] = (), cov: FloatArray | None = None
    ) -> FitResult:
        """Statistics of ``P`` (no optimisation)."""
        r = self.ev.residuals(P, self.channels)
        sse = {c: r.sse(c) for c in self.channels}
        n = {c: r.n(c) for c in self.channels}
        ne = {c: effective_size(r.e[c], self.neff_max_lag) for c in self.channels}
        k = len(free)
        return FitResult(
            dict(P),
            tuple(free),
            self.channels,
            r,
            sse,
            n,
            ne,
            cov if cov is not None else np.full((k, k), np.inf),
            True,
        )

    def fit(
        self,
        P0: Mapping[str, float],
        free: Sequence[str],
        starts: Sequence[Mapping[str, float]] = (),
        max_nfev: int = 60,
    ) -> FitResult:
        """Fit ``free`` from ``P0`` (and each of ``starts``, overriding some values; the start
        with the lowest cost is refined)."""
        free = tuple(free)
        if not free:
            return self.evaluate(P0)
        base = dict(P0)
        cands = [base] + [{**base, **s} for s in starts]
        if len(cands) > 1:
            costs = [self.cost(self._clip(c, free)) for c in cands]
            best = cands[int(np.argmin(costs))]
        else:
            best = base
        best = self._clip(best, free)
        lo = np.array([self.bounds[k][0] for k in free])
        hi = np.array([self.bounds[k][1] for k in free])
        x0 = np.clip(np.array([best[k] for k in free]), lo, hi)
        m_ref = self.ev.ctx.m_body
        steps = np.array([fd_step(k, best[k], m_ref, self.h) for k in free])

        def fun(x: FloatArray) -> FloatArray:
            Q = dict(best)
            Q.update(zip(free, x.tolist(), strict=True))
            return self.vector(Q)

        def jac(x: FloatArray) -> FloatArray:
            f0 = fun(x)
            J = np.empty((len(f0), len(x)))
            for i in range(len(x)):
                xi = x.copy()
                s = steps[i]
                if xi[i] + s > hi[i]:
                    s = -s
                xi[i] += s
                J[:, i] = (fun(xi) - f0) / s
            return J

        try:
            sol = least_squares(
                fun,
                x0,
                jac=jac,
                bounds=(lo, hi),
                method="trf",
                x_scale=np.maximum(steps * 100.0, 1e-12),
                max_nfev=max_nfev,
                xtol=1e-10,
                ftol=1e-10,
            )
            x = sol.x
            ok = bool(sol.status > 0)
            msg = str(sol.message)
            J = np.asarray(sol.jac, dtype=np.float64)
        except (ValueError, np.linalg.LinAlgError) as exc:
            x = x0
            ok = False
            msg = str(exc)
            J = jac(x0)
        P = dict(best)
        P.update(zip(free, x.tolist(), strict=True))
        res = self.evaluate(P, free)
        N = sum(res.n.values())
        w_sse = sum(res.sse[c] / self.sigma[c] ** 2 for c in self.channels)
        dof = max(N - len(free), 1)
        s2 = w_sse / dof
        ratio = N / max(res.n_eff_total, 1.0)
        cov: FloatArray
        try:
            cov = np.asarray(np.linalg.pinv(J.T @ J) * s2 * ratio, dtype=np.float64)
        except np.linalg.LinAlgError:
            cov = np.full((len(free), len(free)), np.inf)
        return FitResult(
            res.P, free, res.channels, res.res, res.sse, res.n, res.n_eff, cov, ok, msg
        )

    def _clip(self, P: Mapping[str, float], free: Sequence[str]) -> dict[str, float]:
        out = dict(P)
        for k in free:
            lo, hi = self.bounds[k]
            out[k] = min(max(out[k], lo), hi)
        return out
