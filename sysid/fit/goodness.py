"""Goodness of fit as MATLAB's ``compare`` reports it (thesis Table 1-3).

``fit = (1 - NRMSE) * 100`` [%] with ``NRMSE = ||y - yhat|| / ||y - mean(y)||`` (2-norms over
the samples, per output channel): 100 % is a perfect prediction, 0 % is no better than the
constant mean of the measurement, and the value is unbounded below (a prediction worse than the
mean is negative).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sysid.errors import SysidError

FloatArray = NDArray[np.float64]


class FitError(SysidError, ValueError):
    """Data unfit for identification or evaluation; the root of the fit errors."""


class GoodnessError(FitError):
    """Inputs for which the fit is undefined (shapes, non-finite values, constant data)."""


def _pair(y: ArrayLike, yhat: ArrayLike, ndim: int) -> tuple[FloatArray, FloatArray]:
    ya = np.asarray(y, dtype=np.float64)
    yh = np.asarray(yhat, dtype=np.float64)
    if ya.shape != yh.shape:
        raise GoodnessError(f"measured shape {ya.shape} != predicted shape {yh.shape}")
    if ya.ndim != ndim or ya.shape[0] < 2:
        want = "(n,)" if ndim == 1 else "(n, channels)"
        raise GoodnessError(f"expected shape {want} with n >= 2 samples, got {ya.shape}")
    for name, a in (("measured", ya), ("predicted", yh)):
        bad = np.flatnonzero(~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1))
        if bad.size:
            raise GoodnessError(f"{name} output is not finite at sample {int(bad[0])}")
    return ya, yh


def _nrmse(ya: FloatArray, yh: FloatArray) -> FloatArray:
    num = np.linalg.norm(ya - yh, axis=0)
    den = np.linalg.norm(ya - ya.mean(axis=0), axis=0)
    if np.any(den == 0.0):
        raise GoodnessError("the measured output is constant: the normalised fit is undefined")
    out: FloatArray = np.asarray(num / den, dtype=np.float64)
    return out


def nrmse(y: ArrayLike, yhat: ArrayLike) -> float:
    """``||y - yhat|| / ||y - mean(y)||`` of one output channel (1-D arrays)."""
    return float(_nrmse(*_pair(y, yhat, 1)))


def fit_percent(y: ArrayLike, yhat: ArrayLike) -> float:
    """MATLAB ``compare`` fit [%] of one channel: ``(1 - NRMSE) * 100``."""
    return (1.0 - nrmse(y, yhat)) * 100.0


def fit_percent_channels(y: ArrayLike, yhat: ArrayLike) -> FloatArray:
    """:func:`fit_percent` of each column of (n, channels) arrays."""
    out: FloatArray = (1.0 - _nrmse(*_pair(y, yhat, 2))) * 100.0
    return out
