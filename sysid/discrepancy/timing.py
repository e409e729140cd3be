"""The command timeline of a log: when each logged command really began.

A flight log stores the commands as held values on its grid ``t_i = t_0 + i h``: the value at
``t_i`` is the latest setpoint stamped at or before ``t_i`` (zero-order hold). A setpoint that
the controller issued at ``tau`` therefore shows first at the next grid instant, ``lead``
seconds later, ``0 <= lead < h``. The replay needs ``tau`` (an attitude response is judged at
the millisecond scale), the grid only says ``tau in (t_i - h, t_i]``.

:func:`infer_timing` reconstructs the change instants when the controller runs on its own
clock of period ``T`` (20 Hz setpoints on a 50 Hz log): the instants where the logged commands
change are matched to a lattice ``phi + k T``. The frequency comes from the spectrum of the
change indicator: its strongest line, that line's alias about the grid's Nyquist frequency
and their whole fractions are candidates, and the lowest that explains :data:`CONSISTENT` of
the changes is taken (a clock whose period is less than twice a change's interval would
explain any changes by chance and is not considered). The phase comes from the intersection
of the intervals ``(t_i - h, t_i]``, widened by :data:`JITTER` for stamp jitter; a scan
near the candidate finds the lattice, and its period and phase are those with the widest phase
window (a linear program) on the grid's exact intervals, or from a least-squares fit of the
intervals' midpoints on their tick numbers on the rows' jittered stamps.

The reconstruction gives each change its tick, so the leads are the ticks' distance to the
grid instants, pattern and constant part (on a 20 Hz clock held on a 50 Hz grid they
alternate by 10 ms; their mean depends on the clock's phase, 5 to 25 ms in the bank's logs,
and differs from log to log). The pattern is exact; the constant part is known to the phase
window (the grid's common divisor with the clock, 10 ms there: the phase is taken at its
middle). Removing the mean instead (the grid convention) would leave every log with its own
timing offset, as large as its mean lead, against a vehicle whose delay is counted from the
command's instant. Within the window a constant timing offset of the log is indistinguishable
from a delay of the vehicle (:mod:`.clocks` aligns each log inside it): the commands' **timing
resolution** on a lattice is the window's width, and no timing parameter (a delay, a lag)
that differs from the simulation's by less is reported as a property of the vehicle. When no
clock explains the changes (they change at every grid instant, or jittered stamps move them
by a sample), the leads are 0 (the logged instants) and the resolution is the log step ``h``:
the link between the controller and the vehicle adds a latency no log shows, and a vehicle
file identified on the grid (:mod:`sysid.identify`, whole-sample delays) counts its delay from
the logged instants.

When the log's own rows are known (:class:`~sysid.logs.stamps.CommandStamps`: a CSV read
before resampling), each change is matched by its rows' interval ``(before, after]`` instead
of the grid's: rows stamped with jitter around the grid show a change one grid step late
half of the time once held on the grid, their stamps keep the instant to the jitter. A change
the grid shows late then gets a lead between one and two steps.

A log whose setpoints are stamped on its grid (``timing="grid"``: a simulation that changes
its commands at the log's instants) has lead 0 and resolution 0.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from companion.telemetry.flightlog import TIME_TOL_S
from sysid.logs.stamps import CommandStamps, change_samples

FloatArray = NDArray[np.float64]

TimingMode = Literal["infer", "grid"]
TimingKind = Literal["grid", "lattice", "unresolved"]

MIN_CHANGES = 40
"""Command changes below which no controller clock is inferred."""
CONSISTENT = 0.9
"""Share of the changes a lattice must explain (jittered, dropped or repeated rows explain the
rest); the lowest clock frequency that does is taken (a denser lattice explains more)."""
JITTER = 0.1
"""Tolerance of a change's interval, as a share of the grid step on either side: stamps jitter,
and a tick close to a grid instant shows on either side of it."""


@dataclass(frozen=True, slots=True)
class CommandTiming:
    """How a log's commands are timed.

    ``kind``: "grid" (stamped on the grid), "lattice" (a controller clock was inferred),
    "unresolved" (changes at the grid rate, lead unknown in ``[0, h)``); ``period`` [s] of the
    controller clock (``h`` unless a lattice was found); ``lead`` [s] per sample: how long
    before ``t_i`` the command held at ``t_i`` began (0 where it did not change; a change the
    grid shows late, its row dropped or stamped after the grid instant, leads by more than
    ``h``); ``resolution``
    [s]: the uncertainty of a constant part of the lead; ``consistency``: share of the
    changes the lattice explains; ``window`` [s]: the width of the lattice's phase window (how
    far its phase, and so every lead, may be off together; 0 off a lattice).
    """

    kind: TimingKind
    period: float
    lead: FloatArray
    resolution: float
    consistency: float = 1.0
    window: float = 0.0

    def shifted(self, offset: float) -> CommandTiming:
        """The same timing with every command ``offset`` [s] earlier (a lead ``offset`` longer)."""
        return dataclasses.replace(self, lead=self.lead + offset)

    @property
    def change_uncertainty(self) -> float:
        """How far [s] each change instant may be off, change by change: one sample when no
        clock explains them, 0 on a lattice (its pattern is known) or on the grid."""
        return self.resolution if self.kind == "unresolved" else 0.0

    def describe(self) -> str:
        """One line for the report."""
        if self.kind == "grid":
            return "commands stamped on the log grid (timing exact)"
        if self.kind == "lattice":
            return (
                f"commands change on a {1.0 / self.period:.2f} Hz controller clock, held on the "
                f"log grid: change instants reconstructed ({100 * self.consistency:.1f} % of "
                f"the changes on the clock, their constant part to the phase window): timing "
                f"resolution {1000 * self.resolution:.1f} ms"
            )
        return (
            "no controller clock explains the commands' changes (they change at the log rate, "
            "or the stamps jitter): their instants are known to one sample; timing "
            f"resolution {1000 * self.resolution:.1f} ms"
        )


def _phase_window(lo: FloatArray, w: FloatArray, T: float) -> tuple[float, float, float]:
    """(consistency, phase, width) of the lattice of period ``T`` best explaining changes that
    began in ``(lo, lo + w]``: every change needs a tick there, i.e. a phase in that interval
    mod ``T``; an interval of ``T`` or more holds a tick whatever the phase. Phase at the
    middle of the deepest overlap, its width [s]."""
    wide = w >= T
    if wide.all():
        return 1.0, 0.0, 0.0
    lo, w = lo[~wide], w[~wide]
    a = np.mod(lo, T)  # each interval (a, a + w] on the circle of length T
    ev_t = np.concatenate([a, a + w, a + T, a + w + T])
    ev_d = np.concatenate([np.ones_like(a), -np.ones_like(a), np.ones_like(a), -np.ones_like(a)])
    order = np.lexsort((ev_d, ev_t))  # at equal times, ends (-1) before starts: (a, a+w]
    cover = np.cumsum(ev_d[order])
    times = ev_t[order]
    best = int(np.max(cover))
    n = len(lo) + int(wide.sum())
    k = np.flatnonzero(cover == best)
    k = k[k + 1 < len(times)]
    if not len(k):
        return (best + int(wide.sum())) / n, 0.0, float(np.median(w))
    widths = times[k + 1] - times[k]
    j = int(k[int(np.argmax(widths))])
    phase = float(np.mod(0.5 * (times[j] + times[j + 1]), T))
    return (best + int(wide.sum())) / n, phase, float(widths.max())


def _strongest_line(x: FloatArray, h: float, f_lo: float, f_hi: float, span: float) -> float:
    """The frequency [Hz] in ``[f_lo, f_hi)`` at which the instants ``x`` [s] line up best: the
    peak of their periodogram ``|sum exp(-2 pi i f x)|``, by an FFT of the instants binned at
    ``h / 20`` (a phase error of at most ``pi / 40`` at the grid's Nyquist frequency), zero
    padded to a frequency step of at most ``1 / (4 span)``."""
    dt = h / 20.0
    idx = np.round(x / dt).astype(np.int64)
    idx -= int(idx.min())
    m = 1 << math.ceil(math.log2(max(4.0 * span / dt, float(idx.max() + 1))))
    power = np.abs(np.fft.rfft(np.bincount(idx, minlength=m).astype(float), n=m))
    freqs = np.fft.rfftfreq(m, dt)
    sel = (freqs >= f_lo) & (freqs < f_hi)
    return float(freqs[sel][int(np.argmax(power[sel]))])


def _best_period(
    lo: FloatArray, w: FloatArray, fc: float, half: float, exact: bool
) -> tuple[float, float, float, float]:
    """(consistency, phase, width, period) of the best lattice with a frequency within
    ``fc +- half`` [Hz]: a coarse scan, then a fine one around its best. A lattice off by
    ``df`` drifts by ``span df / f`` periods over the log; the coarse step (``half / 25``)
    drifts by 2 % of a period over it, well inside the few-ms slack a change's interval leaves,
    so the peak is never stepped over."""

    def scan(freqs: FloatArray) -> tuple[float, float, float, float]:
        cand = [(*_phase_window(lo, w, 1.0 / f), 1.0 / f) for f in freqs]
        return max(cand, key=lambda c: (c[0], c[2]))

    coarse = np.linspace(fc - half, fc + half, 51)
    step = float(coarse[1] - coarse[0])
    f_best = 1.0 / scan(coarse)[3]
    cons, phase, _, T = scan(np.linspace(f_best - step, f_best + step, 17))
    return (cons, *_fitted_lattice(lo, w, phase, T, exact))


def _fitted_lattice(
    lo: FloatArray, w: FloatArray, phase: float, T: float, exact: bool
) -> tuple[float, float, float]:
    """(phase, width, period) of the lattice fitted to the changes the lattice ``phase + k T``
    explains (falls back to the given lattice when none is).

    ``exact``: the intervals are the hold's own bounds (the grid's), so every tick lies inside
    its interval and the lattice with the widest phase window is the right one; the width
    ``min_j (hi_j - k_j T) - max_j (lo_j - k_j T)`` is concave in ``T``, and a linear program
    finds it exactly. Otherwise (rows' stamps, widened for their jitter) the widest window tilts
    the lattice towards the widened ends (2026-12-22: the period 8e-5 off, 2.5 ms of drift over
    a 30 s log): the period is the least-squares slope of the intervals' midpoints on their tick
    numbers, and the window the one it leaves (the linear program when outlying intervals leave
    it none)."""
    t0 = float(lo.min())
    lo0 = lo - t0
    k = np.ceil((lo0 - (phase - t0) % T) / T - 1e-9)
    tick = (phase - t0) % T + k * T
    on = (w < T) & (tick <= lo0 + w + 1e-9)
    if on.sum() < 2:
        return phase, 0.0, T
    kj, lo_on, hi_on = k[on], lo0[on], lo0[on] + w[on]
    if not exact:
        T_ls = float(np.polyfit(kj, 0.5 * (lo_on + hi_on), 1)[0])
        a, b = float(np.max(lo_on - kj * T_ls)), float(np.min(hi_on - kj * T_ls))
        if b > a and 0.9 * T <= T_ls <= 1.1 * T:
            return float(np.mod(0.5 * (a + b) + t0, T_ls)), b - a, T_ls
    ones, zeros = np.ones(len(kj)), np.zeros(len(kj))
    # x = (T, a, b): maximise b - a; a + k T >= lo_j, b + k T <= hi_j
    A = np.block([[-kj[:, None], -ones[:, None], zeros[:, None]],
                  [kj[:, None], zeros[:, None], ones[:, None]]])  # fmt: skip
    res = linprog(
        c=[0.0, 1.0, -1.0],
        A_ub=A,
        b_ub=np.concatenate([-lo_on, hi_on]),
        bounds=[(0.9 * T, 1.1 * T), (None, None), (None, None)],
        method="highs",
    )
    if res.status != 0:
        return phase, 0.0, T
    T_lp, a, b = (float(x) for x in res.x)
    return float(np.mod(0.5 * (a + b) + t0, T_lp)), b - a, T_lp


def infer_timing(
    t: FloatArray, changed: NDArray[np.bool_], h: float, stamps: CommandStamps | None = None
) -> CommandTiming:
    """Reconstruct the change instants of a log's commands (module docstring): ``changed``
    marks the grid samples ``t`` where a command changed; ``stamps``, when known, the changes
    of the log's own rows."""
    n = len(t)
    unresolved = CommandTiming("unresolved", h, np.zeros(n), h, 1.0)
    eps = JITTER * h
    exact = stamps is None or not len(stamps)
    if stamps is not None and not exact:
        lo, w = stamps.before - eps, stamps.after - stamps.before + 2.0 * eps
        shown = stamps.after  # the row that first holds the new value
    else:  # the grid's intervals, of one step exactly (ties at the grid instants stay exact)
        lo, w = t[changed] - h, np.full(int(changed.sum()), h)
        shown = t[changed]
    hi = lo + w
    if len(hi) < MIN_CHANGES:
        return unresolved
    span = float(t[-1] - t[0])
    gaps = np.diff(np.flatnonzero(changed))
    if np.mean(gaps <= 1) > 0.5:  # the commands change at the grid rate: the grid is the clock
        return unresolved
    f_nyq = 0.5 / h
    # the strongest line and its alias; the clock may be either or a whole fraction of one
    # (a clock held on a grid shows harmonics and sub-harmonics of its frequency)
    f0 = _strongest_line(hi - t[0], h, 2.0 / span, f_nyq, span)
    cands = sorted(
        {g / k for g in (f0, 2.0 * f_nyq - f0) for k in (1, 2, 3, 4) if g / k > 2.0 / span}
    )
    width = max(float(np.median(w)), (1.0 + 2.0 * JITTER) * h)
    best: tuple[float, float, float, float] | None = None
    for fc in cands:  # the lower lattice first
        if width > 0.5 / fc:
            break  # a lattice this dense explains any changes by chance: not informative
        cons, phase, pw, T = _best_period(lo, w, fc, 0.5 / span, exact)
        if cons >= CONSISTENT:
            best = (cons, phase, pw, T)
            break
    if best is None:
        return unresolved
    cons, phase, window, T = best
    # each grid change shows the latest change of the rows at or before it (the hold's own
    # rule: a row stamped after the grid instant, by however little, is not held there); its
    # tick is the latest one by the end of that change's interval (a stamp's jitter allowed),
    # on the lattice if inside the interval. A change whose row was dropped, or stamped late,
    # shows late on the grid and leads by more than a step
    tg = t[changed]
    j = np.clip(np.searchsorted(shown, tg + TIME_TOL_S, side="right") - 1, 0, len(hi) - 1)
    tick = phase + np.floor((hi[j] + eps - phase) / T + 1e-9) * T
    lead_c = tg - tick
    on = (tick > lo[j] - eps) & (lead_c >= -eps)
    lead_c[~on] = float(np.mean(lead_c[on])) if on.any() else 0.0  # the typical lead
    lead = np.zeros(n)
    lead[changed] = lead_c
    return CommandTiming("lattice", T, lead, max(window, 2.0 * eps), cons, window)


def command_timing(
    t: FloatArray,
    cols: dict[str, FloatArray],
    h: float,
    mode: TimingMode,
    stamps: CommandStamps | None = None,
) -> CommandTiming:
    """The timing of a log's commands: stamped on the grid, or inferred (module docstring),
    from the rows' own change ``stamps`` when known."""
    n = len(t)
    if mode == "grid":
        return CommandTiming("grid", h, np.zeros(n), 0.0, 1.0)
    if mode != "infer":
        raise ValueError(f"command timing {mode!r}: allowed 'infer', 'grid'")
    return infer_timing(t, change_samples(cols, n), h, stamps)


def start_instants(t: FloatArray, lead: FloatArray) -> FloatArray:
    """When the command held at each sample began [s], ``t - lead``, made non-decreasing: a
    sample after which the command changes with a lead of more than one step (or an
    unchanged sample, whose instant is its own) takes the later change's instant. Its command
    equals the one before it, so the commands active at any time are unchanged, and the
    instants can be searched."""
    out: FloatArray = np.minimum.accumulate((t - lead)[::-1])[::-1]
    return out


def steps_of(t: FloatArray, e: FloatArray) -> NDArray[np.int64]:
    """The grid step ``i`` (``t_i < e <= t_{i+1}``) each instant ``e`` falls in (-1 before)."""
    out: NDArray[np.int64] = np.searchsorted(t, e, side="left") - 1
    return out


def interval_mean(t: FloatArray, u: FloatArray, lead: FloatArray) -> FloatArray:
    """Mean over each interval ``[t_i, t_{i+1})`` (length ``n - 1``) of a held command whose
    value logged at ``t_j`` began at ``t_j - lead_j``."""
    n = len(u)
    e = start_instants(t, lead)
    act = np.clip(np.searchsorted(e, t[:-1], side="right") - 1, 0, n - 1)
    out: FloatArray = u[act].astype(np.float64)
    du = np.diff(u, prepend=u[0])
    st = steps_of(t, e)
    j = np.flatnonzero((st >= 0) & (st < n - 1) & (du != 0.0))
    h = np.diff(t)
    np.add.at(out, st[j], du[j] * (t[st[j] + 1] - e[j]) / h[st[j]])
    return out
