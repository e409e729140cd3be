"""Thrust (eq. 1-11): thrust-map samples from hover with weights or from motion, and the map.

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
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.config import (
    VehicleParams,
)
from companion.telemetry.flightlog import FlightLog, FlightLogError
from sysid.fit import (
    ThrustMapFit,
    fit_thrust_map,
    hover_thrust_acceleration,
    thrust_acceleration_from_motion,
)
from sysid.fit.thrust import G, HoverForm
from sysid.identify.attitude import Trace, pooled_fit
from sysid.identify.classify import FlightData
from sysid.logs import airborne

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

HOVER_VZ_MAX = 0.15
"""Steady hover: the climb rate below this [m/s] ..."""

HOVER_RATE_WINDOW_S = 1.0
"""... averaged over this window [s] ..."""

HOVER_DZ_MAX = 0.2
"""... and within this of the altitude's moving median [m] ..."""

HOVER_BAND_WINDOW_S = 5.0
"""... over this window [s] ..."""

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
    """Steady-hover samples: the climb rate (from the altitude, over ``HOVER_RATE_WINDOW_S``)
    below ``HOVER_VZ_MAX``, altitude within ``HOVER_DZ_MAX`` of its moving median over
    ``HOVER_BAND_WINDOW_S``, thrust command not idle or saturated, after ``HOVER_SETTLE_S``
    and before the last ``HOVER_END_MARGIN_S`` of each run, in runs of at least
    ``HOVER_MIN_S`` (take-off, settling and the battery landing excluded).

    The climb rate comes from the altitude, not from ``vz``: PX4's EKF reports a vertical
    velocity biased by about 0.1 m/s in a hover whose altitude holds to a few centimetres, and
    what the thrust map needs is no vertical acceleration on average, which the altitude shows.
    """
    t = log.t
    z, tc = log.column("z"), log.column("thrust_cmd")
    flying = tc > THRUST_VALID[0]
    if not np.any(flying) or len(t) < 3:
        return np.zeros(len(t), dtype=bool)
    dt = float(np.median(np.diff(t)))
    rate = np.gradient(_moving(z, max(1, round(HOVER_RATE_WINDOW_S / dt)), np.mean), t)
    z_ref = _moving(z, max(1, round(HOVER_BAND_WINDOW_S / dt)), np.median)
    ok = (
        flying
        & (tc < THRUST_VALID[1])
        & (np.abs(rate) < HOVER_VZ_MAX)
        & (np.abs(z - z_ref) < HOVER_DZ_MAX)
    )
    out = np.zeros(len(t), dtype=bool)
    for a, b in _runs(ok):
        t0, t1 = t[a] + HOVER_SETTLE_S, t[b - 1] - HOVER_END_MARGIN_S
        if t1 - t0 >= HOVER_MIN_S:
            out[a:b] |= (t[a:b] >= t0) & (t[a:b] <= t1)
    return out


def _moving(x: FloatArray, n: int, stat: Any) -> FloatArray:
    """``stat`` (np.mean, np.median) over a centred window of ``n`` samples (shrunk at the ends)."""
    half = n // 2
    out: FloatArray = np.array(
        [stat(x[max(0, i - half) : i + half + 1]) for i in range(len(x))], dtype=float
    )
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
                f"{f.path}: no steady hover of {HOVER_MIN_S:g} s (climb rate < {HOVER_VZ_MAX} "
                f"m/s, altitude within {HOVER_DZ_MAX} m of its moving median)"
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
    ``b_T_note`` says where ``b_T`` comes from, ``b_T_from_prior`` whether it is the prior's
    value held (not identified: the vehicle file copies it). ``validation`` on the validation
    logs of the same kind as the source when there are any (else the other kind):
    ``fit_validation`` [%], ``rmse_validation`` [-].
    """

    source: str
    form: str
    map: ThrustMapFit
    no_voltage: ThrustMapFit
    b_T_note: str
    b_T_from_prior: bool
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
    b_note, b_prior = "", True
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
                b_prior = False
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
            b_T_from_prior=b_prior,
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
