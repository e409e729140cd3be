"""Each log's command clock, aligned within its phase window by the attitude response.

The timeline a controller clock gives (:mod:`.timing`) is exact in its pattern; its constant
part is known to the lattice's phase window only (10 ms for a 20 Hz clock on a 50 Hz grid),
so every such log is off by its own constant, up to half the window, and the constants differ
from log to log with the clocks' phases. The attitude response resolves that constant much
better than the window: a 0.5 rad command step moves the angle by some 5 mrad per ms, against
a noise of a few mrad. So :func:`align_clocks` shifts each lattice log's commands by the
offset within ``+-window / 2`` that fits its attitude best with the simulation as given.

Within the window the log cannot tell its clock's offset from a change of the vehicle's delay,
so a delay change is absorbed up to half the window (some 5 ms), well below the commands'
timing resolution (one log step), below which no timing change is reported anyway; a larger
change is left to the analysis, less that half window. Logs off a lattice (stamped on the
grid, or unresolved) are left as they are.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

from scipy.optimize import minimize_scalar

from sysid.discrepancy.data import Track, with_timing
from sysid.discrepancy.model import attitude_residuals

XTOL_S = 1e-4
"""Tolerance [s] of each log's offset."""


def clock_offset(tr: Track, P: Mapping[str, float], axes: Sequence[str]) -> float:
    """The offset [s] (commands earlier when positive) within the track's phase window that
    fits its attitude best; 0 off a lattice."""
    half = 0.5 * tr.timing.window
    if tr.timing.kind != "lattice" or half <= 0.0 or not axes or not tr.att_mask.any():
        return 0.0

    def sse(c: float) -> float:  # the attitude replay only: the thrust means need not follow
        e = attitude_residuals(dataclasses.replace(tr, timing=tr.timing.shifted(c)), P, axes)
        return float(e @ e)

    res = minimize_scalar(sse, bounds=(-half, half), method="bounded", options={"xatol": XTOL_S})
    return float(res.x)


def align_clocks(
    groups: Sequence[Sequence[Track]], P: Mapping[str, float], axes: Sequence[str]
) -> tuple[list[list[Track]], dict[str, float]]:
    """Each group of tracks with its lattice clocks aligned (module docstring), and the offset
    [s] applied to each lattice track, by name."""
    offsets: dict[str, float] = {}
    out: list[list[Track]] = []
    for trs in groups:
        aligned = []
        for tr in trs:
            if tr.timing.kind == "lattice" and tr.timing.window > 0:
                offsets[tr.name] = clock_offset(tr, P, axes)
                tr = with_timing(tr, tr.timing.shifted(offsets[tr.name]))
            aligned.append(tr)
        out.append(aligned)
    return out, offsets
