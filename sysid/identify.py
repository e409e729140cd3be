"""From flight logs to an identified vehicle: choose the logs per model part, fit, validate.

This is what ``sysid fit`` runs (:func:`identify`); :mod:`sysid.report` turns the result into
``vehicle.toml``, ``fit.json``, ``report.md`` and plots.

Which log identifies what (:func:`classify`), per log:

- our MCAP recordings (``companion sysid``) carry metadata: ``axis`` = roll | pitch makes an
  attitude log of that axis, ``mass_added`` a hover-with-weights log, ``routine`` = thrust a
  thrust block-wave log. The metadata is still checked against the data: an axis whose command
  is not excited (:data:`EXCITATION_MIN_DEG`) is refused with the numbers;
- any other log (CSV, ULog, a foreign MCAP) by excitation energy on its airborne span: roll
  (pitch) when the standard deviation of ``roll_cmd`` (``pitch_cmd``) is at least
  :data:`EXCITATION_MIN_DEG` (a log exciting both axes, e.g. a figure-8, is used for both); a
  hover log when it has a ``mass_added`` column; otherwise a thrust (motion) log when the
  standard deviation of ``thrust_cmd`` is at least :data:`THRUST_EXCITATION_MIN`.

Attitude (thesis eq. 1-9) per axis on the airborne span of each log (:func:`airborne`): one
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

Thrust (eq. 1-11):

- hover with weights (the thesis' protocol on the real drone): the steady-hover samples of each
  log (:func:`hover_mask`) with ``T_d`` from the added mass (``form`` "exact" ``g m_tot/m`` by
  default, or eq. 1-12), ``U`` the measured voltage. Needs at least two masses. ``b_T`` is
  identifiable here because the battery drains during each hover (``U`` falls by about 2 V at
  constant ``T_d``); the emulator's truth uses the loaded (sagging) terminal voltage, which is
  the voltage the log carries, so the sag is not a confounder.
- thrust block wave (the thesis' protocol in simulation): ``T_d`` from the motion
  (``(a_z + g + k_D/m v_z) / (cos phi cos theta)``, scaled by ``m_tot/m`` when the log has a
  payload), ``a_z`` the log's ``az`` when present, else the forward difference of ``vz`` (the
  acceleration over the interval the held command acts on); samples within a tilt of
  :data:`TILT_MAX_DEG`, more than 0.3 m above the lowest point and away from the command's jumps
  (:data:`JUMP_MIN`: 1 sample before, 2 after; their timing on the grid is uncertain). Within a
  short flight the voltage varies mostly by the sag, a function of the thrust itself (and the
  5 Hz voltage stream lags it), so ``b_T`` is confounded with ``a_T``: a free fit gives
  ``b_T`` near 0 and a biased slope. Therefore ``b_T`` is held at the hover-identified value,
  else at the prior (``--vehicle``) value, and ``a_T``, ``T_h`` are fitted with it; the free fit
  is kept as a diagnostic.
- both given: the hover map is the result, the block-wave map (with the hover ``b_T``) a
  second opinion. The map without the voltage term is fitted on the same samples.

Errors: a log that cannot be read is an error naming the file (the loaders'
:class:`~companion.telemetry.flightlog.FlightLogError`); a model part that cannot be identified
from the logs given (nothing excites it, a single mass, ...) is not an error: it is listed in
``not_identified`` with the reason, and its parameters stay those of the prior vehicle.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy import stats
from scipy.optimize import least_squares

from companion.config import (
    AttitudeParams,
    ConfigError,
    ThrustParams,
    VehicleParams,
    from_table,
)
from companion.telemetry.flightlog import FlightLog, FlightLogError
from sysid.errors import SysidError
from sysid.fit import (
    FitError,
    FoptdFit,
    ThrustMapFit,
    fit_foptd,
    fit_thrust_map,
    hover_thrust_acceleration,
    simulate_foptd,
    thrust_acceleration_from_motion,
)
from sysid.fit.foptd import AXES as FIT_AXES
from sysid.fit.foptd import TAU_BOUNDS_S
from sysid.fit.thrust import G, HoverForm
from sysid.logs import RepairPolicy, RepairReport, airborne, read_log

logger = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

PARTS: tuple[str, ...] = ("roll", "pitch", "thrust")
"""The model parts ``sysid fit`` identifies."""

Kind = Literal["roll", "pitch", "hover", "thrust"]

EXCITATION_MIN_DEG = 2.0
"""An attitude axis is excited when its command's standard deviation reaches this [deg]."""

