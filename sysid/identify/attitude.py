"""Attitude (thesis eq. 1-9): first order plus delay per axis, one log or several jointly.

Per axis on the airborne span of each log (:func:`airborne`): one
training log is fitted by :func:`sysid.fit.fit_foptd`; several are fitted jointly
(:func:`fit_foptd_segments`: every log simulated from its own measured first angle, one output
error summed over the logs, the same delay search and intervals). Validation simulates the model
on each validation log from its measured first angle. A fit over several logs is pooled:
``(1 - sqrt(sum ||y - yhat||^2) / sqrt(sum ||y - mean_log(y)||^2)) * 100`` (each log about its
own mean), which is MATLAB's ``compare`` fit for one log.

The vehicle file has one delay for both axes: when the axes' delays differ, the common delay
minimises the sum of both axes' output-error costs, each normalised by its own minimum, and the
axis whose delay moved is refitted at it (``k``, ``tau`` in the vehicle file then differ from
those in ``fit.json``, which are each axis' own best fit; the report says so).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats
from scipy.optimize import least_squares

from sysid.fit import (
    FitError,
    FoptdFit,
    fit_foptd,
    simulate_foptd,
)
from sysid.fit.foptd import AXES as FIT_AXES
from sysid.fit.foptd import TAU_BOUNDS_S
from sysid.identify.classify import FlightData
from sysid.logs import airborne

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Trace:
    """Measured vs model on one log: ``t`` [s], ``y`` measured, ``yhat`` model, ``u`` the
    input (attitude command [rad], or ``T_d`` [m/s^2] for thrust), ``fit`` [%]; ``group``
    labels a sub-set (the added mass of a hover log)."""

    path: str
    t: FloatArray
    y: FloatArray
    yhat: FloatArray
    u: FloatArray
    fit: float
    group: str = ""


def pooled_fit(ys: Sequence[FloatArray], yhats: Sequence[FloatArray]) -> float:
    """Fit [%] over several logs, each about its own mean (module docstring)."""
    num = sum(float(np.sum((y - yh) ** 2)) for y, yh in zip(ys, yhats, strict=True))
    den = sum(float(np.sum((y - y.mean()) ** 2)) for y in ys)
    if den == 0.0:
        raise FitError("the measured output is constant on every log: the fit is undefined")
    return (1.0 - math.sqrt(num / den)) * 100.0


def _segment_check(segments: Sequence[tuple[FloatArray, FloatArray]], need: int) -> None:
    if not segments:
        raise FitError("no data segments")
    for i, (u, y) in enumerate(segments):
        if u.shape != y.shape or u.ndim != 1:
            raise FitError(f"segment {i}: u and y must be 1-D of equal length")
        if u.size < need:
            raise FitError(f"segment {i}: {u.size} samples, need at least {need}")
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
            raise FitError(f"segment {i}: non-finite values")
    if all(np.ptp(u) == 0.0 for u, _ in segments):
        raise FitError("the command is constant on every segment: nothing excites the axis")


def fit_foptd_segments(
    segments: Sequence[tuple[FloatArray, FloatArray]],
    dt: float,
    *,
    max_delay_s: float = 0.3,
    delay_samples: int | None = None,
    confidence: float = 0.95,
) -> FoptdFit:
    """First order plus delay from one or more (command, angle) segments on the grid ``dt``.

    One segment and a free delay: exactly :func:`sysid.fit.fit_foptd`. Otherwise a joint
    output-error fit (each segment simulated from its own first measured angle) with the same
    delay search (``delay_samples`` fixes the delay instead), intervals and pooled fit (module
    docstring).
    """
    if len(segments) == 1 and delay_samples is None:
        u, y = segments[0]
        return fit_foptd(u, y, dt, max_delay_s=max_delay_s, confidence=confidence)
    d_max = round(max_delay_s / dt)
    cands = list(range(d_max + 1)) if delay_samples is None else [int(delay_samples)]
    _segment_check(segments, need=max(cands) + 20)
    longest = max(segments, key=lambda s: s[0].size)
    try:
        first = fit_foptd(longest[0], longest[1], dt, max_delay_s=max_delay_s)
        starts = [(first.k, first.tau), (1.0, 0.1)]
    except FitError:
        starts = [(1.0, 0.1)]
    lo, hi = TAU_BOUNDS_S

    def residual(p: FloatArray, d: int) -> FloatArray:
        parts = [
            simulate_foptd(u, p[0], p[1], d, dt, y0=float(y[0]))[1:] - y[1:] for u, y in segments
        ]
        return np.concatenate(parts)

    costs: list[float] = []
    results: list[Any] = []
    for d in cands:
        best: tuple[float, Any] | None = None
        for k0, tau0 in starts:
            r = least_squares(
                residual,
                np.array([k0, min(max(tau0, lo * 1.01), hi * 0.99)]),
                bounds=([-np.inf, lo], [np.inf, hi]),
                x_scale="jac",
                method="trf",
                args=(d,),
            )
            cost = float(np.sum(r.fun**2))
            if best is None or cost < best[0]:
                best = (cost, r)
        assert best is not None  # starts is never empty
        costs.append(best[0])
        results.append(best[1])
    i_best = int(np.argmin(costs))
    d_best = cands[i_best]
    r = results[i_best]
    k, tau = (float(v) for v in r.x)
    m, p = sum(u.size - 1 for u, _ in segments), 3
    sse = costs[i_best]
    s2 = sse / (m - p)
    J = np.asarray(r.jac, dtype=np.float64)
    try:
        se = np.sqrt(np.maximum(np.diag(s2 * np.linalg.inv(J.T @ J)), 0.0))
    except np.linalg.LinAlgError:
        se = np.array([np.inf, np.inf])
    tq = float(stats.t.ppf(0.5 + confidence / 2.0, m - p))
    if delay_samples is None:
        bound = sse * (1.0 + float(stats.f.ppf(confidence, 1, m - p)) / (m - p))
        inside = [c for c, cost in zip(cands, costs, strict=True) if cost <= bound]
        d_lo, d_hi = min(min(inside), max(d_best - 1, 0)), max(max(inside), d_best + 1)
    else:
        d_lo = d_hi = d_best
    yh = [simulate_foptd(u, k, tau, d_best, dt, y0=float(y[0])) for u, y in segments]
    return FoptdFit(
        k=k,
        tau=tau,
        delay=round(d_best * dt, 12),
        delay_samples=d_best,
        dt=float(dt),
        k_ci=(k - tq * float(se[0]), k + tq * float(se[0])),
        tau_ci=(tau - tq * float(se[1]), tau + tq * float(se[1])),
        delay_ci=(round(d_lo * dt, 12), round(d_hi * dt, 12)),
        fit_train=pooled_fit([y for _, y in segments], yh),
        sse=sse,
        n=m + len(segments),
        confidence=confidence,
        delay_costs=tuple(costs) if delay_samples is None else (),
    )


@dataclass(frozen=True, slots=True)
class AttitudeResult:
    """One axis: its own best ``fit``, the traces and the pooled validation fit [%]."""

    axis: str
    fit: FoptdFit
    train: tuple[Trace, ...]
    validation: tuple[Trace, ...]
    fit_validation: float | None


def _axis_segment(flight: FlightData, axis: str) -> tuple[FloatArray, FloatArray, FloatArray]:
    part = airborne(flight.log)
    cmd, meas = FIT_AXES[axis]
    return np.array(part.t), np.array(part.column(cmd)), np.array(part.column(meas))


def _trace(flight: FlightData, axis: str, fit: FoptdFit) -> Trace:
    t, u, y = _axis_segment(flight, axis)
    yhat = fit.simulate(u, y0=float(y[0]))
    return Trace(str(flight.path), t, y, yhat, u, pooled_fit([y], [yhat]))


def fit_attitude_axis(
    axis: str,
    train: Sequence[FlightData],
    validate: Sequence[FlightData],
    *,
    dt: float,
    max_delay_s: float,
    delay_samples: int | None = None,
) -> AttitudeResult:
    """Identify ``axis`` from the training logs and validate it on the others."""
    segments = [_axis_segment(f, axis)[1:] for f in train]
    fit = fit_foptd_segments(segments, dt, max_delay_s=max_delay_s, delay_samples=delay_samples)
    tr = tuple(_trace(f, axis, fit) for f in train)
    va = tuple(_trace(f, axis, fit) for f in validate)
    fv = pooled_fit([t.y for t in va], [t.yhat for t in va]) if va else None
    return AttitudeResult(axis, fit, tr, va, fv)


def common_delay(results: Mapping[str, AttitudeResult]) -> int:
    """The delay [samples] minimising the axes' summed normalised costs (module docstring)."""
    fits = [r.fit for r in results.values()]
    if len({f.delay_samples for f in fits}) == 1:
        return fits[0].delay_samples
    n = min(len(f.delay_costs) for f in fits)
    total = np.zeros(n)
    for f in fits:
        c = np.asarray(f.delay_costs[:n])
        total += c / max(float(c.min()), 1e-300)
    return int(np.argmin(total))
