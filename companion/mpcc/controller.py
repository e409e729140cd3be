"""``MpccController``: the GP-MPCC behind the flight loop's :class:`Controller` protocol.

One :meth:`~MpccController.command` call (20 Hz, ``state.t`` the clock; the controller never
reads a clock for control, only ``time.perf_counter`` to measure itself):

1. **Bookkeeping** of the prediction error: the measured position is compared with what
   earlier plans predicted for this time (:class:`PredictionTracker`). Those errors, in
   standard deviations of the covariance each plan carried and towards the nearest obstacle,
   feed the quantile calibration (``calibrate_quantile``,
   :class:`~companion.mpcc.tightening.QuantileCalibration`).
   With the offset-free correction on (``disturbance_tau_s`` > 0), the velocity the last step
   predicted is compared with the measured one and the disturbance estimate updated
   (:mod:`companion.mpcc.disturbance`); it is added to the GP mean from here on.
2. **Delay compensation** (``compensate_delay``): the attitude loop acts on a command
   ``delay`` (0.08 s) after it is sent, so the state the new command meets is ``x(t + delay)``.
   It is predicted from the measured state with the nominal model, the GP mean and the
   commands already sent (each acting from its send time + delay), and the OCP starts there;
   plan point k is then at ``t + delay + k dt``.
3. **Progress**: ``s_0`` is the path point nearest to that predicted position, searched in a
   window around where the last plan expected it (so the lemniscate's crossing cannot make it
   jump to the other branch); on a closed path it is kept in ``[0, L)`` (the whole warm start is
   shifted by ``-L`` after each lap) while the count of laps and the total progress go on.
4. **Warm start**: the last plan shifted by the steps elapsed (and its multipliers).
5. **Uncertainty**: covariances along that warm start (:mod:`companion.mpcc.uncertainty`,
   eq. 3-11) plus the model error measured in flight, scaled by the calibration's
   ``kappa^2`` (:mod:`companion.mpcc.tightening`), and from them the obstacle constraints'
   parameters (:mod:`companion.mpcc.constraints`).
6. **Solve** (:class:`~companion.mpcc.solver.SqpSolver`) within the step's wall-time
   deadline (``deadline_s`` minus what steps 1-5 took). With ``attitude_rate_max_deg`` set,
   each stage's roll and pitch commands are bounded to what the vehicle's attitude rate
   limit lets the lag follow (:mod:`companion.mpcc.rate_limit`).
7. **Output**: the plan's first input. On a failed solve, or a solve that overran the
   deadline, the **previous plan shifted** gives the input (``fallbacks``), while it is less
   than N steps old; without one, a **brake** law (level the attitude against the velocity,
   hold altitude: ``brakes``). Every output is finite and inside the command limits.

Telemetry: :attr:`MpccController.plan` (predicted states, positions N+1 x 3, position
covariances N+1 x 2 x 2, their times) and :attr:`MpccController.stats` (per-step solve ms,
iterations, failures, fallbacks, deadline misses). ``prediction_rmse_m`` for the fly report:
:meth:`PredictionTracker.rmse` (``horizon_step=1``: the next sample, 0.05 s ahead;
``horizon_step=N``: 1 s ahead; ``None``: all horizon steps pooled), distances in 3-D [m].
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final, NamedTuple

import numpy as np
from numpy.typing import NDArray

from companion.control.base import CommandLimits
from companion.gp.model import GPMap
from companion.model.quadrotor import (
    IP_K_PITCH,
    IP_K_ROLL,
    IP_TAU_PITCH,
    IP_TAU_ROLL,
    IPHI,
    IPSI,
    ITHETA,
    IU_THRUST,
    IZ,
    NominalModel,
    hover_input,
)
from companion.mpcc.config import MpccConfig
from companion.mpcc.constraints import Obstacle, obstacle_params
from companion.mpcc.disturbance import DisturbanceEstimator
from companion.mpcc.ocp import (
    IS,
    NUA,
    NXA,
    NZ,
    STAGE_OBSTACLES,
    STAGE_RATE,
    MpccOcp,
    OcpStructure,
    gp_params,
    with_constant_mean,
)
from companion.mpcc.rate_limit import command_bounds
from companion.mpcc.solver import SolveResult, SqpOptions, SqpSolver, shift_multipliers, shift_plan
from companion.mpcc.tightening import (
    ModelError,
    ModelErrorPrior,
    QuantileCalibration,
    normal_scores,
    sampling_margin,
)
from companion.mpcc.uncertainty import CovariancePropagator, position_covariance
from companion.path.paths import Path
from companion.state import VehicleState

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

_PROJECTION_WINDOW: Final = (-1.0, 2.0)
"""Search window [m] for ``s_0`` around the progress the last plan expected."""
BRAKE_GAIN: Final = 1.0
"""Velocity feedback of the brake law [1/s]."""
BRAKE_TILT: Final = math.radians(20.0)


def structure_of(config: MpccConfig) -> OcpStructure:
    """The build structure of a configuration."""
    return OcpStructure(
        horizon=config.horizon,
        dt=config.dt,
        max_obstacles=config.max_obstacles,
        n_inducing=config.n_inducing,
        kernel=config.kernel,
    )


def sqp_options(config: MpccConfig) -> SqpOptions:
    """The solver options of a configuration."""
    return SqpOptions(max_iter=config.max_iter, tol=config.tol, budget_s=config.deadline_s)


def brake_command(state: VehicleState, model: NominalModel, limits: CommandLimits) -> FloatArray:
    """Hover/brake input (4,): decelerate the velocity, keep the heading, stop climbing.

    Desired acceleration ``-BRAKE_GAIN v`` (tilt at most 20 deg), thrust ``(g + a_z) /
    (cos phi cos theta)``, attitude commands from the acceleration in the heading frame.
    """
    g = model.g
    v = np.nan_to_num(np.asarray(state.v_enu, dtype=np.float64))
    eul = np.nan_to_num(np.asarray(state.euler, dtype=np.float64))
    a = -BRAKE_GAIN * v
    psi = float(eul[2])
    c, s = math.cos(psi), math.sin(psi)
    ahx = c * a[0] + s * a[1]
    ahy = -s * a[0] + c * a[1]
    tmax = math.tan(BRAKE_TILT)
    theta = math.atan(max(-tmax, min(tmax, ahx / g)))
    phi = -math.atan(max(-tmax, min(tmax, ahy * math.cos(theta) / g)))
    tilt = max(math.cos(float(eul[0])) * math.cos(float(eul[1])), 0.5)
    k_r, k_p = float(model.p[0]), float(model.p[1])
    u = np.array([phi / k_r, theta / k_p, 0.0, (g + a[2]) / tilt])
    return limits.clip(u)


@dataclass
class MpccStats:
    """Solve statistics of one flight (times in ms; ``solve_ms``, ``step_ms`` wall time,
    ``solve_cpu_ms`` CPU time of the solving thread)."""

    steps: int = 0
    solves: int = 0
    failures: int = 0
    deadline_misses: int = 0
    fallbacks: int = 0
    brakes: int = 0
    solve_ms: list[float] = field(default_factory=list)
    solve_cpu_ms: list[float] = field(default_factory=list)
    step_ms: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    statuses: dict[str, int] = field(default_factory=dict)
    max_slack: float = 0.0

    def percentile_ms(self, q: float, which: str = "solve") -> float:
        """Percentile ``q`` (0-100) of the ``"solve"``, ``"cpu"`` (solve CPU) or whole
        ``"step"`` times [ms]."""
        data = {"solve": self.solve_ms, "cpu": self.solve_cpu_ms, "step": self.step_ms}[which]
        return float(np.percentile(data, q)) if data else float("nan")


@dataclass(frozen=True, slots=True)
class Plan:
    """The last accepted plan: made at ``t`` [s] from the state predicted at ``t + delay``.

    ``times`` (N+1,) [s] of the plan points, ``states`` (N+1, 10) (nominal state and ``s``),
    ``inputs`` (N, 6), ``positions`` (N+1, 3) [m, ENU], ``covariances`` (N+1, 2, 2) [m^2] of
    the horizontal position (the ones the constraints used, along the warm start).
    """

    t: float
    times: FloatArray
    states: FloatArray
    inputs: FloatArray
    covariances: FloatArray
    result: SolveResult

    @property
    def positions(self) -> FloatArray:
        """Predicted positions (N+1, 3) [m, ENU]."""
        return self.states[:, 0:3]


def _hermite(
    t0: FloatArray,
    t1: FloatArray,
    p0: FloatArray,
    v0: FloatArray,
    p1: FloatArray,
    v1: FloatArray,
    t: FloatArray,
) -> FloatArray:
    """Cubic Hermite interpolation at times ``t`` (M,) on segments ``[t0, t1]`` (M,) with end
    positions ``p0``, ``p1`` and velocities ``v0``, ``v1`` (M, 3); ``p0`` where ``t1 <= t0``."""
    h = t1 - t0
    s = np.divide(t - t0, h, out=np.zeros_like(h), where=h > 0)
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    out: FloatArray = (
        h00[:, None] * p0 + (h10 * h)[:, None] * v0 + h01[:, None] * p1 + (h11 * h)[:, None] * v1
    )
    return np.where((h > 0)[:, None], out, p0)


class ScoredPredictions(NamedTuple):
    """Predictions scored at one state: ``predicted`` (M, 2) and ``error`` (M, 2) (flown
    minus predicted) horizontal positions [m], ``covariance`` (M, 2, 2) [m^2] they came
    with."""

    predicted: FloatArray
    error: FloatArray
    covariance: FloatArray


class PredictionTracker:
    """Compares predicted with flown positions when the predicted time arrives.

    Each accepted plan made at time ``t`` predicts the position at ``t + j dt`` for
    ``j = 1..N`` (cubic Hermite interpolation of the predicted positions and velocities,
    including the delay-compensation segment). When a state with time ``t + j dt``
    (within ``dt/4``) arrives, ``|p_measured - p_predicted|`` [m, 3-D] is added to horizon
    step ``j``'s tally (and the outer product of its horizontal part to ``outer_xy``, the
    model error the obstacle constraints are tightened by, :mod:`companion.mpcc.tightening`).
    The thesis' "goodness of fit" (Table 3-2) is read as this RMSE; ``rmse(1)`` is the
    one-step figure, ``rmse(N)`` the full-horizon (1 s) one. The last ``N + 2`` plans are
    kept (a ring of arrays: scoring is vectorised over them).
    """

    def __init__(self, horizon: int, dt: float) -> None:
        self.horizon = horizon
        self.dt = dt
        self._capacity = horizon + 2
        self._t0 = np.full(self._capacity, np.nan)
        self._pred = np.zeros((self._capacity, horizon, 3))
        self._next = 0
        self._leads = np.arange(1, horizon + 1) * dt
        self._cov = np.full((self._capacity, horizon, 2, 2), np.nan)
        self.sum_sq = np.zeros(horizon)
        self.outer_xy = np.zeros((horizon, 2, 2))
        self.count = np.zeros(horizon, dtype=np.int64)

    def reset(self) -> None:
        """Forget pending predictions and the tallies."""
        self._t0[:] = np.nan
        self._next = 0
        self.sum_sq[:] = 0.0
        self.outer_xy[:] = 0.0
        self.count[:] = 0

    def add(
        self,
        t: float,
        times: FloatArray,
        positions: FloatArray,
        velocities: FloatArray,
        covariances: FloatArray | None = None,
        cov_times: FloatArray | None = None,
    ) -> None:
        """Register a predicted trajectory (``times`` ascending, from ``t``), optionally with
        the horizontal position covariances (K, 2, 2) [m^2] it came with at ``cov_times``
        (K,) [s] (interpolated; lead times before ``cov_times[1]`` carry none: the plan's
        first point is fixed)."""
        tj = t + self._leads
        i = np.clip(np.searchsorted(times, tj) - 1, 0, len(times) - 2)
        slot = self._next % self._capacity
        self._pred[slot] = _hermite(
            times[i],
            times[i + 1],
            positions[i],
            velocities[i],
            positions[i + 1],
            velocities[i + 1],
            tj,
        )
        self._cov[slot] = np.nan
        if covariances is not None and cov_times is not None and len(cov_times) > 1:
            inside = (tj >= cov_times[1] - 1e-9) & (tj <= cov_times[-1] + 1e-9)
            flat = np.asarray(covariances, dtype=np.float64).reshape(len(cov_times), 4)
            for c in range(4):
                self._cov[slot, inside, c // 2, c % 2] = np.interp(
                    tj[inside], cov_times, flat[:, c]
                )
        self._t0[slot] = t
        self._next += 1

    def observe(self, t: float, p: FloatArray) -> ScoredPredictions:
        """Score the pending predictions for time ``t`` against the measured ``p`` (3,);
        returns the scored ones that came with a covariance."""
        t0 = self._t0
        with np.errstate(invalid="ignore"):  # empty slots are NaN and never match
            j = np.rint((t - t0) / self.dt)
            hit = (j >= 1) & (j <= self.horizon) & (np.abs(t - (t0 + j * self.dt)) < self.dt / 4)
        k = np.flatnonzero(hit)
        jj = j[k].astype(np.int64) - 1
        e = p[None, :] - self._pred[k, jj]
        np.add.at(self.sum_sq, jj, np.einsum("ij,ij->i", e, e))
        np.add.at(self.outer_xy, jj, e[:, :2, None] * e[:, None, :2])
        np.add.at(self.count, jj, 1)
        cov = self._cov[k, jj]
        has = np.all(np.isfinite(cov), axis=(1, 2))
        return ScoredPredictions(self._pred[k, jj, :2][has], e[has, :2], cov[has])

    def rmse(self, horizon_step: int | None = None) -> float:
        """RMSE [m] at one horizon step (1..N) or pooled over all (``None``)."""
        if horizon_step is None:
            n = int(self.count.sum())
            return math.sqrt(float(self.sum_sq.sum()) / n) if n else float("nan")
        if not 1 <= horizon_step <= self.horizon:
            raise ValueError(f"horizon_step = {horizon_step!r}: allowed 1..{self.horizon}")
        c = int(self.count[horizon_step - 1])
        return math.sqrt(float(self.sum_sq[horizon_step - 1]) / c) if c else float("nan")


class MpccController:
    """GP-MPCC following ``path`` (module docstring). Implements the ``Controller`` protocol.

    ``model``: the nominal model (its ``delay`` is the attitude transport delay). ``gp``: the
    disturbance map (``None``: zero disturbance, same solver). ``obstacles``: static circles.
    ``distance`` [m]: stop after this much progress from the start (default: the length of an
    open path, endless laps on a closed one). ``solver``: an :class:`SqpSolver` built for this
    path and ``config`` (default: built here, compiled code from the cache if present, never
    compiled here unless ``compile=True``).
    """

    def __init__(
        self,
        path: Path,
        model: NominalModel,
        config: MpccConfig | None = None,
        *,
        gp: GPMap | None = None,
        obstacles: Sequence[Obstacle] = (),
        distance: float | None = None,
        limits: CommandLimits | None = None,
        solver: SqpSolver | None = None,
        compile: bool = False,
    ) -> None:
        self.path = path
        self.model = model
        self.config = cfg = config or MpccConfig()
        b = cfg.bounds
        self.limits = limits or CommandLimits(
            tilt_max=min(b.angle_cmd_max, math.radians(40.0)),
            angle_cmd_max=b.angle_cmd_max,
            yaw_rate_max=b.yaw_rate_max,
            thrust_min=b.thrust_min,
            thrust_max=b.thrust_max,
        )
        if solver is None:
            ocp = MpccOcp(path, structure_of(cfg))
            solver = SqpSolver(ocp, sqp_options(cfg), compile=compile)
        self.solver = solver
        self.ocp = solver.ocp
        self.N, self.dt = self.ocp.N, self.ocp.dt
        self.delay = model.delay if cfg.compensate_delay else 0.0
        self.obstacles = list(obstacles)
        self.distance = distance
        self.disturbance = (
            DisturbanceEstimator(cfg.disturbance_tau_s, cfg.disturbance_max)
            if cfg.disturbance_tau_s > 0
            else None
        )
        self._last_state: tuple[float, FloatArray] | None = None
        self._cov = CovariancePropagator(
            model.p, self.dt, self.N, gp, include_noise=cfg.gp_variance_noise
        )
        self.gp: GPMap | None = None
        self.set_gp(gp)
        self.stats = MpccStats()
        # lead times up to the last plan point (t + delay + N dt) for the model error
        self.predictions = PredictionTracker(self.N + int(self.delay / self.dt), self.dt)
        self._model_error = ModelError(
            self.dt,
            ModelErrorPrior(
                cfg.model_error_accel, cfg.model_error_floor, cfg.model_error_prior_weight
            ),
        )
        self.calibration = (
            QuantileCalibration(cfg.delta, cfg.calibration_window, cfg.calibration_min_count)
            if cfg.calibrate_quantile
            else None
        )
        self.plan: Plan | None = None
        self._w: FloatArray | None = None
        self._lam: FloatArray | None = None
        self._t_plan = 0.0
        self._history: deque[tuple[float, FloatArray]] = deque(maxlen=16)
        self._laps = 0
        self._s_start = 0.0
        self._s_last = 0.0
        self._z_ref = 0.0
        self._last_cov = np.zeros((self.N + 1, 2, 2))
        self._last_cov_model = self._last_cov
        self._side: dict[tuple[float, float, float, int], float] = {}

    # -- configuration at run time ----------------------------------------------------------

    def set_gp(self, gp: GPMap | None) -> None:
        """Use a (retrained) disturbance map from the next step on; ``None`` for none."""
        st = self.ocp.structure
        self._gp_block = gp_params(gp, st.n_inducing, st.kernel)
        self.gp = gp
        self._cov.set_gp(gp)
        self._p_global = self._global_params()

    def _global_params(self) -> FloatArray:
        """The solver's global parameters: the model, the GP mean block (plus the offset-free
        estimate, if on), the weights."""
        block, gain = self._gp_block, 1.0 if self.gp is not None else 0.0
        if self.disturbance is not None:
            block = with_constant_mean(
                block, self.disturbance.estimate, self.ocp.structure.n_inducing
            )
            gain = 1.0
        return self.ocp.global_params(
            self.model.p, block, self.config.weights.vector(), self.model.g, gain
        )

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """Replace the static obstacles (at most ``max_obstacles``)."""
        if len(obstacles) > self.ocp.n_obs:
            raise ValueError(f"{len(obstacles)} obstacles: built for at most {self.ocp.n_obs}")
        self.obstacles = list(obstacles)

    @property
    def progress(self) -> float:
        """Progress along the path since the start [m] (laps included)."""
        return self._laps * self.path.length + self._s_last - self._s_start

    @property
    def laps(self) -> int:
        """Completed laps of a closed path."""
        return self._laps

    # -- Controller protocol ------------------------------------------------------------------

    def reset(self, state: VehicleState) -> None:
        """Start from ``state``: project it on the path, solve from a cold start (up to 60
        iterations, no deadline: call it before the flight loop starts)."""
        self.stats = MpccStats()
        self.predictions.reset()
        if self.calibration is not None:
            self.calibration.reset()
        self.plan = None
        self._w = None
        self._lam = None
        self._history.clear()
        self._laps = 0
        self._last_state = None
        if self.disturbance is not None:
            self.disturbance.reset()
            self._p_global = self._global_params()
        x = state.x()
        s0 = self._project(x[0:3], None)
        self._s_start = self._s_last = s0
        self._z_ref = float(self.path.position(s0)[2])
        w, lam = self._cold_start(x, s0)
        res = self._solve(w, lam, x, s0, max_iter=self.config.max_iter, budget_s=10.0)
        if res.success:
            self._accept(state.t, res, self._delay_rollout(x, state.t)[0])
        else:  # no plan (the first steps brake), the guess is the next warm start
            log.warning("MPCC cold start did not solve (%s): starting from the guess", res.status)
            self._w, self._lam, self._t_plan = w, lam, float(state.t)

    def command(self, state: VehicleState) -> FloatArray:
        """Input (4,) for ``state`` (module docstring); finite and within the limits."""
        t_start = time.perf_counter()
        t = float(state.t)
        x = np.nan_to_num(state.x())
        self.stats.steps += 1
        self._calibrate(self.predictions.observe(t, x[0:3]))
        self._estimate_disturbance(t, x)
        rollout, x_hat = self._delay_rollout(x, t)
        if self._w is None:
            self.reset(state)
            rollout, x_hat = self._delay_rollout(x, t)
        assert self._w is not None and self._lam is not None
        steps = max(round((t - self._t_plan) / self.dt), 0)
        w = shift_plan(self.ocp, self._w, steps)
        lam = shift_multipliers(self._lam, steps)
        X, _ = self.ocp.unpack(w)
        s_guess = X[0, IS]
        s0 = self._project(x_hat[0:3], s_guess)
        if self.path.closed and s0 >= self.path.length:
            s0 -= self.path.length
            w[IS :: NXA + NUA] -= self.path.length
            self._laps += 1
        self._s_last = s0
        budget = self.config.deadline_s - (time.perf_counter() - t_start)
        res = self._solve(
            w,
            lam,
            x_hat,
            s0,
            max_iter=1 if self.config.rti else self.config.max_iter,
            budget_s=max(budget, 1e-4),
        )
        self.stats.solves += 1
        self.stats.solve_ms.append(res.solve_ms)
        self.stats.solve_cpu_ms.append(res.cpu_ms)
        self.stats.iterations.append(res.iterations)
        self.stats.statuses[res.status] = self.stats.statuses.get(res.status, 0) + 1
        elapsed = time.perf_counter() - t_start
        u: FloatArray | None = None
        if res.success:
            self.stats.max_slack = max(self.stats.max_slack, res.max_slack)
            late = elapsed > self.config.deadline_s
            prev = self._fallback_input(t) if late else None
            self._accept(t, res, rollout)
            if late:
                self.stats.deadline_misses += 1
                u = prev
                if u is not None:
                    self.stats.fallbacks += 1
            else:
                u = self.limits.clip(res.w[self.ocp.u_slice(0)][:4])
        else:
            self.stats.failures += 1
            log.debug("MPCC solve failed at t = %.2f s: %s", t, res.status)
            u = self._fallback_input(t)
            if u is not None:
                self.stats.fallbacks += 1
        if u is None:
            self.stats.brakes += 1
            u = brake_command(state, self.model, self.limits)
        out = np.asarray(u, dtype=np.float64)
        if out.shape != (4,) or not np.all(np.isfinite(out)):  # never NaN: brake
            out = brake_command(state, self.model, self.limits)
        self._history.append((t, out.copy()))
        self.stats.step_ms.append((time.perf_counter() - t_start) * 1e3)
        return out

    # -- internals ----------------------------------------------------------------------------

    def _fallback_input(self, t: float) -> FloatArray | None:
        """The previous plan's input for time ``t`` while the plan is less than N steps old."""
        if self.plan is None:
            return None
        k = round((t - self.plan.t) / self.dt)
        if not 0 <= k < self.N:
            return None
        return self.limits.clip(self.plan.inputs[k, :4].copy())

    def _accept(self, t: float, res: SolveResult, rollout: list[tuple[float, FloatArray]]) -> None:
        X, U = self.ocp.unpack(res.w)
        self._w, self._lam, self._t_plan = res.w.copy(), res.lam.copy(), t
        times = np.asarray(t + self.delay + self.dt * np.arange(self.N + 1), dtype=np.float64)
        self.plan = Plan(
            t=t, times=times, states=X, inputs=U, covariances=self._last_cov, result=res
        )
        pts_t = np.array([tt for tt, _ in rollout[:-1]] + list(times))
        pts_x = np.array([xx for _, xx in rollout[:-1]] + [xx[:9] for xx in X])
        self.predictions.add(t, pts_t, pts_x[:, 0:3], pts_x[:, 3:6], self._last_cov_model, times)

    def _calibrate(self, scored: ScoredPredictions) -> None:
        """Feed the scored predictions to the quantile calibration (if on and there are
        obstacles to score them towards)."""
        if self.calibration is None or not self.obstacles or scored.predicted.size == 0:
            return
        centres = np.array([ob.centre for ob in self.obstacles])
        self.calibration.update(
            normal_scores(scored.predicted, scored.error, scored.covariance, centres)
        )

    def _estimate_disturbance(self, t: float, x: FloatArray) -> None:
        """Update the offset-free estimate from the last step's prediction error (if on)."""
        if self.disturbance is None:
            return
        last, self._last_state = self._last_state, (t, x.copy())
        if last is None:
            return
        _, x_pred = self._rollout(last[1], last[0], t)
        self.disturbance.update(t - last[0], x[3:5], x_pred[3:5])
        self._p_global = self._global_params()

    def _delay_rollout(
        self, x: FloatArray, t: float
    ) -> tuple[list[tuple[float, FloatArray]], FloatArray]:
        """States over ``[t, t + delay]`` under the commands already sent (:meth:`_rollout`)."""
        return self._rollout(x, t, t + self.delay)

    def _rollout(
        self, x: FloatArray, t0: float, t1: float
    ) -> tuple[list[tuple[float, FloatArray]], FloatArray]:
        """States over ``[t0, t1]`` from ``x`` at ``t0`` under the commands already sent (each
        acting from its send time + delay), the GP mean and the offset-free estimate; returns
        the list of ``(time, state)`` at the segment ends (first: ``(t0, x)``) and the final
        state."""
        pts = [(t0, x.copy())]
        if t1 - t0 <= 1e-9:
            return pts, x.copy()
        hover = hover_input(self.model.g)
        hist = list(self._history)
        # command active at tau: the last one sent at or before tau - delay
        switch = sorted(ts + self.delay for ts, _ in hist if t0 < ts + self.delay < t1)
        bounds = [t0, *switch, t1]
        xc = x.copy()
        for a, b in itertools.pairwise(bounds):
            if b - a <= 1e-9:
                continue
            active = [u for ts, u in hist if ts + self.delay <= a + 1e-9]
            u = active[-1] if active else (hist[0][1] if hist else hover)
            n = max(1, math.ceil((b - a) / 0.02))
            h = (b - a) / n
            for _ in range(n):
                d = self._disturbance(xc)
                xc = self.model.step(xc, u, h, d)
            pts.append((b, xc.copy()))
        return pts, xc

    def _disturbance(self, x: FloatArray) -> FloatArray | None:
        offset = self.disturbance.estimate if self.disturbance is not None else None
        if self.gp is None:
            return None if offset is None else offset.copy()
        out: FloatArray = self.gp.predict_mean(x[0:2].reshape(1, 2))[0]
        return out if offset is None else out + offset

    def _project(self, p: FloatArray, s_guess: float | None) -> float:
        """Arc length of the path point nearest to ``p`` (near ``s_guess`` if given)."""
        L = self.path.length
        if s_guess is None:
            s = np.linspace(0.0, L, max(int(L / 0.02), 200), endpoint=not self.path.closed)
        else:
            lo, hi = s_guess + _PROJECTION_WINDOW[0], s_guess + _PROJECTION_WINDOW[1]
            if not self.path.closed:
                lo, hi = max(lo, 0.0), min(hi, L)
            s = np.linspace(lo, hi, 151)
        d = np.sum((self.path.position(s) - p[None, :]) ** 2, axis=1)
        i = int(np.argmin(d))
        best = float(s[i])
        # one Newton step on the tangential error
        pos, tan, _ = self.path.evaluate(best)
        best += float(tan @ (p - pos))
        if s_guess is not None:
            return float(np.clip(best, max(s[0], 0.0), s[-1]))
        return float(self.path.wrap(best)) if self.path.closed else float(np.clip(best, 0, L))

    def _s_end(self) -> float:
        """Where the progress must stop, in this lap's ``s`` [m] (``inf``: endless laps)."""
        if self.distance is not None:
            return self._s_start + self.distance - self._laps * self.path.length
        return self.path.length if not self.path.closed else math.inf

    def _v_ref(self, s: FloatArray) -> FloatArray:
        """Per-stage speed reference: ``v_ref``, ramped down linearly over the last
        ``v_ref^2 / (2 * 1 m/s^2)`` metres before the end of the flight (a gentle stop)."""
        v = self.config.v_ref
        end = self._s_end()
        if not math.isfinite(end) or v <= 0:
            return np.full(s.shape, v)
        ramp = max(v * v / 2.0, 0.1)
        out: FloatArray = v * np.clip((end - s) / ramp, 0.0, 1.0)
        return out

    def _sides(self, p0: FloatArray, t0: FloatArray) -> list[float]:
        """Which side (+1 left, -1 right of the path) to pass each obstacle on.

        Chosen when the vehicle comes within 3 m of an obstacle's clearance circle: the side
        of the path (at the vehicle's progress) the vehicle is on relative to the obstacle
        (left on a tie), kept until it is 4 m away, so the choice does not chatter. ``p0``
        the vehicle's horizontal position (2,) [m], ``t0`` the path's unit tangent (3,) there.
        """
        out = []
        n0 = np.array([-t0[1], t0[0]])
        for i, ob in enumerate(self.obstacles):
            key = (ob.x, ob.y, ob.radius, i)
            gap = float(np.linalg.norm(p0 - ob.centre)) - ob.radius - self.config.r_quad
            if gap > 4.0:
                self._side.pop(key, None)
            elif key not in self._side and gap < 3.0:
                self._side[key] = -1.0 if float(n0 @ (p0 - ob.centre)) < -1e-3 else 1.0
            out.append(self._side.get(key, 1.0))
        return out

    def _model_error_cov(self) -> FloatArray:
        """Model-error covariance (N+1, 2, 2) [m^2] at the plan points' lead times
        ``delay + k dt`` (zero with ``tighten_model_error`` off)."""
        if not self.config.tighten_model_error:
            return np.zeros((self.N + 1, 2, 2))
        tr = self.predictions
        lead = self.delay + self.dt * np.arange(self.N + 1)
        return self._model_error.covariance(tr.outer_xy, tr.count, lead)

    def _sampling_margin(self, X: FloatArray) -> FloatArray | float:
        """Clearance between stage points (N,) [m] for stages 1..N (0 when switched off)."""
        if not self.config.tighten_sampling or not self.obstacles:
            return 0.0
        b = self.config.r_quad + min(ob.radius for ob in self.obstacles)
        a_max = self.model.g * math.tan(self.limits.tilt_max)
        return sampling_margin(X[:, 0:2], b, a_max, self.dt)[1:]

    def _cold_start(self, x: FloatArray, s0: float) -> tuple[FloatArray, FloatArray]:
        X = np.zeros((self.N + 1, NXA))
        X[:, :9] = x
        X[:, IS] = s0
        U = np.zeros((self.N, NUA))
        U[:, IU_THRUST] = self.model.g
        return self.ocp.pack(X, U), np.zeros((NXA, self.N))

    def _rate_bounds(self, X: FloatArray, lbw: FloatArray, ubw: FloatArray) -> None:
        """Narrow every stage's roll and pitch command bounds (in place) to what the attitude
        rate limit allows from the warm start's attitude ``X`` (N+1, 10) there
        (``attitude_rate_max_deg``, :mod:`companion.mpcc.rate_limit`; 0: unchanged)."""
        r_max = math.radians(self.config.attitude_rate_max_deg)
        if r_max <= 0:
            return
        p = self.model.p
        first = np.arange(self.N) * NZ + NXA  # u_k[0] in w
        axes = ((IP_K_ROLL, IP_TAU_ROLL, IPHI), (IP_K_PITCH, IP_TAU_PITCH, ITHETA))
        for axis, (ik, itau, ix) in enumerate(axes):
            j = first + axis
            lbw[j], ubw[j] = command_bounds(
                X[:-1, ix], float(p[ik]), float(p[itau]), r_max, lbw[j], ubw[j]
            )

    def _bounds(self, x0: FloatArray, s0: float) -> tuple[FloatArray, FloatArray]:
        b = self.config.bounds
        lo_x = np.full(NXA, -np.inf)
        hi_x = np.full(NXA, np.inf)
        lo_x[IZ], hi_x[IZ] = self._z_ref - b.altitude_band, self._z_ref + b.altitude_band
        lo_x[3:6], hi_x[3:6] = -b.velocity_max, b.velocity_max
        lo_x[IPHI], hi_x[IPHI] = -b.attitude_max, b.attitude_max
        lo_x[ITHETA], hi_x[ITHETA] = -b.attitude_max, b.attitude_max
        lo_x[IS], hi_x[IS] = 0.0, max(self._s_end(), s0)
        # a state already outside a bound widens it (with margin): the QP stays feasible
        for i in (IZ, 3, 4, 5, IPHI, ITHETA):
            if x0[i] < lo_x[i]:
                lo_x[i] = x0[i] - 0.1 * abs(x0[i]) - 0.05
            if x0[i] > hi_x[i]:
                hi_x[i] = x0[i] + 0.1 * abs(x0[i]) + 0.05
        lo_u = np.array(
            [-b.angle_cmd_max, -b.angle_cmd_max, -b.yaw_rate_max, b.thrust_min, 0.0, 0.0]
        )
        hi_u = np.array(
            [
                b.angle_cmd_max,
                b.angle_cmd_max,
                b.yaw_rate_max,
                b.thrust_max,
                b.progress_speed_max,
                np.inf,
            ]
        )
        lbw = np.concatenate([np.tile(np.concatenate([lo_x, lo_u]), self.N), lo_x])
        ubw = np.concatenate([np.tile(np.concatenate([hi_x, hi_u]), self.N), hi_x])
        xs = np.concatenate([x0, [s0]])
        lbw[:NXA] = xs
        ubw[:NXA] = xs
        return lbw, ubw

    def _solve(
        self,
        w: FloatArray,
        lam: FloatArray,
        x0: FloatArray,
        s0: float,
        *,
        max_iter: int | None,
        budget_s: float,
    ) -> SolveResult:
        ocp = self.ocp
        X, U = ocp.unpack(w)
        X[0, :9] = x0[:9]
        X[0, IS] = s0
        # the measured yaw may have wrapped by 2 pi against the plan's continuous yaw
        X[1:, IPSI] -= 2.0 * math.pi * round((X[1, IPSI] - X[0, IPSI]) / (2.0 * math.pi))
        if self.gp is not None:
            sig = self._cov.propagate(X[:, :9], U[:, :4])
            cov = position_covariance(sig)
        else:
            cov = np.zeros((self.N + 1, 2, 2))
        cov = cov + self._model_error_cov()
        self._last_cov_model = cov
        if self.calibration is not None:
            cov = cov * self.calibration.scale**2
        self._last_cov = cov
        ps = np.zeros((ocp.n_stage, self.N))
        ps[0] = self._v_ref(X[:-1, IS])
        if self._history:
            ps[STAGE_RATE, 0] = [self.config.weights.input_change, *self._history[-1][1][0:2]]
        tangents = self.path.tangent(X[:, IS])  # the first for the side, the rest for stages
        ps[STAGE_OBSTACLES:] = obstacle_params(
            self.obstacles,
            X[1:, 0:2],
            cov[1:],
            kind=self.config.constraint,
            delta=self.config.delta,
            r_quad=self.config.r_quad,
            max_obstacles=ocp.n_obs,
            tangents=tangents[1:],
            sides=self._sides(X[0, 0:2], tangents[0]),
            bias=self.config.deadlock_bias,
            extra_clearance=self._sampling_margin(X),
        ).T
        lbw, ubw = self._bounds(x0, s0)
        self._rate_bounds(X, lbw, ubw)
        w = np.clip(ocp.pack(X, U), lbw, ubw)  # the warm start inside its bounds
        return self.solver.solve(
            w, lam, self._p_global, ps, lbw, ubw, max_iter=max_iter, budget_s=budget_s
        )