THRUST_EXCITATION_MIN = 0.02
"""A foreign log excites thrust when ``thrust_cmd`` varies by this standard deviation [-]."""

HOVER_VZ_MAX = 0.15
"""Steady hover: ``|vz|`` below this [m/s] ..."""

HOVER_DZ_MAX = 0.2
"""... and within this of the log's median airborne altitude [m] ..."""

HOVER_SETTLE_S = 3.0
"""... after this long in the band [s] (the altitude loop settles) ..."""

HOVER_MIN_S = 5.0
"""... in runs of at least this long [s] ..."""

HOVER_END_MARGIN_S = 1.0
"""... without their last second (the mode change of the battery landing shows up in the
thrust command a few samples before the vehicle leaves the band) [s]."""

JUMP_MIN = 0.03
"""A thrust command step of at least this [-] masks the samples around it (motion fit)."""

TILT_MAX_DEG = 45.0
"""Motion samples with a larger tilt are not used for the thrust map [deg]."""

GROUND_CLEARANCE_M = 0.3
"""Motion samples this close to the lowest altitude of the log are not used [m]."""

THRUST_VALID = (0.02, 0.98)
"""Thrust commands outside this range (idle, saturated) are not used [-]."""


class IdentifyError(SysidError, ValueError):
    """Inputs ``sysid fit`` cannot work with (no logs, grids that differ, ...)."""


# -- logs -----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FlightData:
    """One log on the grid and what it is used for.

    ``kinds``: the model parts it identifies; ``reason``: how that was decided (metadata or
    excitation figures), also naming what it is not used for; ``excitation``: std of
    ``roll_cmd``, ``pitch_cmd`` [deg] and ``thrust_cmd`` [-] on the airborne span;
    ``mass_added`` [kg] of a hover log from the metadata (None: from the log's column).
    """

    path: Path
    log: FlightLog
    report: RepairReport
    metadata: Mapping[str, str]
    kinds: tuple[Kind, ...]
    reason: str
    excitation: Mapping[str, float]
    mass_added: float | None = None


def read_metadata(path: Path) -> dict[str, str]:
    """The ``windnav`` metadata of an MCAP file (empty for other files or none)."""
    if path.suffix.lower() != ".mcap":
        return {}
    from mcap.reader import make_reader

    try:
        with path.open("rb") as fh:
            for m in make_reader(fh).iter_metadata():
                if m.name == "windnav":
                    return {str(k): str(v) for k, v in m.metadata.items()}
    except Exception as exc:  # a damaged summary: the log reader reports the file itself
        logger.debug("%s: metadata not readable (%s)", path, exc)
    return {}


def excitation(log: FlightLog) -> dict[str, float]:
    """Std of ``roll_cmd``, ``pitch_cmd`` [deg] and ``thrust_cmd`` [-] on the airborne span."""
    try:
        part = airborne(log)
    except FlightLogError:
        part = log
    return {
        "roll_cmd_std_deg": math.degrees(float(np.std(part.column("roll_cmd")))),
        "pitch_cmd_std_deg": math.degrees(float(np.std(part.column("pitch_cmd")))),
        "thrust_cmd_std": float(np.std(part.column("thrust_cmd"))),
    }


