"""``companion explore``: fly the field and learn its wind map (thesis sections 2-2-3, 2-4-1).

    companion explore --wind W.toml --strategy active|structured|lemniscate [--threshold T]
                      [--max-iterations K] --json OUT [--out DIR]

The flight: take off to ``altitude`` (1 m) with the autopilot's AUTO_TAKEOFF, switch to
OFFBOARD with the position PID, explore, hover, land. Strategies (thesis Table 2-1):

- ``structured``: a lawnmower sweep over the field (lanes along x, ``spacing`` 2 m apart);
- ``lemniscate``: ``laps`` laps of a large Gerono lemniscate (half-width 8 m, y within +-4 m);
- ``active``: ``n_initial`` (10) scrambled-Halton points first; then repeat: train the SVGP
  on every sample so far, publish the map on the ``gp`` channel, plan from the current
  position (:func:`companion.explore.plan_iteration`: the 10 most uncertain grid points, 2 m
  suppression radius, TSP order), fly them; stop when the largest 2 sigma on the grid is below
  ``threshold`` (default :data:`DEFAULT_THRESHOLD` = 1.0 m/s^2, the thesis' value for the
  x-fan field; it used 1.5 m/s^2 for crossing fans) on ``confirm`` (2) consecutive retrains
  whose map may be trusted, or after ``max_iterations`` batches. A retrain is trusted when
  the map before it foresaw the batch just flown (:func:`next_batch_coverage`: at least
  ``min_batch_coverage``, 90 %, of the new samples of each output within its 2-sigma band;
  the first retrain has no batch to check). Both guard against stopping on an early map
  that is overconfident because it was fitted to too few points (seen here: after the
  initial batch alone the crossing-fan SE map claimed 2 sigma < 1.5 with an MSE of 0.3; the
  Matern map with the correlated noise claimed 2 sigma < 1 after two batches with an MSE of
  0.104, and had held only 88 % of the second batch's d_vy). ``min_batch_coverage`` 0 is
  the thesis' rule. An
  *iteration* is one flown batch of points (the initial points are iteration 1); the final
  map is trained on all of them, with the thesis' batch size ``10 x iterations``.

Flying: waypoint to waypoint, each leg a straight :class:`~companion.path.paths.Polyline` with a
:class:`~companion.path.paths.TrackingReference` at ``speed`` (2 m/s) with 1 s cosine ramps,
so the vehicle stops at every point (no corner overshoot) and every leg starts where the last
one's reference ended. Waypoints are clamped into the field shrunk by ``margin`` (1 m): the
vehicle stays inside the field. The largest excursion beyond the field is reported.

Data: the loop's telemetry is teed into an in-memory :class:`LogCollector` that keeps the same
``/state`` and ``/setpoint`` messages the MCAP recorder writes and builds the flight-log table
with the MCAP reader's own code, so that training in flight sees exactly what
``companion train`` later reads from the recording. Samples come from the offboard part only
(from the switch plus :data:`~companion.modes.train.SEGMENT_START_TRIM_S`), as in
:mod:`companion.modes.train`.

Training during the flight: against the bundled emulator in lockstep the simulated time stands
still while the companion trains (the emulator is started with a long lockstep timeout so that
it waits), so training costs no flight time and the run stays deterministic. Against
``--connect`` (the wall clock) training runs in a worker thread while the loop keeps the
vehicle hovering at the last point; that hover time is reported (``training_hover_s``) and not
counted in ``exploration_time_s``, the simulated flight time from the switch to OFFBOARD to the
end of the last batch.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from companion.control.base import HoldReference
from companion.control.pid import PositionPID
from companion.explore.active import (
    ENVIRONMENT,
    Bounds,
    Combine,
    ExploreConfig,
    ExploreError,
    initial_points,
    lawnmower,
    order_points,
    plan_iteration,
)
from companion.flight import mission
from companion.flight.loop import FlightError, FlightLoop
from companion.flight.testbed import THESIS_PATH_ALTITUDE_M
from companion.gp.calibration import coverage
from companion.gp.disturbance import DisturbanceSamples
from companion.gp.model import OUTPUTS, GPMap, Kernel
from companion.model.quadrotor import NominalModel
from companion.modes import train as tr
from companion.modes.session import Session, SessionOptions
from companion.path.paths import Lemniscate, Polyline, TrackingReference
from companion.path.paths import Path as RefPath
from companion.state import VehicleState
from companion.telemetry import schemas
from companion.telemetry.flightlog import FlightLog
from companion.telemetry.mcap_reader import RecordedMessage, Recording
from companion.telemetry.sink import TeeSink

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
T = TypeVar("T")

STRATEGIES: Final = ("active", "structured", "lemniscate")
DEFAULT_THRESHOLD: Final = 1.0
"""Stop active learning when the largest 2 sigma on the grid is below this [m/s^2]."""
DEFAULT_MIN_BATCH_COVERAGE: Final = 0.90
"""A map's variance stops the exploration only when the map before it held this fraction of
the next batch's samples of each output within its 2-sigma band (Gaussian: 0.9545; a batch of
about 130 samples correlated at 0.65-0.75 between neighbours is worth about 25 independent
ones, whose coverage spreads by about 4 %). Early maps, fitted to few points, are
overconfident: the first Matern maps with the correlated noise claimed a largest 2 sigma
below 1 m/s^2 after 2 iterations with an MSE of 0.104 on the crossing fans."""
LOCKSTEP_TIMEOUT_S: Final = 300.0
"""Wall seconds the bundled emulator waits for an answer (covers training between steps)."""
RAMP_S: Final = 1.0
"""Speed ramp at both ends of each leg [s]."""
MIN_LEG_M: Final = 0.05
"""Legs shorter than this are skipped [m]."""


@dataclass(frozen=True, slots=True)
class ExploreOptions:
    """What to explore, how, and where to put the results (defaults: module docstring).

    ``kernel`` "rbf" (SE) or "matern15"; ``uncertainty`` how the maps' variance is made
    honest (:data:`companion.modes.train.UNCERTAINTIES`); ``combine`` how the two outputs'
    2 sigma make the uncertainty that is maximised and compared with ``threshold`` ("max":
    each output's 2 sigma below the threshold; "sum": their sum); ``truth_wind`` the true
    field for the metrics (default: the bundled emulator's wind; None against ``--connect``
    unless given).
    ``command_delay_s`` None: the vehicle's identified attitude delay.
    """

    session: SessionOptions
    strategy: str = "active"
    threshold: float = DEFAULT_THRESHOLD
    max_iterations: int = 8
    confirm: int = 2
    min_batch_coverage: float = DEFAULT_MIN_BATCH_COVERAGE
    n_initial: int = 10
    n_points: int = 10
    radius: float = 2.0
    speed: float = 2.0
    altitude: float = THESIS_PATH_ALTITUDE_M
    bounds: Bounds = ENVIRONMENT
    margin: float = 1.0
    resolution: float = 0.5
    kernel: Kernel = tr.DEFAULT_KERNEL
    uncertainty: tr.Uncertainty = tr.DEFAULT_UNCERTAINTY
    combine: Combine = "max"
    spacing: float = 2.0
    lemniscate_half_width: float = 8.0
    laps: float = 1.0
    out: Path | None = None
    truth_wind: Path | None = None
    command_delay_s: float | None = None
    figures: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ExploreError(
                f"strategy = {self.strategy!r}: allowed values are {list(STRATEGIES)}"
            )
        tr.check_uncertainty(self.uncertainty, ExploreError)
        if not 0.0 <= self.min_batch_coverage <= 1.0:
            raise ExploreError(
                f"min_batch_coverage = {self.min_batch_coverage!r}: allowed range is [0, 1]"
            )
        if self.max_iterations < 1 or self.n_initial < 1 or self.confirm < 1:
            raise ExploreError(
                f"max_iterations = {self.max_iterations!r}, n_initial = {self.n_initial!r}, "
                f"confirm = {self.confirm!r}: must be >= 1"
            )
        for name in ("speed", "altitude", "spacing", "lemniscate_half_width", "laps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ExploreError(f"{name} = {v!r}: must be > 0")
        if not self.margin >= 0.0:
            raise ExploreError(f"margin = {self.margin!r}: must be >= 0 m")
        b, m = self.bounds, self.margin
        if not (b[0] + m < b[1] - m and b[2] + m < b[3] - m):
            raise ExploreError(f"margin = {m!r} m leaves no flyable area inside {b!r}")
        # the remaining values are checked by ExploreConfig
        self.explore_config()

    def explore_config(self) -> ExploreConfig:
        """The active-learning settings (the candidate grid is the whole field)."""
        return ExploreConfig(
            bounds=self.bounds,
            resolution=self.resolution,
            n_points=self.n_points,
            radius=self.radius,
            threshold=self.threshold,
            combine=self.combine,
        )

    @property
    def flyable(self) -> Bounds:
        """The field shrunk by ``margin`` [m]: where waypoints may lie."""
        b, m = self.bounds, self.margin
        return (b[0] + m, b[1] - m, b[2] + m, b[3] - m)


# -- the in-memory log ----------------------------------------------------------------------------


class LogCollector:
    """A telemetry sink that keeps what the MCAP recorder gets for the flight-log table.

    ``/state`` and ``/setpoint`` messages are built with the recorder's own message builders
    and read back with the MCAP reader's table code (:meth:`flight_log`), so the table equals
    ``read_flight_log`` of the recording. Other channels are ignored.
    """

    def __init__(self) -> None:
        self._messages: list[RecordedMessage] = []
        self._xy_t: list[float] = []
        self._xy: list[tuple[float, float]] = []

    def state(self, s: VehicleState) -> None:
        msg = schemas.state_message(s)
        self._messages.append(
            RecordedMessage("/state", schemas.STATE.name, schemas.t_to_ns(s.t), msg)
        )
        self._xy_t.append(float(s.t))
        self._xy.append((float(s.p_enu[0]), float(s.p_enu[1])))

    def setpoint(self, t: float, u: ArrayLike, thrust_cmd: float) -> None:
        msg = schemas.setpoint_message(t, u, thrust_cmd)
        self._messages.append(
            RecordedMessage("/setpoint", schemas.SETPOINT.name, schemas.t_to_ns(t), msg)
        )

    def plan(self, t: float, positions: ArrayLike, covariances: ArrayLike | None = None) -> None:
        """Not needed for the table."""

    def gp(self, t: float, points: ArrayLike, mean: ArrayLike, variance: ArrayLike) -> None:
        """Not needed for the table."""

    def event(self, t: float, text: str, *, level: str = "info", kind: str = "") -> None:
        """Not needed for the table."""

    def close(self) -> None:
        """Nothing to release."""

    def snapshot(self) -> Recording:
        """The messages so far as a :class:`Recording` (safe to read from another thread)."""
        return Recording(source="<in-flight log>", messages=tuple(self._messages))

    def flight_log(self) -> FlightLog:
        """The flight-log table of everything so far (as ``read_flight_log`` would give)."""
        return self.snapshot().flight_log()

    def positions(self, t_start: float, t_end: float) -> FloatArray:
        """Horizontal positions (N, 2) [m] of the 50 Hz states with ``t_start <= t <= t_end``."""
        t = np.asarray(self._xy_t)
        xy = np.asarray(self._xy, dtype=np.float64).reshape(-1, 2)
        keep = (t >= t_start - 1e-9) & (t <= t_end + 1e-9)
        out: FloatArray = xy[keep]
        return out


# -- flying ---------------------------------------------------------------------------------------


class _Flyer:
    """Flies legs with the PID, waypoint to waypoint, inside the flyable box."""

    def __init__(
        self, loop: FlightLoop, pid: PositionPID, opts: ExploreOptions, yaw: float
    ) -> None:
        self.loop = loop
        self.pid = pid
        self.opts = opts
        self.yaw = yaw
        self.lockstep = opts.session.connect is None
        state = loop.require_state()
        self.at = np.array(state.p_enu[:2], dtype=np.float64)  # where the reference is
        self.hover_s = 0.0
        self.path_length_m = 0.0

    @property
    def t(self) -> float:
        return self.loop.require_state().t

    def clamp(self, points: FloatArray) -> FloatArray:
        x0, x1, y0, y1 = self.opts.flyable
        out: FloatArray = np.column_stack(
            [np.clip(points[:, 0], x0, x1), np.clip(points[:, 1], y0, y1)]
        )
        return out

    def _follow(self, path: RefPath, distance: float | None = None, ramp_s: float = RAMP_S) -> None:
        ref = TrackingReference(
            path,
            self.opts.speed,
            t_start=self.t + 1.0 / mission.STEPS_PER_S,
            ramp_time=ramp_s,
            distance=distance,
            yaw=self.yaw,
        )
        self.pid.set_reference(ref)
        mission.fly_for(self.loop, self.pid, ref.duration + 1.0 / mission.STEPS_PER_S)
        self.path_length_m += ref.distance

    def hold(self, duration_s: float = 0.0) -> None:
        """Hold the reference's end point (for ``duration_s`` [s] if > 0)."""
        x, y = (float(v) for v in self.at)
        self.pid.set_reference(HoldReference((x, y, self.opts.altitude), yaw=self.yaw))
        if duration_s > 0:
            mission.fly_for(self.loop, self.pid, duration_s)

    def waypoints(self, points: FloatArray) -> FloatArray:
        """Fly to each point (clamped) in turn, stopping at each; returns the points flown."""
        pts = self.clamp(np.asarray(points, dtype=np.float64).reshape(-1, 2))
        for p in pts:
            if float(np.linalg.norm(p - self.at)) < MIN_LEG_M:
                continue
            self._follow(Polyline([self.at, p], z=self.opts.altitude))
            self.at = p.copy()
        self.hold()
        return pts

    def lemniscate(self) -> None:
        """Transit to the lemniscate's start, then ``laps`` laps of it."""
        opts = self.opts
        x0, x1, y0, y1 = opts.flyable
        centre = ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
        a = min(opts.lemniscate_half_width, (x1 - x0) / 2.0, (y1 - y0))  # y spans +-a/2
        path = Lemniscate(half_width=a, kind="gerono", centre=centre, z=opts.altitude)
        self.waypoints(path.position(0.0)[:2].reshape(1, 2))
        self._follow(path, distance=opts.laps * path.length, ramp_s=2.0)
        self.at = np.array(path.position(opts.laps * path.length)[:2], dtype=np.float64)
        self.hold()

    def while_hovering(self, fn: Callable[[], T]) -> T:
        """Run ``fn``: at once in lockstep (time stands still), else in a thread while the
        loop holds the vehicle at the last point."""
        if self.lockstep:
            return fn()
        self.hold()
        t0 = self.t
        with ThreadPoolExecutor(max_workers=1) as pool:
            future = pool.submit(fn)
            while not future.done():
                state = self.loop.step(self.pid)
                if state.mode != "OFFBOARD":
                    raise FlightError(f"vehicle left OFFBOARD while training (now {state.mode})")
            result = future.result()
        self.hover_s += self.t - t0
        return result


# -- the run --------------------------------------------------------------------------------------


@dataclass
class ExploreRun:
    """Everything one exploration produced (the JSON summary plus arrays for tables, plots)."""

    summary: dict[str, Any]
    gp: GPMap
    samples: DisturbanceSamples
    grid: tr.EvalGrid
    mean: FloatArray
    var: FloatArray
    truth: FloatArray | None
    flown: list[FloatArray] = field(default_factory=list)
    waypoints: list[FloatArray] = field(default_factory=list)


def _session_options(opts: ExploreOptions) -> SessionOptions:
    s = opts.session
    if s.connect is None and "--lockstep-timeout" not in s.emulator_args:
        s = dataclasses.replace(
            s, emulator_args=(*s.emulator_args, "--lockstep-timeout", f"{LOCKSTEP_TIMEOUT_S:g}")
        )
    return s


def next_batch_coverage(
    last: tr.FittedMap, n_last: int, samples: DisturbanceSamples
) -> FloatArray | None:
    """How well the last map foresaw the batch flown since: the fraction (2,) per output of
    the new samples (``samples`` after the first ``n_last``, the ones it was trained on) that
    lie within its 2-sigma band of a new measurement (latent variance plus the samples'
    noise). Held out by construction, and at the places the map was least sure of. None
    without a calibrated noise or new samples."""
    if last.calibration is None or len(samples.xy) <= n_last:
        return None
    mean, var = last.gp.predict(samples.xy[n_last:])
    return coverage(samples.d[n_last:] - mean, var + last.calibration.noise)


def trusts_its_variance(entry: dict[str, Any], min_batch_coverage: float) -> bool:
    """Whether a retrain's map may stop the exploration on its own variance: the map before it
    foresaw the batch just flown within its 2-sigma band on at least ``min_batch_coverage``
    of the samples of each output (``entry["next_batch_coverage_2sigma"]``). With 0 every
    retrain counts (the thesis' rule); the first one, with no batch to check, counts only
    then."""
    if min_batch_coverage <= 0.0:
        return True
    batch = entry.get("next_batch_coverage_2sigma")
    return batch is not None and min(batch.values()) >= min_batch_coverage


def _truth_file(opts: ExploreOptions) -> Path | None:
    if opts.truth_wind is not None:
        return opts.truth_wind
    s = opts.session
    return tr.emulator_wind_file(s.emulator, s.wind) if s.connect is None else None


def explore(opts: ExploreOptions) -> ExploreRun:
    """Fly the exploration (module docstring) and train the final map."""
    wall0 = time.monotonic()
    tr.load_training_backend()  # not during the flight: on the wall clock it costs hover time
    sess_opts = _session_options(opts)
    vehicle = sess_opts.vehicle
    grid = tr.eval_grid(opts.bounds, opts.resolution)
    truth_file = _truth_file(opts)
    truth = tr.truth_on_grid(truth_file, grid) if truth_file is not None else None
    cfg = opts.explore_config()
    seed = sess_opts.seed
    collector = LogCollector()
    history: list[dict[str, Any]] = []
    batches: list[tuple[float, float]] = []
    waypoints: list[FloatArray] = []
    train_total = 0.0
    fitted: tr.FittedMap | None = None
    samples: DisturbanceSamples | None = None
    previous: tuple[tr.FittedMap, int] | None = None  # the last map and its sample count

    with Session(sess_opts) as session:
        loop = session.loop
        loop.sink = TeeSink(loop.sink, collector)
        mission.wait_ready(loop)
        hover = mission.take_off(loop, opts.altitude)
        yaw = float(hover.euler[2])
        hold = HoldReference(mission.takeoff_hold_point(hover, opts.altitude), yaw=yaw)
        pid = PositionPID(NominalModel.from_vehicle(vehicle), hold)
        state = mission.start_offboard(loop, pid)
        t_data = state.t + tr.SEGMENT_START_TRIM_S
        t_explore = state.t
        flyer = _Flyer(loop, pid, opts, yaw)
        bar = tqdm(
            total=opts.max_iterations if opts.strategy == "active" else 1,
            desc=f"explore {opts.strategy}",
            unit="it",
            disable=not opts.progress,
            leave=False,
        )

        def record_plan(points: FloatArray, k: int) -> None:
            if session.recorder is not None and len(points):
                xyz = np.column_stack([points, np.full(len(points), opts.altitude)])
                session.recorder.path(xyz, entity_id=f"explore/{k}")

        def fly_batch(points: FloatArray) -> None:
            t_a = flyer.t
            k = len(batches) + 1
            flown = flyer.waypoints(points)
            waypoints.append(flown)
            record_plan(flown, k)
            batches.append((t_a, flyer.t))
            loop.event(f"explore: batch {k} flown ({len(flown)} points)")

        def retrain(iterations: int | None) -> tuple[tr.FittedMap, DisturbanceSamples]:
            nonlocal previous
            t_now = flyer.t
            recording = collector.snapshot()

            def work() -> tuple[tr.FittedMap, DisturbanceSamples]:
                flog = recording.flight_log().between(t_data, t_now)
                seg = tr.LogSegment("<in-flight log>", flog, t_data, t_now)
                s = tr.segment_samples([seg], vehicle, opts.command_delay_s)
                fitted = tr.fit_map(
                    s, opts.kernel, seed=seed, iterations=iterations, uncertainty=opts.uncertainty
                )
                return fitted, s

            f, s = flyer.while_hovering(work)
            batch_cov = None if previous is None else next_batch_coverage(*previous, s)
            previous = (f, len(s))
            mean, var = f.gp.predict(grid.points)
            loop.sink.gp(flyer.t, grid.points, mean, var)
            m = tr.map_metrics(mean, var, truth)
            loop.event(
                f"explore: map of {len(s)} samples, 2 sigma max {m['max_unc_2sigma']:.3f} "
                f"mean {m['mean_unc_2sigma']:.3f} m/s^2"
            )
            entry = {
                "iteration": len(batches),
                "t_s": t_now - t_explore,
                "samples": len(s),
                "train_time_s": f.report.train_time_s,
                "max_unc_2sigma": m["max_unc_2sigma"],
                "mean_unc_2sigma": m["mean_unc_2sigma"],
            }
            cal = f.calibration_summary()
            if cal["calibrated"]:
                entry["heldout_coverage_2sigma_raw"] = cal["heldout_coverage_2sigma_raw"]
            if batch_cov is not None:
                entry["next_batch_coverage_2sigma"] = dict(
                    zip(OUTPUTS, batch_cov.tolist(), strict=True)
                )
            if "mse" in m:
                entry["mse"] = m["mse"]
                entry["coverage_2sigma"] = m["coverage_2sigma"]
            history.append(entry)
            return f, s

        converged: bool | None = None
        if opts.strategy == "structured":
            fly_batch(lawnmower(opts.bounds, opts.spacing, opts.margin))
        elif opts.strategy == "lemniscate":
            t_a = flyer.t
            flyer.lemniscate()
            batches.append((t_a, flyer.t))
        else:
            start = flyer.at
            pts = initial_points(opts.n_initial, opts.bounds, opts.margin, seed=seed)
            order, _ = order_points(start, pts)
            fly_batch(pts[order])
            converged = False
            below = 0  # consecutive retrains with the map below the threshold
            while True:
                fitted, samples = retrain(len(batches))
                train_total += fitted.report.train_time_s
                bar.update(1)
                bar.set_postfix(max2s=f"{history[-1]['max_unc_2sigma']:.2f}")
                plan = plan_iteration(fitted.gp, flyer.at, cfg)
                history[-1]["plan_max_unc"] = plan.max_two_sigma  # combined as ``combine``
                trusted = trusts_its_variance(history[-1], opts.min_batch_coverage)
                below = below + 1 if plan.done and trusted else 0
                if below >= opts.confirm:
                    converged = True
                    break
                if plan.done:  # below the threshold, not yet confirmed: fly the batch anyway
                    plan = plan_iteration(fitted.gp, flyer.at, replace(cfg, threshold=1e-9))
                if len(batches) >= opts.max_iterations:
                    break
                fly_batch(plan.waypoints)
        t_end = flyer.t
        if fitted is None or samples is None:  # the baselines: one map at the end
            fitted, samples = retrain(None)
            train_total += fitted.report.train_time_s
            bar.update(1)
        bar.close()
        flyer.hold(1.0)
        mission.land(loop)
        flight_s = loop.stats.sim_s
        positions = [collector.positions(a, b) for a, b in batches]
        all_xy = collector.positions(t_explore, t_end)
    gp = fitted.gp
    mean, var = gp.predict(grid.points)
    metrics = tr.map_metrics(mean, var, truth)
    metrics["coverage_2sigma_if_calibrated"] = tr.coverage_if_calibrated_summary(
        gp, grid.points, metrics.get("coverage_2sigma"), seed=seed
    )
    x0, x1, y0, y1 = opts.bounds
    outside = np.maximum.reduce(
        [x0 - all_xy[:, 0], all_xy[:, 0] - x1, y0 - all_xy[:, 1], all_xy[:, 1] - y1]
    )
    summary: dict[str, Any] = {
        "mode": "explore",
        "strategy": opts.strategy,
        "seed": seed,
        "lockstep": sess_opts.connect is None,
        "wind": str(sess_opts.wind) if sess_opts.wind else None,
        "truth_wind": str(truth_file) if truth_file else None,
        "kernel": opts.kernel,
        "combine": opts.combine if opts.strategy == "active" else None,
        "threshold": opts.threshold if opts.strategy == "active" else None,
        "max_iterations": opts.max_iterations if opts.strategy == "active" else None,
        "iterations": len(batches) if opts.strategy == "active" else None,
        "converged": converged,
        "exploration_time_s": t_end - t_explore - flyer.hover_s,
        "training_hover_s": flyer.hover_s,
        "flight_time_s": flight_s,
        "path_length_m": flyer.path_length_m,
        "samples": len(samples),
        "train_time_s": fitted.report.train_time_s,
        "train_cpu_s": fitted.report.train_cpu_s,
        "train_time_total_s": train_total,
        "train_steps": fitted.report.steps,
        "batch_size": fitted.report.batch_size,
        "calibration": fitted.calibration_summary(),
        "predict_time_s": tr.prediction_time_s(gp, grid.points),
        **metrics,
        **tr.hyperparameters(gp),
        "max_outside_field_m": float(max(0.0, float(outside.max()))) if len(outside) else 0.0,
        "history": history,
        "waypoints": [w.tolist() for w in waypoints],
        "record": str(sess_opts.record) if sess_opts.record else None,
    }
    run = ExploreRun(summary, gp, samples, grid, mean, var, truth, positions, waypoints)
    if opts.out is not None:
        summary.update(save_outputs(run, opts.out, figures=opts.figures))
    summary["wall_time_s"] = time.monotonic() - wall0
    return run


def save_outputs(run: ExploreRun, out: Path, *, figures: bool = True) -> dict[str, Any]:
    """Write ``gp.npz``, ``samples.npz`` (and the pictures) into ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    model = run.gp.save(out / "gp.npz")
    s = run.samples
    samples_file = out / "samples.npz"
    with samples_file.open("wb") as fh:
        arrays: dict[str, FloatArray] = {"t": s.t, "xy": s.xy, "d": s.d}
        if s.wind is not None:
            arrays["wind"] = s.wind
        np.savez(fh, **arrays)  # type: ignore[arg-type]
    result: dict[str, Any] = {"model": str(model), "samples_file": str(samples_file)}
    if figures:
        from companion.modes import wind_figures

        strategy = run.summary["strategy"]
        files = wind_figures.write_map_figures(
            out,
            run.grid,
            run.mean,
            run.var,
            truth=run.truth,
            flown=run.flown,
            samples=s.xy,
            waypoints=run.waypoints,
            title=f"{strategy}, {len(s)} samples",
        )
        result["figures"] = [str(f) for f in files]
    return result


def run_explore(opts: ExploreOptions) -> dict[str, Any]:
    """Fly the exploration; returns the machine-readable results."""
    return explore(opts).summary


def load_samples(path: Path) -> DisturbanceSamples:
    """Read ``samples.npz`` written by :func:`save_outputs`."""
    with np.load(path, allow_pickle=False) as data:
        wind = np.array(data["wind"]) if "wind" in data.files else None
        return DisturbanceSamples(
            np.array(data["t"]), np.array(data["xy"]), np.array(data["d"]), wind
        )


__all__: Sequence[str] = (
    "DEFAULT_THRESHOLD",
    "STRATEGIES",
    "ExploreOptions",
    "ExploreRun",
    "LogCollector",
    "explore",
    "load_samples",
    "run_explore",
    "save_outputs",
)
