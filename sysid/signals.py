"""Excitation signals for the identification flights (thesis section 1-2-2).

Each signal is a frozen dataclass that is called as ``signal(t) -> float`` with ``t`` the
time [s] since the excitation started (the routine passes its own clock in; nothing here reads
a clock). Before ``t = 0`` and after ``duration_s`` every signal returns its rest value (0 rad
for attitude, ``rest`` for thrust), so that a routine can call it outside its window safely.
:meth:`sample` evaluates a whole time array.

- :func:`block_wave`: +A for the first half of each period, -A for the second (roll or pitch
  command [rad]); the amplitude is given in degrees and must lie in 12..24 deg as in the thesis.
- :func:`random_binary_signal` (RBS): +-A with random switching times. The dwell between two
  switches is drawn uniformly from ``[1/(2 f_max), 1/(2 f_min)]``: a switching frequency of at
  most ``f_max`` (0.5 Hz in the thesis: dwell >= 1 s) and at least ``f_min`` (the lowest
  frequency the record must excite: dwell <= 1/(2 f_min)). The generator is injected
  (``np.random.Generator``): the same seed gives the same signal.
- :func:`thrust_block_wave`: normalised thrust (0..1, simulation only) stepping through
  ``levels``, each held ``period_s / len(levels)``; optionally in a seeded random order per
  cycle.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sysid.errors import SysidError

FloatArray = NDArray[np.float64]

AMPLITUDE_RANGE_DEG: tuple[float, float] = (12.0, 24.0)
"""Allowed attitude excitation amplitude [deg] (thesis section 1-2-2)."""

F_MAX_LIMIT_HZ = 0.5
"""Highest allowed RBS switching frequency [Hz] (thesis: "up to 0.5 Hz")."""


class SignalError(SysidError, ValueError):
    """An excitation parameter is out of range; the message names it and the allowed range."""


class Signal(Protocol):
    """Anything called as ``signal(t) -> float`` with ``t`` [s]."""

    def __call__(self, t: float) -> float: ...


def _finite_positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise SignalError(f"{name} = {value!r}: must be a positive finite number")
    return v


def _amplitude_rad(amplitude_deg: float) -> float:
    lo, hi = AMPLITUDE_RANGE_DEG
    a = float(amplitude_deg)
    if not (math.isfinite(a) and lo <= a <= hi):
        raise SignalError(f"amplitude_deg = {amplitude_deg!r}: allowed range {lo}..{hi} deg")
    return math.radians(a)


def _duration(duration_s: float | None) -> float:
    if duration_s is None:
        return math.inf
    return _finite_positive("duration_s", duration_s)


class _Sampled(abc.ABC):
    """``sample(t)``: the signal at each time of an array [s]."""

    __slots__ = ()

    @abc.abstractmethod
    def __call__(self, t: float) -> float:
        """The signal at time ``t`` [s] since the excitation started."""

    def sample(self, t: ArrayLike) -> FloatArray:
        """The signal at every time of ``t`` [s], as float64."""
        ts = np.asarray(t, dtype=np.float64)
        return np.array([self(float(x)) for x in ts.ravel()], dtype=np.float64).reshape(ts.shape)


@dataclass(frozen=True, slots=True)
class BlockWave(_Sampled):
    """Square wave ``+amplitude`` (first half period) / ``-amplitude`` [rad]; 0 outside."""

    amplitude: float  # [rad]
    period_s: float
    duration_s: float = math.inf
    first: int = 1  # sign of the first half period, +1 or -1

    def __call__(self, t: float) -> float:
        if not (0.0 <= t < self.duration_s):
            return 0.0
        phase = (t / self.period_s) % 1.0
        sign = self.first if phase < 0.5 else -self.first
        return sign * self.amplitude


def block_wave(
    amplitude_deg: float,
    period_s: float,
    *,
    duration_s: float | None = None,
    first: int = 1,
) -> BlockWave:
    """Block wave between +1 and -1 with period ``period_s`` [s], scaled to ``amplitude_deg``.

    The value is in radians. ``first`` (+1 or -1) is the sign of the first half period;
    ``duration_s`` (default unbounded) ends the wave (0 afterwards).
    """
    if first not in (1, -1):
        raise SignalError(f"first = {first!r}: allowed values +1, -1")
    return BlockWave(
        amplitude=_amplitude_rad(amplitude_deg),
        period_s=_finite_positive("period_s", period_s),
        duration_s=_duration(duration_s),
        first=first,
    )


@dataclass(frozen=True, slots=True)
class RandomBinarySignal(_Sampled):
    """+-``amplitude`` [rad] switching sign at ``switch_times_s``; 0 outside [0, duration)."""

    amplitude: float  # [rad]
    switch_times_s: tuple[float, ...]  # strictly increasing, inside (0, duration)
    duration_s: float
    first: int = 1

    def __call__(self, t: float) -> float:
        if not (0.0 <= t < self.duration_s):
            return 0.0
        n = int(np.searchsorted(self.switch_times_s, t, side="right"))
        sign = self.first if n % 2 == 0 else -self.first
        return sign * self.amplitude

    @property
    def dwell_times_s(self) -> FloatArray:
        """Time between consecutive switches (and from 0 to the first switch) [s]."""
        edges = np.concatenate([[0.0], np.asarray(self.switch_times_s, dtype=np.float64)])
        out: FloatArray = np.diff(edges)
        return out


def random_binary_signal(
    rng: np.random.Generator,
    amplitude_deg: float,
    duration_s: float,
    *,
    f_max_hz: float = F_MAX_LIMIT_HZ,
    f_min_hz: float = 0.05,
) -> RandomBinarySignal:
    """A seeded random binary signal of ``duration_s`` [s] and amplitude ``amplitude_deg``.

    Dwell times (between switches) are uniform on ``[1/(2 f_max), 1/(2 f_min)]`` [s], so the
    switching frequency never exceeds ``f_max_hz`` (at most 0.5 Hz) and the slowest half
    period is bounded by ``f_min_hz``. The first sign is random too. Same generator state, same
    signal.
    """
    amp = _amplitude_rad(amplitude_deg)
    duration = _finite_positive("duration_s", duration_s)
    f_max = _finite_positive("f_max_hz", f_max_hz)
    f_min = _finite_positive("f_min_hz", f_min_hz)
    if f_max > F_MAX_LIMIT_HZ:
        raise SignalError(f"f_max_hz = {f_max_hz!r}: allowed range (0, {F_MAX_LIMIT_HZ}] Hz")
    if f_min > f_max:
        raise SignalError(f"f_min_hz = {f_min_hz!r}: must not exceed f_max_hz = {f_max_hz!r}")
    dwell_min, dwell_max = 1.0 / (2.0 * f_max), 1.0 / (2.0 * f_min)
    first = 1 if rng.random() < 0.5 else -1
    switches: list[float] = []
    t = 0.0
    while True:
        t += float(rng.uniform(dwell_min, dwell_max))
        if t >= duration:
            break
        switches.append(t)
    return RandomBinarySignal(
        amplitude=amp, switch_times_s=tuple(switches), duration_s=duration, first=first
    )


@dataclass(frozen=True, slots=True)
class ThrustBlockWave(_Sampled):
    """Normalised thrust stepping through ``schedule`` (one level per ``step_s``); ``rest``
    outside [0, duration)."""

    schedule: tuple[float, ...]  # one level per step, repeated cyclically
    step_s: float
    duration_s: float = math.inf
    rest: float = 0.0

    def __call__(self, t: float) -> float:
        if not (0.0 <= t < self.duration_s):
            return self.rest
        k = math.floor(t / self.step_s)
        return self.schedule[k % len(self.schedule)]


def thrust_block_wave(
    period_s: float,
    levels: Sequence[float] = (0.0, 1.0),
    *,
    duration_s: float | None = None,
    rest: float = 0.0,
    rng: np.random.Generator | None = None,
    cycles: int = 16,
) -> ThrustBlockWave:
    """Thrust block wave (normalised 0..1, for simulation only) through ``levels``.

    Each level is held ``period_s / len(levels)`` [s]; the default ``(0, 1)`` is the thesis's
    block wave between 0 and 1. With ``rng`` the levels are visited in a seeded random order in
    each of ``cycles`` cycles (then repeated). Levels and ``rest`` must lie in [0, 1].
    """
    period = _finite_positive("period_s", period_s)
    lv = tuple(float(x) for x in levels)
    if len(lv) < 2:
        raise SignalError(f"levels = {levels!r}: need at least two levels")
    for x in (*lv, float(rest)):
        if not (math.isfinite(x) and 0.0 <= x <= 1.0):
            raise SignalError(f"thrust level {x!r}: allowed range 0..1")
    if cycles < 1:
        raise SignalError(f"cycles = {cycles!r}: must be >= 1")
    if rng is None:
        schedule = lv
    else:
        schedule = tuple(lv[i] for _ in range(cycles) for i in rng.permutation(len(lv)))
    return ThrustBlockWave(
        schedule=schedule,
        step_s=period / len(lv),
        duration_s=_duration(duration_s),
        rest=float(rest),
    )