def classify(
    log: FlightLog, metadata: Mapping[str, str]
) -> tuple[tuple[Kind, ...], str, dict[str, float], float | None]:
    """(kinds, reason, excitation, mass_added) of a log; see the module docstring."""
    exc = excitation(log)
    std = {"roll": exc["roll_cmd_std_deg"], "pitch": exc["pitch_cmd_std_deg"]}
    axis = metadata.get("axis")
    if axis is not None:
        if axis not in FIT_AXES:
            return (), f"metadata axis={axis!r} is not roll or pitch: not used", exc, None
        if std[axis] < EXCITATION_MIN_DEG:
            return (
                (),
                f"metadata axis={axis}, but {axis}_cmd varies by only {std[axis]:.2f} deg "
                f"(std, airborne; at least {EXCITATION_MIN_DEG:g} deg needed): not excited, "
                "not used",
                exc,
                None,
            )
        kind: Kind = "roll" if axis == "roll" else "pitch"
        return (kind,), f"metadata axis={axis} ({axis}_cmd std {std[axis]:.1f} deg)", exc, None
    if "mass_added" in metadata:
        try:
            mass = float(metadata["mass_added"])
        except ValueError:
            return (), f"metadata mass_added={metadata['mass_added']!r} is not a number", exc, None
        return ("hover",), f"metadata mass_added={mass:g} kg: hover with weights", exc, mass
    if metadata.get("routine") == "thrust":
        return ("thrust",), "metadata routine=thrust: thrust block wave", exc, None
    kinds: list[Kind] = []
    words: list[str] = []
    for ax in ("roll", "pitch"):
        if std[ax] >= EXCITATION_MIN_DEG:
            kinds.append("roll" if ax == "roll" else "pitch")
            words.append(f"{ax}_cmd std {std[ax]:.1f} deg >= {EXCITATION_MIN_DEG:g}")
        else:
            words.append(f"{ax}_cmd std {std[ax]:.2f} deg < {EXCITATION_MIN_DEG:g}: {ax} not used")
    if log.has("mass_added"):
        kinds.append("hover")
        words.append("has a mass_added column: hover with weights")
    elif exc["thrust_cmd_std"] >= THRUST_EXCITATION_MIN:
        kinds.append("thrust")
        words.append(
            f"thrust_cmd std {exc['thrust_cmd_std']:.3f} >= {THRUST_EXCITATION_MIN:g}: "
            "thrust from motion"
        )
    else:
        words.append(f"thrust_cmd std {exc['thrust_cmd_std']:.3f} < {THRUST_EXCITATION_MIN:g}")
    return tuple(kinds), "by excitation: " + "; ".join(words), exc, None


def load_flight(
    path: Path,
    *,
    dt: float = 0.02,
    column_map: Path | None = None,
    policy: RepairPolicy | None = None,
) -> FlightData:
    """Read ``path`` onto the grid ``dt`` [s] and classify it (errors name the file)."""
    use_map = column_map if path.suffix.lower() == ".csv" else None
    loaded = read_log(path, use_map, dt, policy=policy)
    meta = read_metadata(path)
    kinds, reason, exc, mass = classify(loaded.log, meta)
    return FlightData(path, loaded.log, loaded.report, meta, kinds, reason, exc, mass)


# -- attitude -------------------------------------------------------------------------------------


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


# -- thrust ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ThrustSamples:
    """Thrust-map samples of several logs: ``T_c`` [-], ``T_d`` [m/s^2], ``U`` [V], ``t`` [s],
    ``index`` the log of each sample (into ``paths``), ``groups`` a label per log."""

    kind: str  # "hover" | "motion"
    T_c: FloatArray
    T_d: FloatArray
    U: FloatArray
    t: FloatArray
    index: NDArray[np.int64]
    paths: tuple[str, ...]
    groups: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.T_c.size)

    @classmethod
    def from_columns(
        cls,
        kind: str,
        cols: Mapping[str, Sequence[FloatArray]],
        paths: Sequence[str],
        groups: Sequence[str],
    ) -> ThrustSamples:
        """Concatenate per-log columns ``T_c, T_d, U, t, i`` (``i`` the log index)."""
        return cls(
            kind,
            np.concatenate(cols["T_c"]),
            np.concatenate(cols["T_d"]),
            np.concatenate(cols["U"]),
            np.concatenate(cols["t"]),
            np.concatenate(cols["i"]).astype(np.int64),
            tuple(paths),
            tuple(groups),
        )


def _runs(mask: BoolArray) -> list[tuple[int, int]]:
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def hover_mask(log: FlightLog) -> BoolArray:
    """Steady-hover samples: ``|vz| < HOVER_VZ_MAX``, altitude within ``HOVER_DZ_MAX`` of the
    median airborne altitude, thrust command not idle or saturated, after ``HOVER_SETTLE_S`` and
    before the last ``HOVER_END_MARGIN_S`` of each run, in runs of at least ``HOVER_MIN_S``
    (take-off, settling and the battery landing excluded)."""
    t = log.t
    z, vz, tc = log.column("z"), log.column("vz"), log.column("thrust_cmd")
    flying = tc > THRUST_VALID[0]
    if not np.any(flying):
        return np.zeros(len(t), dtype=bool)
    z_ref = float(np.median(z[flying]))
    ok = (
        flying
        & (tc < THRUST_VALID[1])
        & (np.abs(vz) < HOVER_VZ_MAX)
        & (np.abs(z - z_ref) < HOVER_DZ_MAX)
    )
    out = np.zeros(len(t), dtype=bool)
    for a, b in _runs(ok):
        t0, t1 = t[a] + HOVER_SETTLE_S, t[b - 1] - HOVER_END_MARGIN_S
        if t1 - t0 >= HOVER_MIN_S:
            out[a:b] |= (t[a:b] >= t0) & (t[a:b] <= t1)
    return out


