"""What the obstacle constraints are tightened by beyond the GP: model error and sampling.

The chance constraint (:mod:`companion.mpcc.constraints`) keeps the *predicted* position
``p ~ N(p_hat, Sigma)`` clear of the obstacle. Two things it does not see on its own:

* **Model error left over.** ``Sigma`` comes from the GP's variance only; the nominal (or
  identified) model, its attitude delay and whatever the GP mean misses leave a prediction
  error the GP does not know of. It is measured in flight: every plan predicts the position at
  lead times ``j dt`` (``j = 1..J``, the delay segment included) and
  :class:`~companion.mpcc.controller.PredictionTracker` scores the prediction when that time
  comes, adding the outer product ``e e^T`` of the horizontal error ``e`` to ``S(j)``.
  :class:`ModelError` turns those tallies into a horizontal error second moment per lead time
  (bias included: it is ``E[e e^T]``, not a centred covariance), shrunk towards a prior with
  ``prior_weight`` pseudo-samples::

      C(j) = (n0 prior(j)^2 I + S(j)) / (n0 + count(j))              [m^2]
      prior(j) = floor + accel / 2 (j dt)^2                          [m]

  ``accel`` [m/s^2] is a residual acceleration the model is assumed to miss before anything
  was measured; the prior puts the whole of it on each axis (its direction is unknown), so
  ``a^T C a`` over-states it rather than under-states it. ``C`` is added to the position
  covariance the constraints see.
* **Clearance between samples.** The constraint holds at the stage points, ``dt`` apart. Two
  points outside a circle of radius ``b`` can have a chord that cuts it by the sagitta
  ``b - sqrt(b^2 - (d/2)^2)`` (``d`` the distance between them), and the flown curve bows
  from the chord by at most ``a_max dt^2 / 8`` (``a_max`` the largest horizontal
  acceleration the commands allow). :func:`sampling_margin` is their sum.
* **Tails heavier than Gaussian.** ``C`` matches the error's second moment, but the
  constraints read a Gaussian quantile ``z_{1-delta}`` off it. Where the model errs in bursts
  (on PX4 SIH, in the fast turns round the obstacle) more than ``delta`` of the errors lie
  beyond ``z_{1-delta}`` standard deviations. :class:`QuantileCalibration` scores every
  prediction towards the nearest obstacle, ``-n . e / sqrt(n^T C n)`` (``n`` the unit vector
  from the obstacle's centre to the predicted point, :func:`normal_scores`), and scales the
  covariance by ``kappa^2`` with ``kappa = max(1, q / z_{1-delta})``, ``q`` the split-conformal
  ``1 - delta`` quantile of the recent scores (:func:`conformal_quantile`). Gaussian errors
  give ``kappa`` near 1: the constraint is unchanged where ``C`` already keeps its promise.

Units: m, s, m/s^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.special
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ModelErrorPrior:
    """Prior horizontal prediction error: ``floor + accel / 2 * tau^2`` [m] at lead ``tau``.

    ``prior_weight``: how many measured samples the prior counts as (``n0``).
    """

    accel: float = 0.5
    floor: float = 0.01
    prior_weight: float = 20.0

    def __post_init__(self) -> None:
        for name in ("accel", "floor", "prior_weight"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"model-error prior {name} = {v!r}: must be finite and >= 0")

    def rms(self, lead_s: ArrayLike) -> FloatArray:
        """Prior RMS error [m] at lead times ``lead_s`` [s]."""
        tau = np.asarray(lead_s, dtype=np.float64)
        out: FloatArray = self.floor + 0.5 * self.accel * tau**2
        return out


class ModelError:
    """Horizontal prediction-error variance per lead time (module docstring).

    ``dt`` [s] the lead-time step of the tallies (the tracker's), ``prior`` the prior.
    """

    def __init__(self, dt: float, prior: ModelErrorPrior | None = None) -> None:
        if not dt > 0:
            raise ValueError(f"dt = {dt!r}: must be > 0 s")
        self.dt = float(dt)
        self.prior = prior or ModelErrorPrior()

    def covariance(self, outer: ArrayLike, count: ArrayLike, lead_s: ArrayLike) -> FloatArray:
        """Error second moments (M, 2, 2) [m^2] at lead times ``lead_s`` (M,) [s] from the
        tallies ``outer`` (J, 2, 2) and ``count`` (J,) per lead step ``j dt`` (``j = 1..J``),
        linearly interpolated in the lead time; beyond ``J dt`` the last step's moment grows
        like the prior's square, before ``dt`` it shrinks like it."""
        S = np.asarray(outer, dtype=np.float64)
        n = np.asarray(count, dtype=np.float64)
        tau = np.atleast_1d(np.asarray(lead_s, dtype=np.float64))
        if S.ndim != 3 or S.shape[1:] != (2, 2) or n.shape != S.shape[:1] or n.size == 0:
            raise ValueError(f"tallies {S.shape}, {n.shape}: need (J, 2, 2) and (J,), J >= 1")
        leads = self.dt * np.arange(1, n.size + 1)
        n0 = self.prior.prior_weight
        prior = self.prior.rms(leads) ** 2
        per = (n0 * prior[:, None, None] * np.eye(2) + S) / np.maximum(n0 + n, 1e-12)[:, None, None]
        out = np.empty((tau.size, 2, 2))
        for i in range(2):
            for j in range(2):
                out[:, i, j] = np.interp(tau, leads, per[:, i, j])
        scale = np.ones_like(tau)
        hi, lo = tau > leads[-1], tau < leads[0]
        scale[hi] = (self.prior.rms(tau[hi]) / self.prior.rms(leads[-1])) ** 2
        scale[lo] = (self.prior.rms(tau[lo]) / self.prior.rms(leads[0])) ** 2
        result: FloatArray = out * scale[:, None, None]
        return result


def sampling_margin(
    positions: ArrayLike, clearance: float, accel_max: float, dt: float
) -> FloatArray:
    """Extra clearance [m] per stage point (N,) for the gap between stage points.

    ``positions`` (N, 2+) consecutive predicted positions [m], ``clearance`` the radius ``b``
    [m] the points are kept out of, ``accel_max`` [m/s^2] the largest horizontal acceleration,
    ``dt`` [s] the stage step. Each point takes the larger sagitta of its two neighbouring
    chords plus the bow ``accel_max dt^2 / 8``.
    """
    P = np.atleast_2d(np.asarray(positions, dtype=np.float64))[:, :2]
    if not clearance > 0:
        raise ValueError(f"clearance = {clearance!r}: must be > 0 m")
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1) if len(P) > 1 else np.zeros(0)
    half = np.minimum(seg / 2.0, clearance)
    sag = clearance - np.sqrt(clearance**2 - half**2)
    per = np.zeros(len(P))
    if sag.size:
        per[:-1] = sag
        per[1:] = np.maximum(per[1:], sag)
    out: FloatArray = per + accel_max * dt**2 / 8.0
    return out


