"""How each controller of ``companion fly`` flies one lap: the controller registry.

:data:`CONTROLLERS` maps the name given to ``--controller`` to a factory. A factory builds a
:class:`Lap` before the session starts (an MPCC's compiled code included, never during the
flight); the lap is flown once the mission's PID has brought the vehicle to the path start:

- ``pid``: the mission's PID (:class:`~companion.control.pid.PositionPID`, its integrators
  warm from the transit) flies the path by time: constant speed along the arc length, smooth
  ramps. It knows nothing of obstacles.
- ``lqr``: the hover LQR (:class:`~companion.control.lqr.HoverLQR`, full state, feed-forward
  of the reference acceleration) flies the same time-parameterised reference.
- ``mpcc``: the GP-MPCC flies one lap by progress, with the thesis' obstacle at the origin
  (``--no-obstacle`` removes it), the GP wind map of ``--gp`` and the settings of ``--mpcc``.

Adding a controller: a factory returning a :class:`Lap` and one entry in :data:`CONTROLLERS`
(``docs/extending.md``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from companion.config import load
from companion.control.base import HoldReference, OverridableController, ReferenceSource
from companion.control.lqr import HoverLQR
from companion.control.pid import PositionPID
from companion.errors import UsageError
from companion.flight import mission
from companion.flight.loop import FlightLoop
from companion.gp.model import GPMap
from companion.model.quadrotor import NominalModel
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import THESIS_OBSTACLE, Obstacle
from companion.mpcc.controller import MpccController
from companion.path.metrics import command_steps
from companion.path.paths import Path, TrackingReference
from companion.state import VehicleState
from companion.telemetry.sink import TelemetrySink

if TYPE_CHECKING:
    from companion.modes.fly import FlyOptions

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]


def lap_time_limit_s(length: float) -> float:
    """How long an MPCC lap of ``length`` [m] may take [s]: four times the lap at 0.5 m/s.
    A lap still short of the end then is reported unfinished (``lap_completed`` false)."""
    return 4.0 * length / 0.5


CONSTRAINTS = {"chance": "gaussian", "ellipsoid": "ellipsoidal"}
"""``--constraints`` names of the MPCC's obstacle constraints (eq. 3-26, eq. 3-20)."""


class Tracker(OverridableController, Protocol):
    """A controller that follows a time-parameterised reference (the PID, the LQR)."""

    def set_reference(self, reference: ReferenceSource) -> None: ...


def fly_reference(
    loop: FlightLoop,
    controller: Tracker,
    reference: ReferenceSource,
    duration_s: float,
    bar: tqdm | None = None,
) -> list[VehicleState]:
    """Fly ``reference`` with ``controller`` for ``duration_s`` [s] of autopilot time."""
    controller.set_reference(reference)
    states: list[VehicleState] = []
    for _ in range(math.ceil(duration_s * mission.STEPS_PER_S)):
        states.append(loop.step(controller))
        if bar is not None:
            bar.update(1)
    return states


class Lap(Protocol):
    """One lap of the path with one controller, and what the report says about it."""

    @property
    def obstacles(self) -> list[Obstacle]:
        """The obstacles of the scene (the report measures the clearance to them) [m, ENU]."""
        ...

    def fly(
        self, loop: FlightLoop, pid: PositionPID, sink: TelemetrySink, bar: tqdm
    ) -> list[VehicleState]:
        """Fly the lap from the path start; ``pid`` is the mission's PID that brought the
        vehicle there. Returns the states of the lap."""
        ...

    def figures(self, clearance: FloatArray) -> dict[str, Any]:
        """The controller's own results, merged into the report; ``clearance`` (n,) [m] of
        the lap's states to the obstacle disc (:mod:`companion.path.metrics`)."""
        ...


LapFactory = Callable[["FlyOptions", Path, NominalModel], Lap]


@dataclass
class TrackingLap:
    """The path by time at ``speed`` [m/s] with a :class:`Tracker` (None: the mission's PID)."""

    controller: Tracker | None
    path: Path
    speed: float
    obstacles: list[Obstacle]

    def fly(
        self, loop: FlightLoop, pid: PositionPID, sink: TelemetrySink, bar: tqdm
    ) -> list[VehicleState]:
        del sink
        ctrl = pid if self.controller is None else self.controller
        t0 = loop.require_state().t
        lap = TrackingReference(self.path, self.speed, t_start=t0 + 0.05, ramp_time=2.0)
        return fly_reference(loop, ctrl, lap, lap.duration + 2.0, bar)

    def figures(self, clearance: FloatArray) -> dict[str, Any]:
        del clearance
        return {"speed_m_s": self.speed}


def _scene(options: FlyOptions) -> list[Obstacle]:
    """A tracker ignores the obstacle, but the report measures the clearance all the same."""
    return [THESIS_OBSTACLE] if options.obstacle and options.path == "lemniscate" else []


def pid_lap(options: FlyOptions, path: Path, model: NominalModel) -> Lap:
    """``--controller pid``: the mission's PID flies the path by time."""
    del model
    return TrackingLap(None, path, options.speed, _scene(options))


def lqr_lap(options: FlyOptions, path: Path, model: NominalModel) -> Lap:
    """``--controller lqr``: the hover LQR flies the path by time."""
    start = path.position(0.0)
    lqr = HoverLQR(model, HoldReference((float(start[0]), float(start[1]), float(start[2]))))
    return TrackingLap(lqr, path, options.speed, _scene(options))