def hover_samples(
    flights: Sequence[FlightData], m_nom: float, form: HoverForm, g: float = G
) -> tuple[ThrustSamples | None, list[str]]:
    """Steady-hover samples of the hover logs (``T_d`` from the added mass); and the problems
    met, one line per log without usable samples."""
    cols: dict[str, list[FloatArray]] = {k: [] for k in ("T_c", "T_d", "U", "t", "i")}
    paths: list[str] = []
    groups: list[str] = []
    problems: list[str] = []
    for f in flights:
        log = f.log
        mask = hover_mask(log)
        if f.mass_added is not None:
            mass = np.full(len(log), f.mass_added)
        elif log.has("mass_added"):
            mass = np.array(log.column("mass_added"))
        else:
            problems.append(f"{f.path}: no added mass (metadata or column)")
            continue
        if np.count_nonzero(mask) < 10:
            problems.append(
                f"{f.path}: no steady hover of {HOVER_MIN_S:g} s (|vz| < {HOVER_VZ_MAX} m/s, "
                f"altitude within {HOVER_DZ_MAX} m of its median)"
            )
            continue
        i = len(paths)
        paths.append(str(f.path))
        ms = np.unique(mass[mask])
        groups.append(", ".join(f"{m:+.2f} kg" for m in ms[:3]) + (" ..." if ms.size > 3 else ""))
        cols["T_c"].append(np.array(log.column("thrust_cmd"))[mask])
        cols["T_d"].append(hover_thrust_acceleration(mass[mask], m_nom, g=g, form=form))
        cols["U"].append(np.array(log.column("voltage"))[mask])
        cols["t"].append(np.array(log.t)[mask])
        cols["i"].append(np.full(int(np.count_nonzero(mask)), float(i)))
    if not paths:
        return None, problems
    return (
        ThrustSamples.from_columns("hover", cols, paths, groups),
        problems,
    )


def motion_samples(
    flights: Sequence[FlightData], vehicle: VehicleParams, g: float = G
) -> tuple[ThrustSamples | None, list[str]]:
    """Thrust-from-motion samples of thrust logs (module docstring); and the problems met."""
    m_nom, k_D = vehicle.body.mass, vehicle.body.drag_kD
    cols: dict[str, list[FloatArray]] = {k: [] for k in ("T_c", "T_d", "U", "t", "i")}
    paths: list[str] = []
    problems: list[str] = []
    for f in flights:
        try:
            log = airborne(f.log)
        except FlightLogError as exc:
            problems.append(f"{f.path}: {exc}")
            continue
        n = len(log)
        dt = log.dt
        if dt is None or n < 20:
            problems.append(f"{f.path}: too short or not on a grid for thrust from motion")
            continue
        vz = np.array(log.column("vz"))
        if log.has("az"):
            az = np.array(log.column("az"))
            valid = np.ones(n, dtype=bool)
        else:  # forward difference: acceleration over [t_i, t_i+1], the held command's interval
            az = np.zeros(n)
            az[:-1] = np.diff(vz) / dt
            valid = np.ones(n, dtype=bool)
            valid[-1] = False
        roll, pitch = np.array(log.column("roll")), np.array(log.column("pitch"))
        tc = np.array(log.column("thrust_cmd"))
        z = np.array(log.column("z"))
        mass = np.array(log.column("mass_added")) if log.has("mass_added") else np.zeros(n)
        tilt_ok = np.cos(roll) * np.cos(pitch) > math.cos(math.radians(TILT_MAX_DEG))
        jumps = np.flatnonzero(np.abs(np.diff(tc)) >= JUMP_MIN)
        near = np.zeros(n, dtype=bool)
        for k in (0, 1, 2, 3):  # jump between i and i+1: samples i-1 .. i+2 masked
            near[np.clip(jumps + k - 1, 0, n - 1)] = True
        mask = (
            valid
            & tilt_ok
            & ~near
            & (z > float(z.min()) + GROUND_CLEARANCE_M)
            & (tc > THRUST_VALID[0])
            & (tc < THRUST_VALID[1])
        )
        if np.count_nonzero(mask) < 20:
            problems.append(f"{f.path}: fewer than 20 usable samples for thrust from motion")
            continue
        m_tot = m_nom + mass[mask]
        T_d = (
            thrust_acceleration_from_motion(
                az[mask],
                roll[mask],
                pitch[mask],
                vz[mask] * (m_nom / m_tot),  # k_D v / m_tot, expressed per nominal mass below
                drag_per_mass=k_D / m_nom,
                g=g,
            )
            * m_tot
            / m_nom
        )
        i = len(paths)
        paths.append(str(f.path))
        cols["T_c"].append(tc[mask])
        cols["T_d"].append(T_d)
        cols["U"].append(np.array(log.column("voltage"))[mask])
        cols["t"].append(np.array(log.t)[mask])
        cols["i"].append(np.full(int(np.count_nonzero(mask)), float(i)))
    if not paths:
        return None, problems
    return (
        ThrustSamples.from_columns("motion", cols, paths, [""] * len(paths)),
        problems,
    )


