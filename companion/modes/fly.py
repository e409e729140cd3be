"""``companion fly``: take off, fly a reference path with a controller, land, report.

- ``--controller pid``: the PID flies the path by time (constant speed along the arc length,
  smooth ramps). It knows nothing of obstacles.
- ``--controller mpcc``: the GP-MPCC flies one lap by progress, with the thesis' obstacle at
  the origin (``--no-obstacle`` removes it), the GP wind map if ``--gp`` is given, and the
  chance (``--constraints chance``, eq. 3-26) or ellipsoidal constraints. The solver's compiled
  code is built (or found in the cache) before the session starts, never during the flight.

Both take off with the autopilot's AUTO_TAKEOFF, reach the path start with the PID, and land
with NAV_LAND. The report gives the contouring error of the lap (distance of the flown
positions to the path), the clearance to the obstacle and, for the MPCC, the prediction error
of its plans and the solve-time statistics.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np
from tqdm import tqdm

from companion.control.base import HoldReference
from companion.control.pid import PositionPID
from companion.flight import mission
from companion.flight.loop import FlightLoop
from companion.gp.model import GPMap
from companion.model.quadrotor import NominalModel
from companion.modes.session import Session, SessionOptions
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import THESIS_OBSTACLE, Obstacle
from companion.mpcc.controller import MpccController
from companion.mpcc.solver import build
from companion.path.metrics import lap_safety
from companion.path.paths import NAMED_PATHS as PATHS
from companion.path.paths import Path, Polyline, TrackingReference
from companion.path.paths import named_path as make_path
from companion.state import VehicleState
from companion.telemetry.mcap_recorder import McapRecorder
from companion.telemetry.sink import TelemetrySink

log = logging.getLogger(__name__)

CONSTRAINTS = {"chance": "gaussian", "ellipsoid": "ellipsoidal"}
__all__ = [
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
    """What to fly. ``speed`` [m/s] is the PID's path speed; the MPCC tracks ``v_ref`` of its
    configuration ``mpcc`` (2 m/s, thesis Table 3-1; ``constraints`` and ``delta`` override
    its constraint kind and delta)."""

    session: SessionOptions
    controller: str = "pid"
    path: str = "square"
    speed: float = 1.0
    altitude: float = 1.0
    progress: bool = True
    gp: FsPath | None = None
    constraints: str = "chance"
    delta: float = 0.05
    obstacle: bool = True
    compile: bool = True
    mpcc: MpccConfig = field(default_factory=MpccConfig)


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


def fly_reference(
    loop: FlightLoop,
    pid: PositionPID,
    reference: TrackingReference | HoldReference,
    duration_s: float,
    bar: tqdm | None = None,
) -> list[VehicleState]:
    """Fly ``reference`` with the PID for ``duration_s`` [s] of autopilot time."""
    pid.set_reference(reference)
    states: list[VehicleState] = []
    for _ in range(math.ceil(duration_s * mission.STEPS_PER_S)):
        states.append(loop.step(pid))
        if bar is not None:
            bar.update(1)
    return states


def _mpcc_controller(options: FlyOptions, path: Path, model: NominalModel) -> MpccController:
    if options.constraints not in CONSTRAINTS:
        raise ValueError(f"constraints {options.constraints!r}: allowed {list(CONSTRAINTS)}")
    if not 0.0 < options.delta < 0.5:
        raise ValueError(f"delta = {options.delta!r}: allowed (0, 0.5)")
    config = dataclasses.replace(
        options.mpcc, constraint=CONSTRAINTS[options.constraints], delta=options.delta
    )
    gp = GPMap.load(options.gp) if options.gp is not None else None
    ctrl = MpccController(
        path,
        model,
        config,
        gp=gp,
        obstacles=[THESIS_OBSTACLE] if options.obstacle else [],
        distance=path.length,
    )
    if options.compile:
        t0 = time.perf_counter()
        build(ctrl.ocp)  # before the flight: found in the cache after the first build
        log.info("MPCC code ready in %.1f s", time.perf_counter() - t0)
        ctrl = MpccController(
            path, model, config, gp=gp, obstacles=ctrl.obstacles, distance=path.length
        )
    return ctrl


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


def _fly_mpcc(
    loop: FlightLoop, ctrl: MpccController, sink: TelemetrySink, bar: tqdm, max_s: float
) -> list[VehicleState]:
    state = loop.require_state()
    ctrl.reset(state)
    states: list[VehicleState] = []
    length = ctrl.path.length
    last_plan_t = math.nan
    for _ in range(int(max_s * mission.STEPS_PER_S)):
        state = loop.step(ctrl)
        states.append(state)
        bar.update(1)
        plan = ctrl.plan
        if plan is not None and plan.t != last_plan_t:
            sink.plan(plan.t, plan.positions, plan.covariances)
            last_plan_t = plan.t
        if ctrl.progress >= length - 0.05 and float(np.linalg.norm(state.v_enu)) < 0.3:
            break
    return states


def run_fly(options: FlyOptions) -> dict[str, Any]:
    """Fly the mission; returns the machine-readable results."""
    if options.controller not in ("pid", "mpcc"):
        raise ValueError(f"controller {options.controller!r}: allowed 'pid', 'mpcc'")
    path = make_path(options.path, options.altitude)
    vehicle = options.session.vehicle
    model = NominalModel.from_vehicle(vehicle)
    ctrl = _mpcc_controller(options, path, model) if options.controller == "mpcc" else None
    if ctrl is not None:
        obstacles = ctrl.obstacles
    else:  # the PID ignores it, but the report measures the clearance all the same
        thesis_scene = options.obstacle and options.path == "lemniscate"
        obstacles = [THESIS_OBSTACLE] if thesis_scene else []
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
        if ctrl is None:
            lap = TrackingReference(path, options.speed, t_start=t_lap + 0.05, ramp_time=2.0)
            lap_states = fly_reference(loop, pid, lap, lap.duration + 2.0, bar)
        else:
            lap_states = _fly_mpcc(loop, ctrl, session.sink, bar, max_s=4.0 * path.length / 0.5)
        lap_time = lap_states[-1].t - t_lap
        end = lap_states[-1]
        fly_reference(
            loop, pid, HoldReference(mission.takeoff_hold_point(end, options.altitude)), 2.0, bar
        )
        bar.close()
        mission.land(loop)
        stats, link_stats, lockstep = loop.stats, session.link.stats, session.link.lockstep
    positions = np.array([s.p_enu for s in lap_states])
    errors = contour_errors(path, positions)
    clear = clearances(obstacles, positions, vehicle.body.radius)
    result: dict[str, Any] = {
        "mode": "fly",
        "controller": options.controller,
        "path": options.path,
        "seed": options.session.seed,
        "lockstep": lockstep,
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
    if ctrl is not None:
        result |= _mpcc_figures(ctrl, options)
    else:
        result["speed_m_s"] = options.speed
    return result


def _mpcc_figures(ctrl: MpccController, options: FlyOptions) -> dict[str, Any]:
    s = ctrl.stats
    return {
        "constraints": options.constraints,
        "delta": options.delta,
        "prediction_rmse_m": ctrl.predictions.rmse(ctrl.N),
        "prediction_rmse_1step_m": ctrl.predictions.rmse(1),
        "solve_ms": {
            "median": s.percentile_ms(50),
            "p95": s.percentile_ms(95),
            "p99": s.percentile_ms(99),
            "max": max(s.solve_ms) if s.solve_ms else math.nan,
        },
        "solve_cpu_ms": {"median": s.percentile_ms(50, "cpu"), "p95": s.percentile_ms(95, "cpu")},
        "solver_failures": s.failures,
        "solver_fallbacks": s.fallbacks,
        "deadline_misses": s.deadline_misses,
        "compiled": ctrl.solver.compiled,
    }
