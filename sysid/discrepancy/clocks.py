"""Each log's command clock, aligned by the attitude response, less the logs' common part.

The timeline a controller clock gives (:mod:`.timing`) is exact in its pattern; its constant
part is known to the lattice's phase window only (10 ms for a 20 Hz clock on a 50 Hz grid),
so every such log is off by its own constant ``e_i``, up to half the window, and the constants
differ from log to log with the clocks' phases. The attitude response resolves a log's timing
much better than the window: a 0.5 rad command step moves the angle by some 5 mrad per ms,
against a noise of a few mrad. So :func:`align_clocks` finds each lattice log's best shift
``s_i`` with the simulation as given.

A shift holds the log's own error and any timing change of the vehicle (a delay, a slower
loop), which is common to every log: ``s_i = -e_i + d``. The clocks' phases are independent of
each other and of the vehicle, so the errors average out: each log is moved by ``s_i`` less
the mean shift of the reference logs (training and validation; the held-out logs never enter
it), clipped to its window, and the common part ``d`` is left to the analysis. What stays open
is the mean of the errors, whose spread is ``sqrt(sum w_i^2 / 12) / n`` for windows ``w_i``
(about 1 ms for five 8.5 ms windows). The vehicle file's own timing was identified the same
way, from logs whose clocks were as uncertain (the analysis cannot know that a file is exact),
so a difference between the two is known to ``sqrt(2)`` times that; :func:`timing_resolution`
counts two of those (about 3 ms) as the timing resolution of the logs against the file. Logs
off a lattice (stamped on the grid, or unresolved) are left as they are.

That spread is the prior's. The moves the alignment made say more: log ``i``'s error is the
common error ``c`` less its move ``o_i``, and it lies in its window, so ``c`` lies in every
``[o_i - w_i / 2, o_i + w_i / 2]``, uniformly on their intersection (:func:`common_error_sd`).
When the logs' clocks ran at nearly the same phase their moves agree, the intersection is
nearly a whole window, and the mean of their errors is as uncertain as one log's (RotorPy
seed 5: five moves within 1 ms; their common 3 ms had been read as the vehicle's delay). The
resolution takes the larger of the two spreads: moves spread by a vehicle that is not the
model's would make the intersection narrower than the clocks alone do.

The analysis tests the simulation as given first: when every reference log's best shift lies
within its half window (:func:`clocks_explain`), the clocks' errors alone explain them, no
timing change of the vehicle is needed, and each log is moved by its whole shift. Handing the
mean back then only hands the analysis a shift the data do not ask for: three lockstep
emulator flights run their clocks at one phase, their common error is known to a whole window,
and a second-order loop fitted that handed-back shift on clean flights. Only when some shift
lies outside its window is the mean handed back, or when the analysis on the clocks as
given still names an attitude cause (:func:`.diagnose.diagnose` then runs again): the vehicle's
attitude timing is then not the file's, and a loop's lag left inside the windows would be
absorbed by the clocks (logged seed 305: a second-order loop's omega_n came out 24 % high).
The identification
(:mod:`.timeline_fit`) estimates the vehicle's delay instead of testing it and always hands
the mean back (``null_first=False``): absorbed, the file's prior delay would stand whenever it
is less than a window wrong.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.optimize import minimize_scalar

from sysid.discrepancy.data import Track, with_timing
from sysid.discrepancy.model import attitude_residuals

XTOL_S = 1e-4
"""Tolerance [s] of each log's shift."""
SEARCH_MARGIN_S = 0.05
"""How far [s] beyond its half window a log's best shift is searched: a vehicle's timing
change moves every log's shift by as much."""
SCAN_STEP_S = 0.002
"""The coarse scan's step [s] before the bounded refinement (the fit's minimum is narrower
than the search range and may not be the only one)."""
CONSISTENT_TOL_S = 5e-4
"""How far [s] beyond its half window a log's best shift may lie and still be taken for its
clock's error alone (the shift's own scatter, a fraction of a ms)."""
RESOLUTION_Z = 2.0
"""Standard deviations of the logs' mean clock error against the file's (module docstring)
counted as their timing resolution."""


def _on_lattice(tr: Track) -> bool:
    return tr.timing.kind == "lattice" and tr.timing.window > 0.0 and bool(tr.att_mask.any())