def fit_fixed_bT(s: ThrustSamples, b_T: float, U_ref: float) -> ThrustMapFit:
    """``a_T``, ``T_h`` with ``b_T`` held: least squares of ``T_c - b_T (U - U_ref)`` on
    ``T_d``; the fit [%] is that of the full map on ``T_c``."""
    adj = s.T_c - b_T * (s.U - U_ref)
    base = fit_thrust_map(adj, s.T_d, U_ref=U_ref)
    full = dataclasses.replace(base, b_T=float(b_T), with_voltage=True, b_T_ci=None)
    pred = full.command(s.T_d, s.U)
    return dataclasses.replace(
        full,
        fit_train=pooled_fit([s.T_c], [pred]),
        rmse=float(np.sqrt(np.mean((s.T_c - pred) ** 2))),
    )


def thrust_traces(s: ThrustSamples, m: ThrustMapFit) -> tuple[Trace, ...]:
    """Measured vs predicted ``T_c`` per log of ``s``."""
    out = []
    for i, path in enumerate(s.paths):
        sel = s.index == i
        pred = m.command(s.T_d[sel], s.U[sel] if m.with_voltage else None)
        y = s.T_c[sel]
        fit = pooled_fit([y], [pred]) if np.ptp(y) > 0 else math.nan
        out.append(Trace(path, s.t[sel], y, pred, s.T_d[sel], fit, s.groups[i]))
    return tuple(out)


def map_fit_on(s: ThrustSamples, m: ThrustMapFit) -> tuple[float, float]:
    """(fit [%], RMSE [-]) of map ``m`` on the samples ``s`` (all logs together)."""
    pred = m.command(s.T_d, s.U if m.with_voltage else None)
    return pooled_fit([s.T_c], [pred]), float(np.sqrt(np.mean((s.T_c - pred) ** 2)))


@dataclass(frozen=True, slots=True)
class ThrustResult:
    """The identified thrust map and its evidence.

    ``map`` is the result (from ``source``), ``no_voltage`` the map without the voltage term on
    the same samples, ``from_motion`` the block-wave map with ``b_T`` held (when hover is the
    source), ``motion_free`` the block-wave fit with a free ``b_T`` (diagnostic);
    ``b_T_note`` says where ``b_T`` comes from. ``validation`` on the validation logs of the
    same kind as the source when there are any (else the other kind): ``fit_validation`` [%],
    ``rmse_validation`` [-].
    """

    source: str
    form: str
    map: ThrustMapFit
    no_voltage: ThrustMapFit
    b_T_note: str
    samples: ThrustSamples
    train: tuple[Trace, ...]
    validation: tuple[Trace, ...]
    validation_kind: str | None
    fit_validation: float | None
    rmse_validation: float | None
    fit_validation_no_voltage: float | None
    from_motion: ThrustMapFit | None = None
    motion_free: ThrustMapFit | None = None
    fit_validation_other: Mapping[str, float] = field(default_factory=dict)


