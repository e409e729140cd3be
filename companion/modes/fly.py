"""``companion fly``: take off, fly a reference path with a controller, land, report.

The controller is chosen by name from the registry :data:`companion.modes.laps.CONTROLLERS`
(``pid``, ``lqr``, ``mpcc``; what each does is described there). Every flight takes off with
the autopilot's AUTO_TAKEOFF, reaches the path start with the PID, flies one lap with the
chosen controller, and lands with NAV_LAND. The report gives the contouring error of the lap
(distance of the flown positions to the path), the clearance to the obstacle and the
controller's own figures (for the MPCC: the prediction error of its plans and the solve-time
statistics).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from tqdm import tqdm

from companion.control.base import HoldReference
from companion.control.pid import PositionPID
from companion.errors import UsageError
from companion.flight import mission
from companion.flight.testbed import THESIS_PATH_ALTITUDE_M
from companion.model.quadrotor import NominalModel
from companion.modes.laps import CONTROLLERS, fly_reference
from companion.modes.session import Session, SessionOptions
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import Obstacle
from companion.mpcc.solver import SqpSolver
from companion.path.metrics import lap_safety
from companion.path.paths import NAMED_PATHS as PATHS
from companion.path.paths import Path, Polyline, TrackingReference
from companion.path.paths import named_path as make_path
from companion.telemetry.mcap_recorder import McapRecorder

log = logging.getLogger(__name__)

__all__ = [
    "CONTROLLERS",
    "PATHS",
    "FlyOptions",
    "clearances",
    "contour_errors",
    "fly_reference",
    "make_path",
    "run_fly",
]


@dataclass(frozen=True, slots=True)
class FlyOptions:
    """What to fly. ``controller`` a name of :data:`CONTROLLERS`; ``speed`` [m/s] the path
    speed of the PID and the LQR; the MPCC tracks ``v_ref`` of its settings ``mpcc`` (a TOML
    file read by the strict loader, or the settings themselves; None: the defaults, 2 m/s as
    thesis Table 3-1), ``constraints`` and ``delta`` override its constraint kind and delta;
    ``mpcc_solver`` a solver already built for this path and those settings (a campaign reuses
    one per worker), None: built for the flight."""

    session: SessionOptions
    controller: str = "pid"
    path: str = "square"
    speed: float = 1.0
    altitude: float = THESIS_PATH_ALTITUDE_M
    progress: bool = True
    gp: FsPath | None = None
    mpcc: FsPath | MpccConfig | None = None  # MPCC settings; None: the defaults
    constraints: str | None = None  # None: the MPCC settings' ("chance" by default)
    delta: float | None = None  # None: the MPCC settings' (0.05 by default)
    obstacle: bool = True
    compile: bool = True
    mpcc_solver: SqpSolver | None = None


def contour_errors(path: Path, positions: np.ndarray, samples: int = 4000) -> np.ndarray:
    """Distance [m] of each position (N x 3, ENU) to the path (dense nearest point)."""
    pts = path.points(samples)
    diff = positions[:, None, :] - pts[None, :, :]
    out: np.ndarray = np.sqrt(np.min(np.einsum("nkd,nkd->nk", diff, diff), axis=1))
    return out


def clearances(obstacles: list[Obstacle], positions: np.ndarray, r_quad: float) -> np.ndarray:
    """Horizontal clearance [m] of each position to the nearest obstacle, minus both radii."""
    if not obstacles or len(positions) == 0:
        return np.full(len(positions), np.inf)
    per = [
        np.hypot(positions[:, 0] - o.x, positions[:, 1] - o.y) - o.radius - r_quad
        for o in obstacles
    ]
    out: np.ndarray = np.min(np.vstack(per), axis=0)
    return out


def _record_scene(recorder: McapRecorder | None, path: Path, obstacles: list[Obstacle]) -> None:
    """The reference path and the obstacles (circles at the path altitude) in the 3-D scene."""
    if recorder is None:
        return
    recorder.path(path.points(400))
    a = np.linspace(0.0, 2.0 * math.pi, 64)
    z = np.full(64, float(path.position(0.0)[2]))
    for k, o in enumerate(obstacles):
        ring = np.column_stack([o.x + o.radius * np.cos(a), o.y + o.radius * np.sin(a), z])
        recorder.path(ring, entity_id=f"obstacle/{k}")


def run_fly(options: FlyOptions) -> dict[str, Any]:
    """Fly the mission; returns the machine-readable results."""
    factory = CONTROLLERS.get(options.controller)
    if factory is None:
        raise UsageError(f"controller {options.controller!r}: allowed {list(CONTROLLERS)}")
    path = make_path(options.path, options.altitude)
    vehicle = options.session.vehicle
    model = NominalModel.from_vehicle(vehicle)
    lap_ctrl = factory(options, path, model)  # before the session: an MPCC is built here
    obstacles = lap_ctrl.obstacles
    wall0 = time.monotonic()
    with Session(options.session) as session:
        loop = session.loop
        _record_scene(session.recorder, path, obstacles)
        mission.wait_ready(loop)
        hover = mission.take_off(loop, options.altitude)
        hold = HoldReference(
            mission.takeoff_hold_point(hover, options.altitude), yaw=float(hover.euler[2])
        )
        pid = PositionPID(model, hold)
        state = mission.start_offboard(loop, pid)
        start = path.position(0.0)
        transit = Polyline([state.p_enu[:2], start[:2]], closed=False, z=options.altitude)
        bar = tqdm(
            desc=f"fly {options.path} ({options.controller})",
            unit="step",
            disable=not options.progress,
            leave=False,
        )
        if transit.length > 0.05:
            to_start = TrackingReference(transit, options.speed, t_start=state.t, ramp_time=1.0)
            fly_reference(loop, pid, to_start, to_start.duration + 1.0, bar)
        t_lap = loop.require_state().t
        lap_states = lap_ctrl.fly(loop, pid, session.sink, bar)
        lap_time = lap_states[-1].t - t_lap
        end = lap_states[-1]
        fly_reference(
            loop, pid, HoldReference(mission.takeoff_hold_point(end, options.altitude)), 2.0, bar
        )
        bar.close()
        mission.land(loop)
        stats, link_stats, lockstep = loop.stats, session.link.stats, session.link.lockstep
        autopilot = session.link.autopilot_version
    positions = np.array([s.p_enu for s in lap_states])
    errors = contour_errors(path, positions)
    clear = clearances(obstacles, positions, vehicle.body.radius)
    result: dict[str, Any] = {
        "mode": "fly",
        "controller": options.controller,
        "path": options.path,
        "seed": options.session.seed,
        "lockstep": lockstep,
        "autopilot": autopilot,
        "wind": str(options.session.wind) if options.session.wind else None,
        "gp": str(options.gp) if options.gp else None,
        "path_length_m": path.length,
        "lap_time_s": lap_time,
        "contour_rmse_m": float(np.sqrt(np.mean(errors**2))),
        "contour_max_m": float(np.max(errors)),
        "min_clearance_m": float(np.min(clear)) if obstacles else None,
        "collisions": int(np.sum((clear[1:] < 0) & (clear[:-1] >= 0)) + (clear[0] < 0))
        if obstacles
        else 0,
        **lap_safety(errors, clear),
        "sim_time_s": stats.sim_s,
        "wall_time_s": time.monotonic() - wall0,
        "loop_speedup": stats.speedup,
        "steps": stats.steps,
        "controller_fallbacks": stats.fallbacks,
        "setpoints_refused": link_stats.setpoints_refused,
        "frames_rejected": link_stats.rejected,
        "record": str(options.session.record) if options.session.record else None,
    }
    return result | lap_ctrl.figures(clear)
