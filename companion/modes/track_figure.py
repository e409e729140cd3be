"""The flown tracks round the obstacle, with the plans' covariance ellipses and the path (PNG).

:func:`track_figure` draws, in the x-y plane [m, ENU]: the reference path (dashed), each
obstacle and its ``r_quad + r_obst`` disc (the region the chance constraint keeps the vehicle's
centre out of), the flown tracks (one colour each), and for every track a few of its plans near
the obstacle: the predicted positions and, at each ``ellipse_every``-th point, the confidence
ellipse of its position covariance with probability ``1 - delta`` (semi-axes ``kappa
sqrt(lambda_i)``, ``kappa = sqrt(-2 ln delta)``: the ellipse of eq. 3-20, the covariances the
constraints used, GP variance and model error together). :func:`track_figure_from_logs` reads
the same from the companion's MCAP flight logs (``/state`` and ``/plan``). The view is the
square of half-width ``view_m`` round the first obstacle. Matplotlib's object API (no pyplot).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Ellipse
from numpy.typing import NDArray

from companion.flight.testbed import THESIS_PATH_ALTITUDE_M
from companion.modes.wind_figures import DPI, ITERATION_COLOURS
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import THESIS_OBSTACLE, Obstacle, ellipse_axes
from companion.path.paths import named_path
from companion.telemetry.mcap_reader import read_recording

FloatArray = NDArray[np.float64]

PLAN_NEAR_M: Final = 1.5
"""Plans whose first point is this close to the r_quad + r_obst disc are candidates [m]."""


@dataclass(frozen=True, slots=True)
class FlownTrack:
    """One flight: ``label``, flown positions (N, 2+) [m] and its plans, each a pair of
    predicted positions (K, 2+) [m] and position covariances (K, 2, 2) [m^2] (or None)."""

    label: str
    positions: FloatArray
    plans: tuple[tuple[FloatArray, FloatArray | None], ...] = ()


def _near_plans(
    track: FlownTrack, obstacles: Sequence[Obstacle], r_quad: float, count: int
) -> list[tuple[FloatArray, FloatArray | None]]:
    """Up to ``count`` plans starting near an obstacle, evenly spread over those."""
    near = []
    for pos, cov in track.plans:
        gap = min(
            float(np.hypot(pos[0, 0] - o.x, pos[0, 1] - o.y)) - o.radius - r_quad for o in obstacles
        )
        if gap < PLAN_NEAR_M:
            near.append((pos, cov))
    if len(near) <= count:
        return near
    idx = np.linspace(0, len(near) - 1, count).round().astype(int)
    return [near[i] for i in idx]


def track_figure(
    path: Path,
    reference: FloatArray,
    tracks: Sequence[FlownTrack],
    obstacles: Sequence[Obstacle],
    *,
    r_quad: float,
    delta: float = 0.05,
    plans_per_track: int = 4,
    ellipse_every: int = 5,
    view_m: float = 2.5,
    title: str = "flown tracks round the obstacle",
) -> Path:
    """Write the figure (module docstring) to ``path``; ``reference`` (M, 2+) path points."""
    if not obstacles:
        raise ValueError("track_figure: needs at least one obstacle (the view is centred on it)")
    if ellipse_every < 1 or plans_per_track < 0 or not view_m > 0:
        raise ValueError(
            f"ellipse_every = {ellipse_every!r} (>= 1), plans_per_track = {plans_per_track!r} "
            f"(>= 0), view_m = {view_m!r} (> 0)"
        )
    fig = Figure(figsize=(7.0, 6.4), layout="constrained")
    ax = fig.add_subplot()
    ref = np.asarray(reference, dtype=np.float64)
    ax.plot(ref[:, 0], ref[:, 1], "k--", lw=0.8, label="reference path")
    for o in obstacles:
        ax.add_patch(Circle((o.x, o.y), o.radius, color="0.35", zorder=3))
        ax.add_patch(Circle((o.x, o.y), o.radius + r_quad, fill=False, ec="red", lw=1.2, zorder=3))
    ax.plot([], [], color="red", lw=1.2, label="$r_{quad} + r_{obst}$")
    for k, tr in enumerate(tracks):
        colour = ITERATION_COLOURS[k % len(ITERATION_COLOURS)]
        p = np.asarray(tr.positions, dtype=np.float64)
        ax.plot(p[:, 0], p[:, 1], color=colour, lw=1.3, label=tr.label, zorder=4)
        for pos, cov in _near_plans(tr, obstacles, r_quad, plans_per_track):
            ax.plot(pos[:, 0], pos[:, 1], ".", color=colour, ms=2.5, alpha=0.7, zorder=4)
            if cov is None:
                continue
            axes, U = ellipse_axes(np.asarray(cov)[::ellipse_every], delta)
            for (a, b), rot, centre in zip(axes, U, pos[::ellipse_every], strict=True):
                angle = math.degrees(math.atan2(rot[1, 0], rot[0, 0]))
                ax.add_patch(
                    Ellipse(
                        (float(centre[0]), float(centre[1])),
                        2 * float(a),
                        2 * float(b),
                        angle=angle,
                        fill=False,
                        ec=colour,
                        lw=0.6,
                        alpha=0.8,
                        zorder=4,
                    )
                )
    o0 = obstacles[0]
    ax.set_xlim(o0.x - view_m, o0.x + view_m)
    ax.set_ylim(o0.y - view_m, o0.y + view_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (east)")
    ax.set_ylabel("y [m] (north)")
    ax.set_title(f"{title}\nplans near the obstacle, {1 - delta:.0%} position ellipses")
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(True, lw=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    return path


def read_track(label: str, log: Path) -> FlownTrack:
    """The ``/plan`` messages of one flight log and the ``/state`` positions flown while they
    came (the controller's lap: not the take-off, the transit or the landing)."""
    rec = read_recording(log)
    plan_msgs = rec.topic("/plan")
    if not plan_msgs:
        raise ValueError(f"{log}: no /plan messages (not an MPCC flight)")
    t0, t1 = float(plan_msgs[0].data["t"]), float(plan_msgs[-1].data["t"])
    pos = np.array(
        [m.data["p_enu"][:2] for m in rec.topic("/state") if t0 <= float(m.data["t"]) <= t1],
        dtype=np.float64,
    ).reshape(-1, 2)
    plans = []
    for m in plan_msgs:
        p = np.asarray(m.data["positions"], dtype=np.float64)
        c = m.data.get("covariances")
        plans.append((p, None if c is None else np.asarray(c, dtype=np.float64)[:, :2, :2]))
    return FlownTrack(label, pos, tuple(plans))


def track_figure_from_logs(
    path: Path,
    logs: Sequence[tuple[str, Path]],
    reference: FloatArray,
    obstacles: Sequence[Obstacle],
    *,
    r_quad: float,
    delta: float = 0.05,
) -> Path:
    """:func:`track_figure` of MCAP flight logs given as ``(label, file)`` pairs."""
    tracks = [read_track(label, log) for label, log in logs]
    return track_figure(path, reference, tracks, obstacles, r_quad=r_quad, delta=delta)


def lemniscate_track_figure(
    path: Path,
    logs: Sequence[tuple[str, Path]],
    *,
    r_quad: float = MpccConfig().r_quad,
    delta: float = MpccConfig().delta,
    altitude: float = THESIS_PATH_ALTITUDE_M,
) -> Path:
    """The thesis scene (``companion fly --path lemniscate``, the obstacle at the origin) for
    MPCC flight logs ``(label, file)``; ``r_quad`` [m] the radius the constraints used."""
    ref = named_path("lemniscate", altitude).points(600)
    return track_figure_from_logs(path, logs, ref, [THESIS_OBSTACLE], r_quad=r_quad, delta=delta)


__all__ = [
    "FlownTrack",
    "lemniscate_track_figure",
    "read_track",
    "track_figure",
    "track_figure_from_logs",
]
