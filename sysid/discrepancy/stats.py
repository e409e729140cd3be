"""Residual statistics: fit %, correlation with confidence bands (as MATLAB ``resid``),
effective sample size, binned signature tests, block bootstrap.

All functions take plain arrays. Residuals are measured minus simulated (or predicted).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats

FloatArray = NDArray[np.float64]


def fit_percent(y: FloatArray, e: FloatArray) -> float:
    """MATLAB ``compare`` fit [%] from the measurement ``y`` and the residual ``e``: ``100 (1 -
    ||e|| / ||y - mean(y)||)``; columns of 2-D arrays are centred separately and stacked."""
    yc = y - y.mean(axis=0)
    den = float(np.sqrt(np.sum(yc * yc)))
    if den == 0.0 or not math.isfinite(den):
        return float("nan")
    return 100.0 * (1.0 - float(np.sqrt(np.sum(e * e))) / den)


def autocorr(e: FloatArray, max_lag: int) -> FloatArray:
    """Normalised autocorrelation of ``e`` at lags 0..max_lag (biased estimator, as resid)."""
    x = e - e.mean()
    n = len(x)
    den = float(x @ x)
    if den == 0.0 or n < 2:
        return np.zeros(max_lag + 1)
    out = np.array([float(x[: n - k] @ x[k:]) / den if k < n else 0.0 for k in range(max_lag + 1)])
    return out


def crosscorr(u: FloatArray, e: FloatArray, max_lag: int) -> tuple[FloatArray, FloatArray]:
    """Normalised cross-correlation ``r(k) = sum u[t] e[t + k]`` for lags -max_lag..max_lag
    (positive lag: the residual after the input, as resid)."""
    a = u - u.mean()
    b = e - e.mean()
    n = len(a)
    den = math.sqrt(float(a @ a) * float(b @ b))
    lags = np.arange(-max_lag, max_lag + 1)
    if den == 0.0:
        return lags.astype(np.float64), np.zeros(len(lags))
    vals = []
    for k in lags:
        if k >= 0:
            vals.append(float(a[: n - k] @ b[k:]) if k < n else 0.0)
        else:
            vals.append(float(a[-k:] @ b[: n + k]) if -k < n else 0.0)
    return lags.astype(np.float64), np.asarray(vals) / den


def confidence_band(n: int, level: float = 0.99) -> float:
    """Half-width of the band a white residual's correlation stays in (``z / sqrt(n)``); MATLAB
    resid draws the 99 % band."""
    return float(stats.norm.ppf(0.5 + level / 2.0)) / math.sqrt(max(n, 1))


def effective_size(pieces: Sequence[FloatArray], max_lag: int) -> float:
    """Effective number of independent samples of residual pieces (one per segment or log):
    ``n / (1 + 2 sum_k (1 - k / K) rho_k)`` (Bartlett weights), each piece between 1 and n."""
    total = 0.0
    for e in pieces:
        n = len(e)
        if n < 3:
            total += n
            continue
        K = min(max_lag, n - 2)
        r = autocorr(e, K)
        w = 1.0 - np.arange(1, K + 1) / (K + 1)
        s = 1.0 + 2.0 * float(np.sum(w * r[1:]))
        total += min(max(n / s, 1.0), float(n)) if s > 0 else float(n)
    return total


def binned_test(
    e: FloatArray, x: FloatArray, neff_ratio: float, edges_q: Sequence[float] | None = None
) -> tuple[float, float, int]:
    """Do the residual's bin means depend on the signature variable ``x``? Chi-square of the
    bin means against the overall mean, standard errors inflated by ``1 / neff_ratio``.

    Bins at quantiles ``edges_q`` of x (default 0, .02, .1, .25, .5, .75, .9, .98, 1: both tails
    kept, where most effects show). Returns (statistic, p-value, degrees of freedom).
    """
    if edges_q is None:
        edges_q = (0.0, 0.02, 0.1, 0.25, 0.5, 0.75, 0.9, 0.98, 1.0)
    ok = np.isfinite(e) & np.isfinite(x)
    e, x = e[ok], x[ok]
    if len(e) < 20 or float(np.ptp(x)) == 0.0:
        return 0.0, 1.0, 0
    edges = np.unique(np.quantile(x, edges_q))
    if len(edges) < 3:
        return 0.0, 1.0, 0
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    sd = float(np.std(e))
    if sd == 0.0:
        return 0.0, 1.0, 0
    mean = float(np.mean(e))
    chi = 0.0
    k = 0
    for b in range(len(edges) - 1):
        sel = idx == b
        nb = int(sel.sum())
        if nb < 5:
            continue
        se = sd / math.sqrt(max(nb * neff_ratio, 1.0))
        chi += ((float(np.mean(e[sel])) - mean) / se) ** 2
        k += 1
    dof = max(k - 1, 1)
    return chi, float(stats.chi2.sf(chi, dof)), dof


def mean_test(e: FloatArray, neff_ratio: float) -> tuple[float, float, int]:
    """Is the residual's mean zero? (z^2 statistic, p-value, 1)."""
    e = e[np.isfinite(e)]
    if len(e) < 5:
        return 0.0, 1.0, 1
    sd = float(np.std(e))
    if sd == 0.0:
        return 0.0, 1.0, 1
    z = float(np.mean(e)) / (sd / math.sqrt(max(len(e) * neff_ratio, 1.0)))
    return z * z, float(stats.chi2.sf(z * z, 1)), 1