def clock_shift(tr: Track, P: Mapping[str, float], axes: Sequence[str]) -> float:
    """The shift [s] of the track's commands (earlier when positive) that fits its attitude
    best with ``P``, within ``+-(window / 2 + SEARCH_MARGIN_S)``; 0 off a lattice."""
    if not _on_lattice(tr) or not axes:
        return 0.0
    reach = 0.5 * tr.timing.window + SEARCH_MARGIN_S

    def sse(c: float) -> float:  # the attitude replay only: the thrust means need not follow
        e = attitude_residuals(dataclasses.replace(tr, timing=tr.timing.shifted(c)), P, axes)
        return float(e @ e)

    grid = np.linspace(-reach, reach, 2 * math.ceil(reach / SCAN_STEP_S) + 1)
    best = float(grid[int(np.argmin([sse(float(c)) for c in grid]))])
    step = float(grid[1] - grid[0])
    lo, hi = max(best - step, -reach), min(best + step, reach)
    res = minimize_scalar(sse, bounds=(lo, hi), method="bounded", options={"xatol": XTOL_S})
    return float(res.x)


def common_error_sd(windows: Sequence[float], moves: Sequence[float]) -> float:
    """Standard deviation [s] of the logs' common clock error given the moves ``moves`` [s]
    the alignment made to logs with phase windows ``windows`` [s]: uniform on the intersection
    of ``[o_i - w_i / 2, o_i + w_i / 2]`` (module docstring); 0 when they do not intersect."""
    lo = max(o - 0.5 * w for o, w in zip(moves, windows, strict=True))
    hi = min(o + 0.5 * w for o, w in zip(moves, windows, strict=True))
    return max(hi - lo, 0.0) / math.sqrt(12.0)


def timing_resolution(tracks: Sequence[Track], moves: Mapping[str, float] | None = None) -> float:
    """The timing resolution [s] of the tracks together against the vehicle file: the largest
    of the other tracks' own and, for the lattice tracks, :data:`RESOLUTION_Z` standard
    deviations of their mean clock error less the file's (as uncertain: module docstring).
    That spread is the larger of the prior's (each error uniform over its window, independent
    of the others) and, given the alignment's ``moves`` [s] by track name, the posterior's
    (:func:`common_error_sd`)."""
    lattice = [tr for tr in tracks if _on_lattice(tr)]
    own = [tr.timing.resolution for tr in tracks if not _on_lattice(tr)]
    if lattice:
        w = [tr.timing.window for tr in lattice]
        mean_sd = math.sqrt(sum(x * x for x in w) / 12.0) / len(w)
        if moves is not None and all(tr.name in moves for tr in lattice):
            mean_sd = max(mean_sd, common_error_sd(w, [moves[tr.name] for tr in lattice]))
        own.append(RESOLUTION_Z * math.sqrt(2.0) * mean_sd)
    return max(own, default=0.0)


def clocks_explain(shifts: Sequence[float], windows: Sequence[float]) -> bool:
    """Whether the logs' clock errors alone explain their best shifts [s]: every shift within
    its half window [s], to :data:`CONSISTENT_TOL_S` (module docstring)."""
    return all(abs(s) <= 0.5 * w + CONSISTENT_TOL_S for s, w in zip(shifts, windows, strict=True))


def align_clocks(
    groups: Sequence[Sequence[Track]],
    P: Mapping[str, float],
    axes: Sequence[str],
    reference: int = 2,
    null_first: bool = True,
) -> tuple[list[list[Track]], dict[str, float], float]:
    """Each group of tracks with its lattice clocks aligned, the offset [s] applied to each
    lattice track by name, and the common shift [s] handed back to the analysis (module
    docstring: the mean shift of the first ``reference`` groups' lattice tracks, or 0 when
    ``null_first`` and their clocks explain their shifts)."""
    shifts = {tr.name: clock_shift(tr, P, axes) for trs in groups for tr in trs if _on_lattice(tr)}
    ref = [tr for trs in groups[:reference] for tr in trs if tr.name in shifts]
    ref_shifts = [shifts[tr.name] for tr in ref]
    common = float(np.mean(ref_shifts)) if ref else 0.0
    if null_first and clocks_explain(ref_shifts, [tr.timing.window for tr in ref]):
        common = 0.0
    offsets: dict[str, float] = {}
    out: list[list[Track]] = []
    for trs in groups:
        aligned = []
        for tr in trs:
            if tr.name in shifts:
                half = 0.5 * tr.timing.window
                offsets[tr.name] = float(np.clip(shifts[tr.name] - common, -half, half))
                tr = with_timing(tr, tr.timing.shifted(offsets[tr.name]))
            aligned.append(tr)
        out.append(aligned)
    return out, offsets, common
