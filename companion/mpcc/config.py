"""Settings of the GP-MPCC: weights (thesis Table 3-1), bounds (eq. 3-28/3-29), solver options.

All are frozen dataclasses with ranges in their field metadata, so the strict loader of
:mod:`companion.config` reads them from TOML (``companion.config.load(MpccConfig, path)``):
an unknown key, a wrong type or a value out of range is a :class:`~companion.config.ConfigError`
naming the file, the key and the range. Units: SI, radians (``*_deg`` fields are degrees).

Table 3-1 lists six cost weights whose names were lost in the text (5.0, 1.0, 1.0, 0.02, 1.0,
10.0) and ``v_ref = 2.0``. They are assigned here, in that order, as::

    contour   5.0   [1/m^2]        horizontal contour error e_c (the quantity to minimise)
    lag       1.0   [1/m^2]        lag error e_l (keeps the progress s on the vehicle)
    speed     1.0   [s^2/m^2]      speed tracking (v_ref - t . v)^2, the vehicle's velocity
                                   along the path tangent t (eq. 3-13)
    attitude  0.02  [1/rad^2]      roll and pitch commands phi_d^2 + theta_d^2
    effort    1.0   [s^2/rad^2] and [s^4/m^2]
                                   yaw-rate command psidot_d^2 and thrust deviation (T_d - g)^2
    vertical  10.0  [1/m^2]        vertical contour error e_v (the thesis flew 2-D at a fixed
                                   altitude: the altitude is held stiffly)

Not in the table: ``input_change`` 5.0 [1/rad^2] on ``(phi_d - phi_prev)^2 + (theta_d -
theta_prev)^2``, the change of the first roll and pitch commands from those sent last (the
module docstring of :mod:`companion.mpcc.ocp`). Without it the real-time iteration's commands
jumped between the +-40 deg bounds from one 50 ms step to the next near the obstacle, on the
emulator and on PX4 SIH, and the flown track left the plan there; 10 made the crossing-fans
lap without GP slow (README, "Safe navigation, measured": the input-change cost).

Rationale: contour is the largest of the planar weights (the controller is judged on it), lag
and speed balance each other (equal weights: one metre of lag costs what 1 m/s of speed
deficit costs), the tiny 0.02 only makes sense on radian-valued roll and pitch commands (an
aggressive attitude loop), 10.0 is the "fixed altitude" of a 2-D experiment. The thrust is
penalised about hover (``T_d - g``), not absolutely: ``u^T Q u`` on the raw thrust would pull
the vehicle down. The stage cost is ``sum_i w_i e_i^2`` (thesis eq. 3-13..3-17, no 1/2), plus
the obstacle slack penalty ``slack_linear sigma + slack_quadratic sigma^2`` (exact penalty,
section "Obstacles" in :mod:`companion.mpcc.constraints`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from companion.config import ConfigError, bounded

ConstraintKind = Literal["gaussian", "ellipsoidal"]


@dataclass(frozen=True, slots=True)
class MpccWeights:
    """Stage-cost weights (thesis Table 3-1 in order; see the module docstring)."""

    contour: float = bounded(0.0, 1e4, "1/m^2", 5.0)
    lag: float = bounded(0.0, 1e4, "1/m^2", 1.0)
    speed: float = bounded(0.0, 1e4, "s^2/m^2", 1.0)
    attitude: float = bounded(1e-6, 1e4, "1/rad^2", 0.02)
    effort: float = bounded(1e-6, 1e4, "", 1.0)
    vertical: float = bounded(0.0, 1e4, "1/m^2", 10.0)
    slack_linear: float = bounded(0.0, 1e6, "1/m", 1000.0)
    slack_quadratic: float = bounded(1e-3, 1e6, "1/m^2", 1000.0)
    input_change: float = bounded(0.0, 1e4, "1/rad^2", 5.0)

    def vector(self) -> tuple[float, ...]:
        """Weights in the order of :data:`companion.mpcc.ocp.WEIGHT_NAMES`."""
        return (
            self.contour,
            self.lag,
            self.vertical,
            self.speed,
            self.attitude,
            self.effort,
            self.effort,
            self.slack_linear,
            self.slack_quadratic,
        )


@dataclass(frozen=True, slots=True)
class MpccBounds:
    """Input and state bounds (thesis eq. 3-28, 3-29) and the progress-speed range.

    ``altitude_band`` [m]: z may deviate at most this much from the path's altitude at the
    current progress (the thesis' ``z in [-1, 1] m`` about its fixed flight level).
    ``velocity_max`` bounds each ENU velocity component (eq. 3-29). ``progress_speed_max``
    bounds the virtual progress speed ``v_s`` [m/s] (``v_s >= 0``: no reversing).
    """

    angle_cmd_max_deg: float = bounded(1.0, 60.0, "deg", 40.0)
    yaw_rate_max_deg: float = bounded(0.1, 360.0, "deg/s", 10.0)
    thrust_min: float = bounded(0.0, 50.0, "m/s^2", 5.0)
    thrust_max: float = bounded(1.0, 100.0, "m/s^2", 15.0)
    altitude_band: float = bounded(0.05, 100.0, "m", 1.0)
    velocity_max: float = bounded(0.1, 50.0, "m/s", 10.0)
    attitude_max_deg: float = bounded(1.0, 89.0, "deg", 50.0)
    progress_speed_max: float = bounded(0.1, 50.0, "m/s", 5.0)

    def __post_init__(self) -> None:
        if not self.thrust_min < self.thrust_max:
            raise ConfigError(
                f"thrust_min = {self.thrust_min!r}, thrust_max = {self.thrust_max!r} m/s^2: "
                "need thrust_min < thrust_max"
            )

    @property
    def angle_cmd_max(self) -> float:
        """Roll/pitch command bound [rad]."""
        return math.radians(self.angle_cmd_max_deg)

    @property
    def yaw_rate_max(self) -> float:
        """Yaw-rate command bound [rad/s]."""
        return math.radians(self.yaw_rate_max_deg)

    @property
    def attitude_max(self) -> float:
        """Roll/pitch state bound [rad]."""
        return math.radians(self.attitude_max_deg)


@dataclass(frozen=True, slots=True)
class MpccConfig:
    """Everything the GP-MPCC is built and run with.

    Structure (changing it needs a new build, see :mod:`companion.mpcc.solver`): ``horizon``
    N, ``dt`` [s], ``max_obstacles`` (constraint rows per stage), ``n_inducing`` and
    ``kernel`` of the GP slot (maps with fewer inducing points are zero-padded into it).
    Runtime (parameters, no rebuild): weights, bounds, ``v_ref``, obstacles, the GP map.

    ``constraint``: ``"gaussian"`` (eq. 3-26 half-space chance constraint) or
    ``"ellipsoidal"`` (eq. 3-20); ``delta`` the collision probability per constraint;
    ``r_quad`` [m] the vehicle radius; ``deadlock_bias`` turns the Gaussian constraint's
    normal sideways when the path runs head-on into an obstacle
    (:func:`companion.mpcc.constraints.biased_normals`; 0 is the thesis' radial normal, which
    deadlocks in front of an obstacle on the path).

    ``max_iter`` caps the SQP iterations of a solve (thesis: 60): the cold start in ``reset``
    always iterates to ``tol`` (step inf-norm) or ``max_iter``; a control step does one
    iteration with ``rti`` (the real-time iteration: one Newton-type step per sample, the
    iterate converging over the samples; measured: the same contour and prediction errors as
    iterating to convergence at a third of the time) or iterates like the cold start without.
    ``deadline_s`` is the wall-time budget of one control step [s]. ``compensate_delay``
    predicts the state over the attitude transport delay with the inputs already sent before
    solving. ``gp_variance_noise`` adds the GP's likelihood noise to its variance.

    Tightening beyond the GP (:mod:`companion.mpcc.tightening`): ``tighten_model_error`` adds
    the prediction error measured in flight (prior ``model_error_floor + model_error_accel / 2
    tau^2`` [m] at lead ``tau``, worth ``model_error_prior_weight`` samples) to the position
    covariance; ``tighten_sampling`` adds the clearance between stage points to the radii;
    ``calibrate_quantile`` scales that covariance until its Gaussian quantile covers the
    ``1 - delta`` quantile of the last ``calibration_window`` normalised prediction errors
    towards the obstacles (once ``calibration_min_count`` are in).

    ``disturbance_tau_s`` > 0 turns on the offset-free correction
    (:mod:`companion.mpcc.disturbance`): the horizontal acceleration the model and the GP mean
    miss, estimated online with that filter time constant [s] and at most ``disturbance_max``
    [m/s^2], is added to the prediction. 0 (the default) is the thesis' MPCC.

    ``attitude_rate_max_deg`` > 0 bounds each stage's roll and pitch commands to what an
    attitude loop limited to that rate [deg/s] can follow with the model's lag
    (:mod:`companion.mpcc.rate_limit`; PX4: ``MC_ROLLRATE_MAX``, ``config/mpcc/px4.toml``).
    0 (the default): no bound, the thesis' MPCC.
    """

    horizon: int = bounded(2, 200, "", 20)
    dt: float = bounded(0.005, 1.0, "s", 0.05)
    max_obstacles: int = bounded(1, 16, "", 4)
    n_inducing: int = bounded(1, 200, "", 30)
    kernel: str = field(default="rbf", metadata={"choices": ("rbf", "matern15")})
    v_ref: float = bounded(0.0, 20.0, "m/s", 2.0)
    constraint: str = field(default="gaussian", metadata={"choices": ("gaussian", "ellipsoidal")})
    delta: float = bounded(1e-6, 0.5, "", 0.05)
    r_quad: float = bounded(0.01, 5.0, "m", 0.325)
    deadlock_bias: float = bounded(0.0, 100.0, "", 3.0)
    max_iter: int = bounded(1, 200, "", 60)
    rti: bool = True
    tol: float = bounded(1e-10, 1.0, "", 1e-3)
    deadline_s: float = bounded(0.001, 10.0, "s", 0.040)
    compensate_delay: bool = True
    gp_variance_noise: bool = False
    tighten_model_error: bool = True
    model_error_accel: float = bounded(0.0, 50.0, "m/s^2", 0.5)
    model_error_floor: float = bounded(0.0, 1.0, "m", 0.01)
    model_error_prior_weight: float = bounded(0.0, 1e4, "", 20.0)
    tighten_sampling: bool = True
    calibrate_quantile: bool = True
    calibration_window: int = bounded(10, 1_000_000, "", 8000)
    calibration_min_count: int = bounded(1, 1_000_000, "", 400)
    disturbance_tau_s: float = bounded(0.0, 60.0, "s", 0.0)
    disturbance_max: float = bounded(0.0, 20.0, "m/s^2", 5.0)
    attitude_rate_max_deg: float = bounded(0.0, 2000.0, "deg/s", 0.0)
    weights: MpccWeights = field(default_factory=MpccWeights)
    bounds: MpccBounds = field(default_factory=MpccBounds)

    def __post_init__(self) -> None:
        if self.kernel not in ("rbf", "matern15"):
            raise ConfigError(f"kernel = {self.kernel!r}: allowed values are ['rbf', 'matern15']")
        if self.calibration_min_count > self.calibration_window:
            raise ConfigError(
                f"calibration_min_count = {self.calibration_min_count!r}: must be <= "
                f"calibration_window = {self.calibration_window!r}"
            )
        if self.constraint not in ("gaussian", "ellipsoidal"):
            raise ConfigError(
                f"constraint = {self.constraint!r}: allowed values are ['gaussian', 'ellipsoidal']"
            )


__all__ = ["ConstraintKind", "MpccBounds", "MpccConfig", "MpccWeights"]