def fit_thrust(
    train: Sequence[FlightData],
    validate: Sequence[FlightData],
    prior: VehicleParams,
    *,
    form: HoverForm = "exact",
) -> tuple[ThrustResult | None, str]:
    """The thrust map from the hover and thrust logs (module docstring); (None, reason) when
    it cannot be identified."""
    m_nom, U_ref = prior.body.mass, prior.thrust.U_ref
    hov, hov_prob = hover_samples([f for f in train if "hover" in f.kinds], m_nom, form)
    mot, mot_prob = motion_samples([f for f in train if "thrust" in f.kinds], prior)
    reasons: list[str] = []
    hover_map: ThrustMapFit | None = None
    no_v: ThrustMapFit | None = None
    b_note = ""
    if hov is not None:
        masses = np.unique(np.round(hov.T_d, 9))
        if masses.size < 2:
            reasons.append(
                f"hover logs give a single thrust level (T_d = {float(masses[0]):.3f} m/s^2, "
                "one added mass): a_T is not identifiable; fly at least two masses"
            )
        else:
            no_v = fit_thrust_map(hov.T_c, hov.T_d, U_ref=U_ref)
            if float(np.ptp(hov.U)) >= 0.2:
                hover_map = fit_thrust_map(hov.T_c, hov.T_d, hov.U, U_ref=U_ref)
                b_note = (
                    f"fitted on the hover logs (voltage {hov.U.min():.2f}..{hov.U.max():.2f} V)"
                )
            else:
                hover_map = fit_fixed_bT(hov, prior.thrust.b_T, U_ref)
                b_note = (
                    f"held at the prior {prior.thrust.b_T:g} /V: the hover voltage varies by "
                    f"only {float(np.ptp(hov.U)):.2f} V"
                )
    reasons += hov_prob
    motion_map: ThrustMapFit | None = None
    motion_free: ThrustMapFit | None = None
    if mot is not None:
        if float(np.ptp(mot.T_d)) < 0.5:
            reasons.append("thrust logs: T_d varies by less than 0.5 m/s^2: not excited")
        else:
            b_hold = hover_map.b_T if hover_map is not None else prior.thrust.b_T
            motion_map = fit_fixed_bT(mot, b_hold, U_ref)
            if float(np.ptp(mot.U)) > 0.0:
                motion_free = fit_thrust_map(mot.T_c, mot.T_d, mot.U, U_ref=U_ref)
            if hover_map is None:
                no_v = fit_thrust_map(mot.T_c, mot.T_d, U_ref=U_ref)
                b_note = (
                    f"held at the prior {prior.thrust.b_T:g} /V (thrust logs only: the voltage "
                    "varies there mostly by the sag, a function of the thrust, so b_T and a_T "
                    "are confounded; fly hover with weights to identify b_T)"
                )
    reasons += mot_prob
    if hover_map is not None and hov is not None:
        source, result, samples = "hover", hover_map, hov
    elif motion_map is not None and mot is not None:
        source, result, samples = "motion", motion_map, mot
    else:
        if not any(k in f.kinds for f in train for k in ("hover", "thrust")):
            reasons.insert(0, "no training log is a hover-with-weights or thrust log")
        return None, "; ".join(reasons)
    assert no_v is not None
    v_hov, _ = hover_samples([f for f in validate if "hover" in f.kinds], m_nom, form)
    v_mot, _ = motion_samples([f for f in validate if "thrust" in f.kinds], prior)
    v_same = v_hov if source == "hover" else v_mot
    v_other = v_mot if source == "hover" else v_hov
    v_main = v_same if v_same is not None else v_other
    other: dict[str, float] = {}
    fv = rv = fvn = None
    vtr: tuple[Trace, ...] = ()
    if v_main is not None:
        fv, rv = map_fit_on(v_main, result)
        fvn, _ = map_fit_on(v_main, no_v)
        vtr = thrust_traces(v_main, result)
    if v_same is not None and v_other is not None:
        other[v_other.kind] = map_fit_on(v_other, result)[0]
    return (
        ThrustResult(
            source=source,
            form=form if source == "hover" else "motion",
            map=result,
            no_voltage=no_v,
            b_T_note=b_note,
            samples=samples,
            train=thrust_traces(samples, result),
            validation=vtr,
            validation_kind=v_main.kind if v_main is not None else None,
            fit_validation=fv,
            rmse_validation=rv,
            fit_validation_no_voltage=fvn,
            from_motion=motion_map if source == "hover" else None,
            motion_free=motion_free,
            fit_validation_other=other,
        ),
        "; ".join(reasons),
    )


# -- the whole identification ---------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FitOptions:
    """What ``sysid fit`` works on (see :func:`identify`)."""

    vehicle: Path
    train: tuple[Path, ...]
    validate: tuple[Path, ...] = ()
    column_map: Path | None = None
    dt: float = 0.02
    thrust_form: HoverForm = "exact"
    max_delay_s: float = 0.3
    parts: tuple[str, ...] = PARTS
    policy: RepairPolicy = field(default_factory=RepairPolicy)