@dataclass
class MpccLap:
    """One lap by progress with the GP-MPCC (``options`` for the report)."""

    controller: MpccController
    options: FlyOptions
    completed: bool = False  # set by fly(): the end of the path reached, at rest
    commands: list[FloatArray] = field(default_factory=list)  # set by fly(): one per state

    @property
    def obstacles(self) -> list[Obstacle]:
        return self.controller.obstacles

    def fly(
        self, loop: FlightLoop, pid: PositionPID, sink: TelemetrySink, bar: tqdm
    ) -> list[VehicleState]:
        del pid
        ctrl = self.controller
        ctrl.reset(loop.require_state())
        states: list[VehicleState] = []
        length = ctrl.path.length
        last_plan_t = math.nan
        self.completed = False
        self.commands = []
        for _ in range(math.ceil(lap_time_limit_s(length) * mission.STEPS_PER_S)):
            state = loop.step(ctrl)
            states.append(state)
            assert loop.last_command is not None  # set by every step
            self.commands.append(loop.last_command)
            bar.update(1)
            plan = ctrl.plan
            if plan is not None and plan.t != last_plan_t:
                sink.plan(plan.t, plan.positions, plan.covariances)
                last_plan_t = plan.t
            if ctrl.progress >= length - 0.05 and float(np.linalg.norm(state.v_enu)) < 0.3:
                self.completed = True
                break
        if not self.completed:
            log.warning(
                "MPCC lap unfinished: %.1f of %.1f m after the %.1f s limit",
                ctrl.progress,
                length,
                lap_time_limit_s(length),
            )
        return states

    def figures(self, clearance: FloatArray) -> dict[str, Any]:
        ctrl, s = self.controller, self.controller.stats
        steps = command_steps(self.commands, clearance) if len(clearance) else {}
        return steps | {
            "lap_completed": self.completed,
            "progress_m": ctrl.progress,
            "constraints": {v: k for k, v in CONSTRAINTS.items()}[ctrl.config.constraint],
            "delta": ctrl.config.delta,
            "mpcc": None if self.options.mpcc is None else str(self.options.mpcc),
            "prediction_rmse_m": ctrl.predictions.rmse(ctrl.N),
            "prediction_rmse_1step_m": ctrl.predictions.rmse(1),
            "quantile_scale": (
                None
                if ctrl.calibration is None
                else {"final": ctrl.calibration.scale, "max": ctrl.calibration.max_scale}
            ),
            "offset_free_estimate_mps2": (
                None if ctrl.disturbance is None else ctrl.disturbance.estimate.tolist()
            ),
            "solve_ms": {
                "median": s.percentile_ms(50),
                "p95": s.percentile_ms(95),
                "p99": s.percentile_ms(99),
                "max": max(s.solve_ms) if s.solve_ms else math.nan,
            },
            "solve_cpu_ms": {
                "median": s.percentile_ms(50, "cpu"),
                "p95": s.percentile_ms(95, "cpu"),
            },
            "solver_failures": s.failures,
            "solver_fallbacks": s.fallbacks,
            "deadline_misses": s.deadline_misses,
            "compiled": ctrl.solver.compiled,
        }


def mpcc_config(options: FlyOptions) -> MpccConfig:
    """The MPCC settings: ``--mpcc`` (a file, strictly loaded; or given as they are) or the
    defaults, with the flags'."""
    if isinstance(options.mpcc, MpccConfig):
        config = options.mpcc
    else:
        config = load(MpccConfig, options.mpcc) if options.mpcc is not None else MpccConfig()
    if options.constraints is not None:
        if options.constraints not in CONSTRAINTS:
            raise UsageError(f"constraints {options.constraints!r}: allowed {list(CONSTRAINTS)}")
        config = dataclasses.replace(config, constraint=CONSTRAINTS[options.constraints])
    if options.delta is not None:
        if not 0.0 < options.delta < 0.5:
            raise UsageError(f"delta = {options.delta!r}: allowed (0, 0.5)")
        config = dataclasses.replace(config, delta=options.delta)
    return config


def config_for_map(config: MpccConfig, gp: GPMap | None) -> MpccConfig:
    """``config`` with the solver's GP slot built for the map's kernel (the OCP holds one
    kernel's functions; the settings' ``kernel`` stands when no map is given)."""
    if gp is None or gp.kernel == config.kernel:
        return config
    log.info("MPCC solver for the map's kernel %s (settings: %s)", gp.kernel, config.kernel)
    return dataclasses.replace(config, kernel=gp.kernel)


def mpcc_lap(options: FlyOptions, path: Path, model: NominalModel) -> Lap:
    """``--controller mpcc``: build the GP-MPCC (and its compiled code) before the flight."""
    gp = GPMap.load(options.gp) if options.gp is not None else None
    config = config_for_map(mpcc_config(options), gp)
    obstacles = [THESIS_OBSTACLE] if options.obstacle else []
    t0 = time.perf_counter()
    ctrl = MpccController(  # compiled here when not in the cache yet: before the flight
        path,
        model,
        config,
        gp=gp,
        obstacles=obstacles,
        distance=path.length,
        solver=options.mpcc_solver,
        compile=options.compile,
    )
    log.info("MPCC ready in %.1f s (compiled: %s)", time.perf_counter() - t0, ctrl.solver.compiled)
    return MpccLap(ctrl, options)


CONTROLLERS: dict[str, LapFactory] = {"pid": pid_lap, "lqr": lqr_lap, "mpcc": mpcc_lap}
"""``--controller`` name -> the factory of its lap."""