@dataclass(frozen=True, slots=True)
class BootGain:
    """Validation-fit gain [%-points] of one model over another and its bootstrap spread."""

    before: float
    after: float
    gain: float
    std: float


def block_bootstrap_gain(
    y: FloatArray,
    e0: FloatArray,
    e1: FloatArray,
    block: int,
    samples: int,
    rng: np.random.Generator,
) -> BootGain:
    """Fit % of the residuals ``e0`` (before) and ``e1`` (after) on the measurement ``y`` (rows
    are samples), and the standard deviation of the gain under a moving-block bootstrap (blocks
    of ``block`` rows, resampled with replacement: keeps the residuals' autocorrelation).

    The replicates keep the whole sample's normalisation ``||y - mean(y)||``: the fit is a
    residual norm on a fixed scale, and a signal that hardly varies (a hover) would otherwise
    make the replicates' fits, and so the spread, explode."""
    n = len(y)
    before = fit_percent(y, e0)
    after = fit_percent(y, e1)
    if n < 2 * block or block < 1:
        return BootGain(before, after, after - before, float("inf"))
    nb = math.ceil(n / block)
    starts_all = rng.integers(0, n - block + 1, size=(samples, nb))
    offs = np.arange(block)
    yc = y - y.mean(axis=0)
    den = float(np.sqrt(np.sum(yc * yc)))
    if den == 0.0 or not math.isfinite(den):
        return BootGain(before, after, after - before, float("inf"))
    gains = np.empty(samples)
    for s in range(samples):
        idx = (starts_all[s][:, None] + offs[None, :]).ravel()[:n]
        n0 = float(np.sqrt(np.sum(e0[idx] ** 2)))
        n1 = float(np.sqrt(np.sum(e1[idx] ** 2)))
        gains[s] = 100.0 * (n0 - n1) / den
    return BootGain(before, after, after - before, float(np.std(gains)))


def regime_table(
    e: FloatArray, x: FloatArray, edges_q: Sequence[float] = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0)
) -> list[dict[str, float]]:
    """Residual statistics in bins of a regime variable ``x``: range, count, mean, RMS."""
    ok = np.isfinite(e) & np.isfinite(x)
    e, x = e[ok], x[ok]
    out: list[dict[str, float]] = []
    if len(e) == 0:
        return out
    edges = np.unique(np.quantile(x, edges_q))
    if len(edges) < 2:
        return [
            {
                "lo": float(x[0]),
                "hi": float(x[0]),
                "n": float(len(e)),
                "mean": float(e.mean()),
                "rms": float(np.sqrt(np.mean(e * e))),
            }
        ]
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    for b in range(len(edges) - 1):
        sel = idx == b
        if not sel.any():
            continue
        eb = e[sel]
        out.append(
            {
                "lo": float(edges[b]),
                "hi": float(edges[b + 1]),
                "n": float(sel.sum()),
                "mean": float(eb.mean()),
                "rms": float(np.sqrt(np.mean(eb * eb))),
            }
        )
    return out