@dataclass(frozen=True, slots=True)
class Identification:
    """The result of :func:`identify`.

    ``prior`` the ``--vehicle`` parameters, ``vehicle`` the identified vehicle (parameters not
    identified are the prior's; ``copied`` names them), ``attitude`` per identified axis,
    ``thrust`` or None, ``not_identified`` part -> reason, ``vehicle_delay_samples`` the one
    delay of the vehicle file, ``vehicle_axes`` the (k, tau) written per axis, ``notes``
    anything the report must say.
    """

    options: FitOptions
    prior: VehicleParams
    vehicle: VehicleParams
    train: tuple[FlightData, ...]
    validate: tuple[FlightData, ...]
    attitude: Mapping[str, AttitudeResult]
    thrust: ThrustResult | None
    not_identified: Mapping[str, str]
    copied: tuple[str, ...]
    vehicle_delay_samples: int | None
    vehicle_axes: Mapping[str, tuple[float, float]]
    notes: tuple[str, ...] = ()


def _load_all(paths: Sequence[Path], opts: FitOptions, what: str) -> tuple[FlightData, ...]:
    out = []
    for i, p in enumerate(paths, 1):
        logger.info("reading %s log %d/%d: %s", what, i, len(paths), p)
        f = load_flight(p, dt=opts.dt, column_map=opts.column_map, policy=opts.policy)
        logger.info("  %s: %s", ", ".join(f.kinds) or "not used", f.reason)
        out.append(f)
    return tuple(out)


def _why_not(axis: str, flights: Sequence[FlightData], what: str) -> str:
    if not flights:
        return f"no {what} logs"
    lines = [f"{f.path.name}: {f.reason}" for f in flights]
    return f"no {what} log excites {axis} (" + "; ".join(lines) + ")"


def _thrust_in_range(t: ThrustResult, prior: VehicleParams) -> tuple[ThrustResult | None, str]:
    """The thrust result if its map fits the vehicle file's ranges, else (None, reason)."""
    m = t.map
    table = {"a_T": m.a_T, "b_T": m.b_T, "T_h": m.T_h, "U_ref": prior.thrust.U_ref}
    try:
        from_table(ThrustParams, table, "identified thrust map")
    except ConfigError as exc:
        u_med = float(np.median(t.samples.U))
        hint = ""
        if abs(u_med - prior.thrust.U_ref) > 0.3 * prior.thrust.U_ref:
            hint = (
                f"; the logs' voltage (median {u_med:.2f} V) is far from the prior's U_ref "
                f"({prior.thrust.U_ref:g} V), so T_h (the command at U_ref) is an extrapolation: "
                "give --vehicle a file with this pack's U_ref"
            )
        return None, (
            f"fitted a_T {m.a_T:.5g}, b_T {m.b_T:.5g}, T_h {m.T_h:.5g} ({t.source}), but {exc}"
            + hint
        )
    return t, ""


def _axis_in_range(res: AttitudeResult, prior: VehicleParams) -> str:
    """Empty if the axis' k, tau, delay fit the vehicle file's ranges, else the reason."""
    a = prior.attitude
    table = {
        "k_roll": a.k_roll,
        "k_pitch": a.k_pitch,
        "tau_roll": a.tau_roll,
        "tau_pitch": a.tau_pitch,
        "delay": res.fit.delay,
        f"k_{res.axis}": res.fit.k,
        f"tau_{res.axis}": res.fit.tau,
    }
    try:
        from_table(AttitudeParams, table, f"identified {res.axis}")
    except ConfigError as exc:
        return (
            f"fitted k {res.fit.k:.4g}, tau {res.fit.tau:.4g} s, delay {res.fit.delay:.3g} s, "
            f"but {exc}"
        )
    return ""


