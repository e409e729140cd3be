"""Measured flight logs prepared for replay: uniform grid, airborne segments, derived signals.

A :class:`Track` is one log (or a time window of one) on its grid ``h`` [s], with the
airborne segments that the replay uses and the precomputed quantities that do not depend on
the model's parameters:

- attitude channels: the commands (``roll_cmd``, ``pitch_cmd`` [rad]) and the measured angles
  [rad] on the whole log (the delay line reads commands from before a segment's start);
- acceleration channels, per grid interval ``j`` (from ``t_j`` to ``t_{j+1}``, the command held
  over it, as the flight log's zero-order hold): the measured mean acceleration
  ``(v_{j+1} - v_j) / h`` [m/s^2] (ENU) when the velocity is measured, else the mean of the
  log's ``ax, ay, az`` columns at both ends; the thrust axis ``R e3`` at the interval's ends
  from the measured attitude, averaged (trapezoid); velocity, ``|v| v``, position at the
  interval's middle; the thrust command and the voltage at the interval's end (the loaded
  voltage of the current the interval's thrust draws, as the emulator uses the previous
  physics step's voltage).

The acceleration channels compare means over non-overlapping windows of ``window`` intervals
(0.1 s by default): a one-step prediction from the measured state, not a free run, because
replaying closed-loop data open loop diverges.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.telemetry.flightlog import FlightLog
from sysid.discrepancy.timing import CommandTiming, TimingMode, command_timing, interval_mean
from sysid.errors import SysidError
from sysid.logs.stamps import CommandStamps

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SATURATED = 0.999
"""Thrust commands at or above this are clipped by the motors: not used for thrust."""


MAX_DELAY_S = 0.4
"""Longest attitude delay [s] the replay considers (the catalog's bound); the first this many
seconds of a log are only the replay's warm-up (delay line, thrust lag)."""


class DataError(SysidError, ValueError):
    """A log cannot be prepared for replay (no grid, no airborne span); names the log."""


@dataclass(frozen=True, slots=True)
class LogInput:
    """A measured flight log handed to diagnose.

    ``name`` a label (the file name); ``log`` on a uniform grid; ``defaulted`` the columns the
    loader filled with a constant because the source lacks them (their data cannot be used);
    ``window`` an optional time window ``(t0, t1)`` [s] of the log to use; ``stamps`` the
    command changes of the log's own rows before resampling, when the reader knows them
    (:mod:`sysid.logs.stamps`: they time the commands better than the grid).
    """

    name: str
    log: FlightLog
    defaulted: tuple[str, ...] = ()
    window: tuple[float, float] | None = None
    stamps: CommandStamps | None = None


@dataclass(frozen=True, slots=True)
class PrepOptions:
    """How logs are cut into airborne segments and windows.

    ``thrust_min`` [0..1] and ``z_min`` [m] above the log's lowest altitude decide what is
    airborne; ``margin_s`` is dropped at both ends of each airborne span (take-off and landing
    transients with ground contact); spans shorter than ``min_segment_s`` are dropped;
    ``window_s`` [s] of each acceleration sample (a whole number of intervals); ``horizon_s``
    [s] of the position prediction;
    ``attitude_tau`` [s] the attitude time constant, if known: the thrust axis averaged over an
    interval then includes the curvature of a first-order response between the samples (the
    trapezoid alone errs by about 2 % of the interval's attitude change, visible as a residual
    proportional to the attitude rate); ``align``: estimate a time offset of the translational
    states (position, velocity, acceleration) against the attitude and remove it
    (:func:`translational_lag`); ``timing``: how the commands are timed ("infer": reconstruct
    their change instants from the held values, "grid": stamped on the log grid;
    :mod:`.timing`).
    """

    thrust_min: float = 0.05
    z_min: float = 0.03
    margin_s: float = 0.5
    min_segment_s: float = 2.0
    window_s: float = 0.1
    horizon_s: float = 1.0
    attitude_tau: float | None = None
    align: bool = True
    timing: TimingMode = "infer"


@dataclass(frozen=True, slots=True, eq=False)
class Track:
    """One prepared log (see the module docstring). Arrays are read-only views."""

    name: str
    index: int
    h: float
    t: FloatArray
    cols: dict[str, FloatArray]
    segments: tuple[tuple[int, int], ...]
    measured: frozenset[str]
    """Columns that carry data (not defaulted by the loader, not constant)."""
    att_mask: NDArray[np.bool_]
    acc_source: str | None
    """"velocity", "acceleration" (the log's a* columns) or None (no translational data)."""
    acc_meas: FloatArray
    b_mid: FloatArray
    v_mid: FloatArray
    vv_mid: FloatArray
    p_mid: FloatArray
    Tc: FloatArray
    U: FloatArray
    interval_ok: NDArray[np.bool_]
    win_start: IntArray
    window: int
    pos_start: IntArray
    horizon: int
    timing: CommandTiming
    """When the commands began (:mod:`.timing`); ``timing.lead`` [s] per sample."""
    defaulted: tuple[str, ...] = ()
    shift: float = 0.0
    """Samples the translational states were advanced by to align them with the attitude."""
    extra: dict[str, FloatArray] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        """Airborne time used [s]."""
        return float(sum((b - a) for a, b in self.segments)) * self.h

    def col(self, name: str) -> FloatArray:
        """A column of the log (whole log)."""
        return self.cols[name]

    def why_missing(self, name: str) -> str:
        """Why a column carries no data: absent from the source, or constant."""
        if name in self.defaulted or name not in self.cols:
            return f"{name} not recorded (absent from {self.name})"
        return f"{name} constant in {self.name} (unexcited)"


def thrust_axis(roll: FloatArray, pitch: FloatArray, yaw: FloatArray) -> FloatArray:
    """``R e3`` (ENU) for Z-X-Y Euler angles, ``R = Rz(yaw) Rx(roll) Ry(pitch)``; shape (n, 3)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.column_stack([cy * sp + sy * sr * cp, sy * sp - cy * sr * cp, cr * cp])


TRANSLATIONAL = ("x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az")
MAX_SHIFT = 5
"""Largest offset [samples] :func:`translational_lag` looks for."""


def translational_lag(cols: dict[str, FloatArray], segs: list[tuple[int, int]], h: float) -> float:
    """By how many samples the recorded velocity lags the recorded attitude (negative: leads).

    Physics has no lag between them: the horizontal acceleration is the thrust along the tilted
    thrust axis, now. Compared are the acceleration from the velocity's differences and the
    thrust axis from the attitude scaled by the best constant thrust (near hover the thrust
    acceleration is about g) plus the best linear drag (so that a drag does not pull the
    offset), for whole-sample offsets within +-MAX_SHIFT; the minimum is
    refined by a parabola. The offset is taken when it lowers the squared difference
    significantly (``n ln(SSE_0 / SSE_min) > 20``, n the samples: a likelihood ratio); else 0.
    A recording carries one when its streams are stamped at different times.
    """
    b = thrust_axis(cols["roll"], cols["pitch"], cols["yaw"])
    v = np.column_stack([cols["vx"], cols["vy"]])
    M = MAX_SHIFT
    idx = np.concatenate([np.arange(a + 1 + M, b_ - 1 - M) for a, b_ in segs if b_ - a > 2 * M + 3])
    if len(idx) < 50:
        return 0.0
    bb = (0.5 * (b[idx, :2] + b[idx + 1, :2])).ravel()
    cost = np.empty(2 * M + 1)
    for i, k in enumerate(range(-M, M + 1)):
        acc = ((v[idx + k + 1] - v[idx + k]) / h).ravel()  # velocity advanced by k samples
        vm = (0.5 * (v[idx + k + 1] + v[idx + k])).ravel()
        X = np.column_stack([bb, vm])  # thrust along the axis, and any linear drag
        coef, *_ = np.linalg.lstsq(X, acc, rcond=None)
        r = acc - X @ coef
        cost[i] = float(r @ r)
    i = int(np.argmin(cost))
    c0 = cost[M]
    if i == M or len(bb) * math.log(c0 / max(cost[i], 1e-300)) <= 20.0:
        return 0.0
    frac = 0.0
    if 0 < i < 2 * M:
        den = cost[i - 1] - 2.0 * cost[i] + cost[i + 1]
        if den > 0:
            frac = 0.5 * (cost[i - 1] - cost[i + 1]) / den
    return float(i - M + frac)


def curvature_weight(tau: float, h: float) -> float:
    """``c`` such that the mean of a first-order response over an interval of length ``h``
    is ``(y0 + y1) / 2 + c (y1 - y0)`` (time constant ``tau``)."""
    a = math.exp(-h / tau)
    return ((1.0 + a) / 2.0 - tau * (1.0 - a) / h) / (1.0 - a)


def _segments(log: FlightLog, opts: PrepOptions, lo: int, hi: int) -> list[tuple[int, int]]:
    tc = log.column("thrust_cmd")
    z = log.column("z")
    idle = tc[lo:hi] <= opts.thrust_min
    flying = tc > opts.thrust_min
    if idle.any():  # the ground is where the vehicle sat idle; a log that never lands has none
        z_floor = float(np.min(z[lo:hi][idle]))
        flying &= z > z_floor + opts.z_min
    # a whole log that starts (ends) at rest at its lowest altitude with the motors running
    # sits on its legs until it leaves that altitude (after it returns to it); a window given
    # by the caller is taken as it is
    z_low = float(np.min(z))
    speed = np.sqrt(log.column("vx") ** 2 + log.column("vy") ** 2 + log.column("vz") ** 2)
    h0 = float(log.t[1] - log.t[0])
    k = max(2, round(0.5 / h0))
    for end in (lo, hi - 1) if (lo, hi) == (0, len(tc)) else ():
        z_end = float(z[end])
        rest = speed[:k] if end == lo else speed[-k:]
        if z_end > z_low + opts.z_min or float(np.max(rest)) > 0.05:
            continue
        above = np.flatnonzero(z[lo:hi] > z_end + opts.z_min) + lo
        if not len(above):
            flying[lo:hi] = False
        elif end == lo:
            flying[lo : above[0]] = False
        else:
            flying[above[-1] + 1 : hi] = False
    flying[:lo] = False
    flying[hi:] = False
    h = float(log.t[1] - log.t[0])
    margin = round(opts.margin_s / h)
    min_len = round(opts.min_segment_s / h)
    m = np.concatenate([[False], flying, [False]]).astype(np.int8)
    d = np.diff(m)
    out = []
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
        a2, b2 = int(a) + (margin if a > 0 else 0), int(b) - (margin if b < len(tc) else 0)
        if b2 - a2 >= min_len:
            out.append((a2, b2))
    return out


def prepare(inp: LogInput, index: int, opts: PrepOptions | None = None) -> Track:
    """Prepare one log; :class:`DataError` when it has no grid or no airborne segment."""
    opts = opts or PrepOptions()
    log = inp.log
    h = log.dt
    if h is None or len(log) < 3:
        raise DataError(f"{inp.name}: not on a uniform time grid (resample it first)")
    t = np.asarray(log.t, dtype=np.float64)
    lo, hi = 0, len(t)
    if inp.window is not None:
        t0, t1 = inp.window
        lo = int(np.searchsorted(t, t0, side="left"))
        hi = int(np.searchsorted(t, t1, side="right"))
        if hi - lo < 3:
            raise DataError(f"{inp.name}: window {t0}..{t1} s holds no samples")
    cols = {k: np.asarray(log.column(k), dtype=np.float64) for k in log.columns}
    measured = frozenset(
        k for k, v in cols.items() if k not in inp.defaulted and float(np.ptp(v[lo:hi])) > 0.0
    )
    segs = _segments(log, opts, lo, hi)
    n = len(t)
    shift = 0.0
    if opts.align and {"vx", "vy", "roll", "pitch"} <= measured and segs:
        shift = translational_lag(cols, segs, float(h))
        if shift:
            for k in TRANSLATIONAL:
                if k in cols:
                    cols[k] = np.interp(t + shift * h, t, cols[k])
            cut = math.ceil(abs(shift))
            segs = [
                (max(a, cut), min(b, n - cut)) for a, b in segs if min(b, n - cut) - max(a, cut) > 2
            ]
    att_mask = np.zeros(n, dtype=bool)
    for a, b in segs:
        att_mask[a + 1 : b] = True  # the first sample of a segment is the initial condition
    # the delay line of the first samples of the log would read commands from before it
    att_mask[: math.ceil(MAX_DELAY_S / h)] = False

    vel = {"vx", "vy", "vz"} <= measured
    accel = "az" in measured
    roll, pitch, yaw = cols["roll"], cols["pitch"], cols["yaw"]
    b_pts = thrust_axis(roll, pitch, yaw)
    b_mid = 0.5 * (b_pts[1:] + b_pts[:-1])
    if opts.attitude_tau is not None and opts.attitude_tau > 0.0:
        b_mid += curvature_weight(opts.attitude_tau, h) * (b_pts[1:] - b_pts[:-1])
    v = np.column_stack([cols["vx"], cols["vy"], cols["vz"]])
    speed = np.linalg.norm(v, axis=1)
    vv = speed[:, None] * v
    v_mid = 0.5 * (v[1:] + v[:-1])
    vv_mid = 0.5 * (vv[1:] + vv[:-1])
    p = np.column_stack([cols["x"], cols["y"], cols["z"]])
    p_mid = 0.5 * (p[1:] + p[:-1])
    acc_source: str | None
    if vel:
        acc_meas = np.diff(v, axis=0) / h
        acc_source = "velocity"
    elif accel:
        acc_pts = np.column_stack(
            [cols.get("ax", np.zeros(n)), cols.get("ay", np.zeros(n)), cols["az"]]
        )
        acc_meas = 0.5 * (acc_pts[1:] + acc_pts[:-1])
        acc_source = "acceleration"
    else:
        acc_meas = np.zeros((n - 1, 3))
        acc_source = None
    timing = command_timing(t, cols, float(h), opts.timing, inp.stamps)
    Tc = interval_mean(t, cols["thrust_cmd"], timing.lead)
    U = cols["voltage"][1:].copy()
    interval_ok = np.zeros(n - 1, dtype=bool)
    for a, b in segs:
        interval_ok[a : b - 1] = True
    interval_ok &= (Tc > 0.0) & (Tc < SATURATED)
    # a thrust lag starts settled at the first command: let it forget that guess
    interval_ok[: math.ceil(MAX_DELAY_S / h)] = False
    w = max(1, round(opts.window_s / h))
    starts: list[int] = []
    for a, b in segs:
        j = a
        while j + w <= b - 1:
            if interval_ok[j : j + w].all():
                starts.append(j)
                j += w
            else:
                j += 1
    horizon = max(1, round(opts.horizon_s / h))
    pos_starts: list[int] = []
    for a, b in segs:
        pos_starts.extend(range(a, b - 1 - horizon, w))
    for arr in cols.values():
        arr.setflags(write=False)
    return Track(
        name=inp.name,
        index=index,
        h=float(h),
        t=t,
        cols=cols,
        segments=tuple(segs),
        measured=measured,
        att_mask=att_mask,
        acc_source=acc_source,
        acc_meas=acc_meas,
        b_mid=b_mid,
        v_mid=v_mid,
        vv_mid=vv_mid,
        p_mid=p_mid,
        Tc=Tc,
        U=U,
        interval_ok=interval_ok,
        win_start=np.asarray(starts, dtype=np.int64),
        window=w,
        pos_start=np.asarray(pos_starts, dtype=np.int64),
        horizon=horizon,
        timing=timing,
        defaulted=tuple(inp.defaulted),
        shift=shift,
    )


def with_timing(tr: Track, timing: CommandTiming) -> Track:
    """``tr`` with other command ``timing`` (the thrust's interval means follow it)."""
    Tc = interval_mean(tr.t, tr.cols["thrust_cmd"], timing.lead)
    return dataclasses.replace(tr, timing=timing, Tc=Tc)


def prepare_all(
    inputs: Sequence[LogInput], opts: PrepOptions | None = None, first_index: int = 0
) -> tuple[list[Track], list[tuple[str, str]]]:
    """Prepare several logs; logs that cannot be used are returned as (name, reason)."""
    tracks: list[Track] = []
    rejected: list[tuple[str, str]] = []
    for i, inp in enumerate(inputs):
        try:
            tr = prepare(inp, first_index + i, opts)
        except DataError as exc:
            rejected.append((inp.name, str(exc)))
            continue
        if not tr.segments:
            rejected.append(
                (inp.name, "no airborne segment (thrust above the minimum, off the ground)")
            )
            continue
        tracks.append(tr)
    return tracks, rejected


def window_mean(x: FloatArray, starts: IntArray, w: int) -> FloatArray:
    """Means of ``x[j : j + w]`` (along axis 0) for each start ``j``."""
    cs = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, axis=0)], axis=0)
    out: FloatArray = (cs[starts + w] - cs[starts]) / w
    return out


def grid_step(inputs: Sequence[LogInput]) -> float:
    """The common grid step [s] of the inputs; DataError when they differ."""
    steps = {inp.name: inp.log.dt for inp in inputs}
    vals = [s for s in steps.values() if s is not None]
    if not vals:
        raise DataError("no log on a uniform grid")
    if max(vals) - min(vals) > 1e-9:
        raise DataError(f"logs on different grids: {steps}; resample them to one step")
    return float(vals[0])


def is_finite_positive(x: float) -> bool:
    return math.isfinite(x) and x > 0.0