def conformal_quantile(scores: ArrayLike, level: float) -> float:
    """Split-conformal ``level`` quantile of ``scores`` (n,): the ``ceil((n + 1) level)``-th
    smallest, ``inf`` when ``n`` is too small for it to exist (``n < level / (1 - level)``).

    With exchangeable scores a new one lies at or below it with probability >= ``level``.
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level = {level!r}: must be in (0, 1)")
    v = np.asarray(scores, dtype=np.float64).reshape(-1)
    rank = math.ceil((v.size + 1) * level)
    if rank > v.size:
        return math.inf
    return float(np.partition(v, rank - 1)[rank - 1])


def normal_scores(
    predicted: ArrayLike, error: ArrayLike, covariance: ArrayLike, centres: ArrayLike
) -> FloatArray:
    """Normalised errors towards the nearest obstacle (M,) [-].

    ``predicted`` (M, 2) predicted positions [m], ``error`` (M, 2) flown minus predicted [m],
    ``covariance`` (M, 2, 2) the position covariance the prediction came with [m^2],
    ``centres`` (K, 2) obstacle centres [m]. Positive: the vehicle ended closer to the
    obstacle than predicted, in standard deviations along the normal ``n`` (centre to predicted
    point). A point on a centre has no normal and scores 0.
    """
    P = np.asarray(predicted, dtype=np.float64).reshape(-1, 2)
    E = np.asarray(error, dtype=np.float64).reshape(-1, 2)
    S = np.asarray(covariance, dtype=np.float64).reshape(-1, 2, 2)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    if c.size == 0:
        raise ValueError("normal_scores: no obstacle centres")
    d = P[:, None, :] - c[None, :, :]
    rel = d[np.arange(len(P)), np.argmin(np.einsum("mki,mki->mk", d, d), axis=1)]
    norm = np.linalg.norm(rel, axis=1)
    n = np.divide(rel, norm[:, None], out=np.zeros_like(rel), where=norm[:, None] > 1e-9)
    sd = np.sqrt(np.maximum(np.einsum("mi,mij,mj->m", n, S, n), 1e-18))
    out: FloatArray = np.where(norm > 1e-9, -np.einsum("mi,mi->m", n, E) / sd, 0.0)
    return out


class QuantileCalibration:
    """Scale ``kappa`` [-] of the position standard deviation the constraints read
    (module docstring): the recent ``window`` scores, ``kappa = 1`` until ``min_count`` of
    them are in. ``delta`` the collision probability per constraint."""

    def __init__(self, delta: float, window: int = 8000, min_count: int = 400) -> None:
        if not 0.0 < delta < 0.5:
            raise ValueError(f"delta = {delta!r}: must be in (0, 0.5)")
        if not 1 <= min_count <= window:
            raise ValueError(f"min_count = {min_count!r}, window = {window!r}: need 1..window")
        self.delta = float(delta)
        self.z = float(math.sqrt(2.0) * scipy.special.erfinv(1.0 - 2.0 * delta))
        self.min_count = int(min_count)
        self._ring = np.zeros(int(window))
        self._n = 0
        self.scale = 1.0
        self.max_scale = 1.0

    def reset(self) -> None:
        """Forget the scores."""
        self._n = 0
        self.scale = self.max_scale = 1.0

    @property
    def count(self) -> int:
        """Scores held (at most ``window``)."""
        return min(self._n, self._ring.size)

    def update(self, scores: ArrayLike) -> float:
        """Add ``scores`` (M,) [-] and return the new ``kappa``."""
        v = np.asarray(scores, dtype=np.float64).reshape(-1)
        v = v[np.isfinite(v)][-self._ring.size :]
        idx = (self._n + np.arange(v.size)) % self._ring.size
        self._ring[idx] = v
        self._n += v.size
        if self.count >= self.min_count:
            q = conformal_quantile(self._ring[: self.count], 1.0 - self.delta)
            self.scale = max(1.0, q / self.z)
            self.max_scale = max(self.max_scale, self.scale)
        return self.scale


__all__ = [
    "ModelError",
    "ModelErrorPrior",
    "QuantileCalibration",
    "conformal_quantile",
    "normal_scores",
    "sampling_margin",
]