def identify(opts: FitOptions, prior: VehicleParams) -> Identification:
    """Read, classify, fit and validate (module docstring). Raises for unreadable logs."""
    unknown = [p for p in opts.parts if p not in PARTS]
    if unknown:
        raise IdentifyError(f"unknown model part(s) {unknown}; allowed: {list(PARTS)}")
    if not opts.train:
        raise IdentifyError("no training logs")
    train = _load_all(opts.train, opts, "training")
    validate = _load_all(opts.validate, opts, "validation")
    not_identified: dict[str, str] = {}
    notes: list[str] = []
    attitude: dict[str, AttitudeResult] = {}
    for axis in ("roll", "pitch"):
        if axis not in opts.parts:
            continue
        tr = [f for f in train if axis in f.kinds]
        va = [f for f in validate if axis in f.kinds]
        if not tr:
            not_identified[axis] = _why_not(axis, train, "training")
            continue
        logger.info("%s: fitting first order plus delay on %d log(s)", axis, len(tr))
        try:
            res = fit_attitude_axis(axis, tr, va, dt=opts.dt, max_delay_s=opts.max_delay_s)
        except (FitError, FlightLogError) as exc:
            not_identified[axis] = f"fit failed: {exc}"
            continue
        attitude[axis] = res
        fv = "n/a" if res.fit_validation is None else f"{res.fit_validation:.1f} %"
        logger.info(
            "%s: k %.4f, tau %.4f s, delay %.3f s; fit %.1f %% train, %s validation",
            axis,
            res.fit.k,
            res.fit.tau,
            res.fit.delay,
            res.fit.fit_train,
            fv,
        )
        if not va:
            notes.append(f"{axis}: no validation log excites {axis}: validation fit not computed")
        if res.fit.delay_samples == round(opts.max_delay_s / opts.dt):
            notes.append(f"{axis}: the delay is at the search limit; raise --max-delay")
    thrust: ThrustResult | None = None
    if "thrust" in opts.parts:
        logger.info("thrust: fitting the thrust map")
        try:
            thrust, why = fit_thrust(train, validate, prior, form=opts.thrust_form)
        except FitError as exc:
            thrust, why = None, f"fit failed: {exc}"
        if thrust is None:
            not_identified["thrust"] = why
        else:
            if why:
                notes.append(f"thrust: {why}")
            if thrust.validation_kind is None:
                notes.append("thrust: no validation hover or thrust log: validation not computed")
    if thrust is not None:
        thrust, why = _thrust_in_range(thrust, prior)
        if thrust is None:
            not_identified["thrust"] = why
    for axis in list(attitude):
        why = _axis_in_range(attitude[axis], prior)
        if why:
            not_identified[axis] = why
            del attitude[axis]
    # the vehicle file: one delay for both axes
    copied: list[str] = []
    axes: dict[str, tuple[float, float]] = {}
    d_vehicle: int | None = None
    if attitude:
        d_vehicle = common_delay(attitude)
        for axis, res in attitude.items():
            if res.fit.delay_samples == d_vehicle:
                axes[axis] = (res.fit.k, res.fit.tau)
                continue
            tr = [f for f in train if axis in f.kinds]
            refit = fit_attitude_axis(
                axis, tr, (), dt=opts.dt, max_delay_s=opts.max_delay_s, delay_samples=d_vehicle
            )
            axes[axis] = (refit.fit.k, refit.fit.tau)
            notes.append(
                f"{axis}: its own best delay is {res.fit.delay:.3f} s, the vehicle file's common "
                f"delay {d_vehicle * opts.dt:.3f} s; k, tau refitted at it for the vehicle file: "
                f"k {refit.fit.k:.4f}, tau {refit.fit.tau:.4f} s (fit {refit.fit.fit_train:.1f} %)"
            )
    a = prior.attitude
    k_roll, tau_roll = axes.get("roll", (a.k_roll, a.tau_roll))
    k_pitch, tau_pitch = axes.get("pitch", (a.k_pitch, a.tau_pitch))
    for axis in ("roll", "pitch"):
        if axis not in axes:
            copied += [f"attitude.k_{axis}", f"attitude.tau_{axis}"]
    if d_vehicle is None:
        copied.append("attitude.delay")
    attitude_out = AttitudeParams(
        k_roll=k_roll,
        k_pitch=k_pitch,
        tau_roll=tau_roll,
        tau_pitch=tau_pitch,
        delay=a.delay if d_vehicle is None else round(d_vehicle * opts.dt, 12),
    )
    if thrust is not None:
        thrust_out = ThrustParams(
            a_T=thrust.map.a_T, b_T=thrust.map.b_T, T_h=thrust.map.T_h, U_ref=prior.thrust.U_ref
        )
        if thrust.b_T_note.startswith("held at the prior"):
            copied.append("thrust.b_T")
    else:
        thrust_out = prior.thrust
        copied += ["thrust.a_T", "thrust.b_T", "thrust.T_h"]
    copied += ["thrust.U_ref", "body.mass", "body.drag_kD", "body.radius"]
    vehicle = VehicleParams(attitude=attitude_out, thrust=thrust_out, body=prior.body)
    return Identification(
        options=opts,
        prior=prior,
        vehicle=vehicle,
        train=train,
        validate=validate,
        attitude=attitude,
        thrust=thrust,
        not_identified=not_identified,
        copied=tuple(copied),
        vehicle_delay_samples=d_vehicle,
        vehicle_axes=axes,
        notes=tuple(notes),
    )
