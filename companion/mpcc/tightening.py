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

Units: m, s, m/s^2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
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


__all__ = ["ModelError", "ModelErrorPrior", "sampling_margin"]
