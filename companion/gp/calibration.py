"""An honest noise level and a held-out calibration of the GP's latent variance.

**Noise.** Left free, the likelihood noise of the SVGP absorbs whatever the kernel cannot
follow (the sharp edges of a fan's jet): the ELBO explains the misfit as noise, and the latent
variance comes out too small (the truth lay within 2 sigma on only 52-73 % of the grid). The
noise is measured from the data instead, with the first-difference (von Neumann) estimator on
consecutive samples of one flight (at most ``max_gap_s`` apart)::

    sigma_n^2 = mean((d_{i+1} - d_i)^2) / 2        per output [(m/s^2)^2]

Consecutive samples are 0.25 s and about 0.5 m apart, so the field itself changes a little
between them and the estimate is an upper bound of the white part of the noise; it is what
the GP is then trained with, fixed (:class:`companion.gp.svgp.SVGPConfig` ``fixed_noise``).

**Calibration.** Blocked K-fold cross-validation: the samples, in time order, are cut into
``folds * blocks_per_fold`` contiguous blocks dealt round-robin to the folds (held-out samples
are whole stretches of flight, not neighbours of training samples). Each fold's model predicts
its held-out samples; the latent variance scale ``q`` per output is the smallest that puts the
held-out residuals ``r = d - mean`` within the 2-sigma band of a new measurement::

    fraction(|r| <= 2 sqrt(q var_f + sigma_n^2)) = 0.9545      (the Gaussian 2-sigma mass)

(``q >= q_min``: a model that is honest already keeps ``q`` near 1). The map flown and judged
is the one trained on all samples with ``variance_scale = q``.

**How far a calibrated map's grid coverage spreads** (:func:`coverage_if_calibrated`). The
fraction of the grid where the truth lies within 2 sigma is one draw of a spatially correlated
error field, not an average of independent points: with length scales of 4-8 m the 1681 grid
points are worth a few dozen independent ones. If the map were exactly calibrated, the truth
would be a draw from its own posterior, ``truth - mean ~ N(0, C)`` with ``C`` the joint latent
covariance on the grid; the distribution of the coverage of such draws is the range a measured
coverage should fall in (its 2.5-97.5 % interval is the consistency check ``companion train``
reports).

**Correlated samples** (:func:`correlated_noise`, ``companion train --uncertainty
correlated``). The samples' errors are not independent: against the true field the crossing
fans' samples, 0.25 s apart, are correlated at 0.65-0.70 between neighbours, so they carry
about a fifth of the information a white-noise GP counts, and its variance near the data is
too small by as much. The alternative to a fitted scale trains the GP with the noise inflated
by that factor, the correlation estimated from the residuals of a first fit at the samples,
and applies no scale; the held-out coverage is then a check, not a fit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import CompanionError
from companion.gp.model import GPMap

FloatArray = NDArray[np.float64]

TWO_SIGMA_MASS: Final = math.erf(2.0 / math.sqrt(2.0))
"""Probability mass of a Gaussian within 2 sigma (0.9545)."""
NOISE_FLOOR: Final = 1e-4
"""Smallest noise variance used [(m/s^2)^2] (a flight with identical samples)."""

Trainer = Callable[[FloatArray, FloatArray, int], GPMap]
"""``(xy, d, seed) -> map``: how one fold's model is trained."""


class CalibrationError(CompanionError, ValueError):
    """Too few samples or bad arguments for the noise estimate or the calibration."""


def difference_noise(t: ArrayLike, d: ArrayLike, max_gap_s: float = 0.3) -> FloatArray:
    """First-difference noise variance (2,) [(m/s^2)^2] (module docstring).

    ``t`` (N,) [s] the sample times, ``d`` (N, 2) the samples, in the order flown; pairs further
    apart in time than ``max_gap_s``, or not increasing (another flight or segment), are left
    out.
    """
    dv, keep = _consecutive(t, d, max_gap_s)
    diff = np.diff(dv, axis=0)[keep]
    out: FloatArray = np.maximum(0.5 * np.mean(diff**2, axis=0), NOISE_FLOOR)
    return out


def correlated_noise(noise: ArrayLike, lag1: ArrayLike, max_lag1: float = 0.95) -> FloatArray:
    """The white noise variance (2,) that carries the information of samples of noise variance
    ``noise`` (2,) whose errors are correlated at ``lag1`` (2,) between neighbours: for a
    first-order process the samples count ``(1 - r) / (1 + r)`` times as much as independent
    ones, so ``noise (1 + r) / (1 - r)``, ``r = clip(lag1, 0, max_lag1)`` (a negative
    correlation is not credited)."""
    nz = np.asarray(noise, dtype=np.float64)
    r = np.clip(np.asarray(lag1, dtype=np.float64), 0.0, max_lag1)
    if nz.shape != (2,) or r.shape != (2,):
        raise CalibrationError(f"noise {nz.shape}, lag1 {r.shape}: expected (2,) each")
    out: FloatArray = nz * (1.0 + r) / (1.0 - r)
    return out


def _consecutive(
    t: ArrayLike, d: ArrayLike, max_gap_s: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """``d`` (N, 2) as floats and the mask (N - 1,) of the consecutive pairs of one flight:
    increasing times at most ``max_gap_s`` [s] apart (at least 2 of them)."""
    tv = np.asarray(t, dtype=np.float64)
    dv = np.asarray(d, dtype=np.float64)
    if tv.ndim != 1 or dv.shape != (tv.size, 2):
        raise CalibrationError(f"t {tv.shape}, d {dv.shape}: expected (N,) and (N, 2)")
    keep = (np.diff(tv) > 0) & (np.diff(tv) <= max_gap_s)
    if int(keep.sum()) < 2:
        raise CalibrationError(
            f"{int(keep.sum())} consecutive sample pairs within {max_gap_s} s: need at least 2"
        )
    return dv, keep


def error_statistics(
    t: ArrayLike, error: ArrayLike, max_gap_s: float = 0.3
) -> dict[str, FloatArray]:
    """Per output (2,): ``bias`` (mean), ``sd`` and ``lag1`` (the correlation of consecutive
    samples of one flight, :func:`difference_noise`'s pairs) of the samples' errors (N, 2)
    against a known true field, in the samples' units.

    The GP's noise model is white and unbiased: ``bias`` and ``lag1`` near 0. Positively
    correlated errors carry less information than the GP counts, about ``(1 - lag1) / (1 +
    lag1)`` of it for a first-order process, so its variance comes out too small near the data.
    """
    e, keep = _consecutive(t, error, max_gap_s)
    a, b = e[:-1][keep], e[1:][keep]
    lag1 = np.array(
        [float(np.corrcoef(a[:, o], b[:, o])[0, 1]) if np.ptp(a[:, o]) > 0 else 0.0
         for o in range(2)]
    )  # fmt: skip
    return {"bias": e.mean(axis=0), "sd": e.std(axis=0), "lag1": lag1}


def fold_labels(n: int, folds: int, blocks_per_fold: int) -> NDArray[np.int64]:
    """Fold index (N,) of each of ``n`` time-ordered samples: contiguous blocks, round-robin."""
    if folds < 2 or blocks_per_fold < 1 or n < folds * blocks_per_fold:
        raise CalibrationError(
            f"{n} samples, {folds} folds of {blocks_per_fold} blocks: need folds >= 2 and "
            "at least one sample per block"
        )
    out = np.empty(n, dtype=np.int64)
    for b, idx in enumerate(np.array_split(np.arange(n), folds * blocks_per_fold)):
        out[idx] = b % folds
    return out


def variance_scale(
    residual: ArrayLike,
    var_f: ArrayLike,
    noise: ArrayLike,
    level: float = TWO_SIGMA_MASS,
    q_min: float = 0.05,
) -> FloatArray:
    """Per output (2,) the smallest ``q >= q_min`` with ``level`` of the held-out residuals
    (N, 2) within ``2 sqrt(q var_f + noise)`` (``var_f`` (N, 2) latent, ``noise`` (2,))."""
    r = np.abs(np.asarray(residual, dtype=np.float64))
    v = np.asarray(var_f, dtype=np.float64)
    nz = np.asarray(noise, dtype=np.float64)
    if r.shape != v.shape or r.ndim != 2 or r.shape[1] != 2 or nz.shape != (2,):
        raise CalibrationError(f"residual {r.shape}, var_f {v.shape}, noise {nz.shape}")
    if not 0.0 < level < 1.0:
        raise CalibrationError(f"level = {level!r}: must be in (0, 1)")
    out = np.empty(2)
    for o in range(2):
        # q needed by each sample to be covered: (r^2 / 4 - noise) / var_f
        need = (r[:, o] ** 2 / 4.0 - nz[o]) / np.maximum(v[:, o], 1e-12)
        q = float(np.quantile(need, level, method="higher")) * (1.0 + 1e-9)  # rounding
        out[o] = max(q_min, q)
    return out


def coverage(residual: ArrayLike, var: ArrayLike) -> FloatArray:
    """Fraction (2,) of residuals (N, 2) within ``2 sqrt(var)`` (N, 2), per output."""
    r = np.abs(np.asarray(residual, dtype=np.float64))
    v = np.asarray(var, dtype=np.float64)
    out: FloatArray = np.mean(r <= 2.0 * np.sqrt(np.maximum(v, 0.0)), axis=0)
    return out


def coverage_if_calibrated(cov: ArrayLike, draws: int = 2000, seed: int = 0) -> FloatArray:
    """Grid coverages (draws,) that a calibrated map would show (module docstring).

    ``cov`` (M, M, symmetric) is the map's joint latent covariance on the grid. Each draw takes
    a truth error ``e ~ N(0, cov)`` and returns the fraction of points with
    ``|e_i| <= 2 sqrt(cov_ii)``.
    Independent points give a binomial spread about 0.9545; correlated ones a wider one.
    """
    C = np.asarray(cov, dtype=np.float64)
    if C.ndim != 2 or C.shape[0] != C.shape[1] or C.shape[0] == 0:
        raise CalibrationError(f"cov has shape {C.shape}: expected a square (M, M), M >= 1")
    if draws < 1:
        raise CalibrationError(f"draws = {draws}: must be >= 1")
    w, V = np.linalg.eigh(C)  # reads the lower triangle: a symmetric ``cov`` is assumed
    root = V * np.sqrt(np.clip(w, 0.0, None))
    band = 2.0 * np.sqrt(np.maximum(np.diag(C), 0.0))
    e = root @ np.random.default_rng(seed).standard_normal((C.shape[0], draws))
    out: FloatArray = np.mean(np.abs(e) <= band[:, None], axis=0)
    return out


@dataclass(frozen=True, slots=True)
class Calibration:
    """The outcome: ``noise`` (2,) used, ``variance_scale`` (2,) fitted, and the held-out
    coverage of a new measurement's 2-sigma band before (``heldout_raw``) and after
    (``heldout``) scaling; ``folds`` models trained."""

    noise: FloatArray
    variance_scale: FloatArray
    heldout_raw: FloatArray
    heldout: FloatArray
    folds: int


def cross_validate(
    xy: ArrayLike,
    d: ArrayLike,
    noise: ArrayLike,
    train: Trainer,
    *,
    folds: int = 5,
    blocks_per_fold: int = 4,
    seed: int = 0,
) -> Calibration:
    """Blocked K-fold calibration of the latent variance (module docstring).

    ``xy`` (N, 2), ``d`` (N, 2) the samples in time order, ``noise`` (2,) the noise variance
    the models are trained with, ``train`` the trainer (fold ``k`` gets seed ``seed + 1 + k``).
    """
    X = np.asarray(xy, dtype=np.float64)
    Y = np.asarray(d, dtype=np.float64)
    nz = np.asarray(noise, dtype=np.float64)
    labels = fold_labels(X.shape[0], folds, blocks_per_fold)
    resid = np.empty_like(Y)
    var_f = np.empty_like(Y)
    for k in range(folds):
        test = labels == k
        gp = train(X[~test], Y[~test], seed + 1 + k)
        mean, var = gp.predict(X[test])
        resid[test] = Y[test] - mean
        var_f[test] = var
    q = variance_scale(resid, var_f, nz)
    return Calibration(
        noise=nz,
        variance_scale=q,
        heldout_raw=coverage(resid, var_f + nz),
        heldout=coverage(resid, q * var_f + nz),
        folds=folds,
    )


__all__ = [
    "TWO_SIGMA_MASS",
    "Calibration",
    "CalibrationError",
    "correlated_noise",
    "coverage",
    "coverage_if_calibrated",
    "cross_validate",
    "difference_noise",
    "error_statistics",
    "fold_labels",
    "variance_scale",
]
