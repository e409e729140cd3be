"""Wind disturbance samples from a flight log (thesis section 2-2-2, sign as DESIGN.md).

The wind is not measured; it is what the nominal model fails to predict. On a fixed grid of
step ``dt`` (20 Hz, 0.05 s, the control period) every step ``k-1 -> k`` gives one sample::

    x_hat_k = F(x_{k-1}, u_{k-1}, d = 0, dt)         one RK4 step of the nominal model (eq. 1-6)
    d_k     = (v_k - v_hat_k) / dt       on vx, vy  [m/s^2]   measured minus predicted

so that ``f = f_nominal + B_d d`` reproduces the flight (the thesis prints the opposite sign).
The state ``x_{k-1}`` is the logged ``x, y, z, vx, vy, vz, roll, pitch, yaw``; the input is
``u = [roll_cmd, pitch_cmd, yaw_rate_cmd, T_d]`` with ``T_d`` [m/s^2] recovered from the wire's
``thrust_cmd`` and the measured ``voltage`` by inverting eq. 1-11 with the vehicle's
*identified* thrust parameters (:func:`companion.link.thrust.thrust_acceleration`).

Choices (documented here, the lead may override them through the arguments):

- The sample is placed at the position ``p_k`` at the end of the step (as eq. 2-8); at 2 m/s
  the step moves 0.1 m, small against the map's length scales (2-5 m).
- ``command_delay_s``: the nominal 9-state model has no transport delay, so by default (0.0,
  the thesis' estimator) the command of step ``k-1`` drives the attitude over the step. With a
  positive value the roll, pitch and yaw-rate commands acting over ``[t_{k-1}, t_k]`` are those
  sent ``command_delay_s`` earlier (eq. 1-9; pass ``model.delay``), taken with a zero-order hold
  from the original log and integrated in ``substeps`` RK4 sub-steps; thrust is not delayed
  (the emulator and eq. 1-9 delay only the attitude loop).
- Samples are kept only while airborne: ``z >= min_altitude_m`` at both ends of the step (on
  the ground the vehicle does not move however the model predicts it would).
- Downsampling to ``rate_hz`` (4 Hz, thesis): ``"mean"`` (default) averages each block of
  ``round(1 / (rate_hz dt))`` consecutive 20 Hz samples (times, positions and disturbances),
  ``"pick"`` keeps every block's last sample. Averaging is an anti-alias filter: the velocity
  noise in consecutive differences telescopes, so the block mean has 1/5 the velocity-noise
  contribution of a single sample, not 1/sqrt(5). Blocks with any invalid sample are dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
from numpy.typing import NDArray

from companion.config import ThrustParams
from companion.errors import CompanionError
from companion.model.quadrotor import IVX, IVY, NominalModel
from companion.telemetry.flightlog import FlightLog, hold_previous

FloatArray = NDArray[np.float64]

CONTROL_DT_S: Final = 0.05
"""The 20 Hz grid the samples are computed on [s] (the control period)."""
TRAIN_RATE_HZ: Final = 4.0
"""Training-data rate after downsampling [Hz] (thesis section 2-2-3)."""

STATE_COLUMNS: Final = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw")
"""Log columns of the model state, in :data:`companion.model.quadrotor.STATE_NAMES` order."""

Downsample = Literal["mean", "pick"]


class DisturbanceError(CompanionError, ValueError):
    """The log cannot give disturbance samples (too short, no airborne data, bad argument)."""


@dataclass(frozen=True, slots=True)
class DisturbanceSamples:
    """Disturbance training data: inputs ``xy`` (N, 2) [m, ENU], targets ``d`` (N, 2) [m/s^2].

    ``d[:, 0]`` is ``d_vx``, ``d[:, 1]`` is ``d_vy``; ``t`` (N,) [s] the sample times.
    ``wind`` (N, 2) [m/s^2] is the logged ground truth (``wind_x``, ``wind_y`` columns of a
    simulated flight) at the same times, or None.
    """

    t: FloatArray
    xy: FloatArray
    d: FloatArray
    wind: FloatArray | None = None

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        if self.t.shape != (n,) or self.xy.shape != (n, 2) or self.d.shape != (n, 2):
            raise DisturbanceError(
                f"shapes t {self.t.shape}, xy {self.xy.shape}, d {self.d.shape}: "
                f"expected ({n},), ({n}, 2), ({n}, 2)"
            )
        if self.wind is not None and self.wind.shape != (n, 2):
            raise DisturbanceError(f"wind has shape {self.wind.shape}: expected ({n}, 2)")

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def concat(self, other: DisturbanceSamples) -> DisturbanceSamples:
        """These samples followed by ``other``'s (e.g. data of the next exploration flight)."""
        wind = (
            None
            if self.wind is None or other.wind is None
            else np.concatenate([self.wind, other.wind])
        )
        return DisturbanceSamples(
            np.concatenate([self.t, other.t]),
            np.concatenate([self.xy, other.xy]),
            np.concatenate([self.d, other.d]),
            wind,
        )


def thrust_acceleration_array(
    params: ThrustParams, t_c: FloatArray, voltage: FloatArray
) -> FloatArray:
    """Eq. 1-11 inverted element-wise: ``T_d = (T_c - T_h - b_T (U - U_ref)) / a_T`` [m/s^2].

    Vectorised twin of :func:`companion.link.thrust.thrust_acceleration` (same formula; a test
    holds them equal).
    """
    out: FloatArray = (t_c - params.T_h - params.b_T * (voltage - params.U_ref)) / params.a_T
    return out


def log_states_inputs(log: FlightLog, thrust: ThrustParams) -> tuple[FloatArray, FloatArray]:
    """States ``X`` (N, 9) and inputs ``U`` (N, 4) of a log (``T_d`` from the thrust map)."""
    X = np.column_stack([log.column(c) for c in STATE_COLUMNS])
    T_d = thrust_acceleration_array(thrust, log.column("thrust_cmd"), log.column("voltage"))
    U = np.column_stack(
        [log.column("roll_cmd"), log.column("pitch_cmd"), log.column("yaw_rate_cmd"), T_d]
    )
    return X, U


def step_disturbances(
    log: FlightLog,
    model: NominalModel,
    thrust: ThrustParams,
    *,
    dt: float = CONTROL_DT_S,
    command_delay_s: float = 0.0,
    substeps: int = 5,
    min_altitude_m: float = 0.3,
) -> tuple[FlightLog, FloatArray, NDArray[np.bool_]]:
    """Per-step disturbances on the ``dt`` grid, before downsampling.

    Returns ``(grid_log, d, valid)``: the log resampled to ``dt`` (N rows), ``d`` (N, 2) with
    ``d[k]`` the disturbance over step ``k-1 -> k`` (row 0 is NaN) and ``valid`` (N,) the rows
    that count (airborne at both ends; row 0 never).
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise DisturbanceError(f"dt = {dt!r}: must be a positive number of seconds")
    if not (math.isfinite(command_delay_s) and command_delay_s >= 0.0):
        raise DisturbanceError(f"command_delay_s = {command_delay_s!r}: must be >= 0 s")
    if substeps < 1:
        raise DisturbanceError(f"substeps = {substeps!r}: must be >= 1")
    if log.duration < 2 * dt:
        raise DisturbanceError(f"log spans {log.duration:.3f} s: need at least 2 steps of {dt} s")
    grid = log.resample(dt)
    X, U = log_states_inputs(grid, thrust)
    n = X.shape[0]
    X0 = X[:-1]
    if command_delay_s == 0.0:
        X1 = model.step_batch(X0, U[:-1], dt)
    else:
        X1 = _delayed_prediction(log, grid.t[:-1], X0, U[:-1], model, dt, command_delay_s, substeps)
    d = np.full((n, 2), np.nan)
    d[1:, 0] = (X[1:, IVX] - X1[:, IVX]) / dt
    d[1:, 1] = (X[1:, IVY] - X1[:, IVY]) / dt
    z = grid.column("z")
    valid = np.zeros(n, dtype=bool)
    valid[1:] = (z[1:] >= min_altitude_m) & (z[:-1] >= min_altitude_m)
    valid &= np.isfinite(d).all(axis=1)
    return grid, d, valid


def _delayed_prediction(
    log: FlightLog,
    t0: FloatArray,
    X0: FloatArray,
    U0: FloatArray,
    model: NominalModel,
    dt: float,
    delay: float,
    substeps: int,
) -> FloatArray:
    """RK4 over each step in ``substeps`` pieces, attitude commands delayed by ``delay`` [s]."""
    h = dt / substeps
    t_src = log.t
    cmd = {c: log.column(c) for c in ("roll_cmd", "pitch_cmd", "yaw_rate_cmd")}
    Xk = X0
    for j in range(substeps):
        t_mid = t0 + (j + 0.5) * h - delay
        Uj = np.empty_like(U0)
        Uj[:, 0] = hold_previous(t_src, cmd["roll_cmd"], t_mid)
        Uj[:, 1] = hold_previous(t_src, cmd["pitch_cmd"], t_mid)
        Uj[:, 2] = hold_previous(t_src, cmd["yaw_rate_cmd"], t_mid)
        Uj[:, 3] = U0[:, 3]
        Xk = model.step_batch(Xk, Uj, h)
    return Xk


def disturbance_samples(
    log: FlightLog,
    model: NominalModel,
    thrust: ThrustParams,
    *,
    dt: float = CONTROL_DT_S,
    rate_hz: float = TRAIN_RATE_HZ,
    downsample: Downsample = "mean",
    command_delay_s: float = 0.0,
    substeps: int = 5,
    min_altitude_m: float = 0.3,
) -> DisturbanceSamples:
    """Disturbance training samples of a flight (module docstring): 20 Hz, then ``rate_hz``.

    ``log`` any :class:`FlightLog` (resampled to ``dt`` [s] here); ``model`` the nominal model
    of the vehicle (``NominalModel.from_vehicle``); ``thrust`` its identified thrust map
    (``VehicleParams.thrust``). ``rate_hz`` must divide ``1/dt`` (4 Hz from 20 Hz: blocks of 5).
    """
    if downsample not in ("mean", "pick"):
        raise DisturbanceError(f"downsample = {downsample!r}: allowed values are ['mean', 'pick']")
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise DisturbanceError(f"rate_hz = {rate_hz!r}: must be > 0 Hz")
    block_f = 1.0 / (rate_hz * dt)
    block = round(block_f)
    if block < 1 or abs(block - block_f) > 1e-6:
        raise DisturbanceError(
            f"rate_hz = {rate_hz!r} with dt = {dt!r} s: 1/(rate_hz dt) = {block_f:.4g} "
            "must be a whole number >= 1"
        )
    grid, d, valid = step_disturbances(
        log,
        model,
        thrust,
        dt=dt,
        command_delay_s=command_delay_s,
        substeps=substeps,
        min_altitude_m=min_altitude_m,
    )
    xy = np.column_stack([grid.column("x"), grid.column("y")])
    t = grid.t
    has_wind = grid.has("wind_x") and grid.has("wind_y")
    wind = np.column_stack([grid.column("wind_x"), grid.column("wind_y")]) if has_wind else None
    # blocks of `block` rows starting at row 1 (row 0 has no previous step)
    nb = (len(t) - 1) // block
    if nb == 0:
        raise DisturbanceError(f"log too short for one {1.0 / rate_hz:.3f} s block")
    sl = slice(1, 1 + nb * block)

    def blocks(a: FloatArray) -> FloatArray:
        return a[sl].reshape(nb, block, *a.shape[1:])

    ok = blocks(valid.astype(np.float64)).min(axis=1) > 0.5
    if not ok.any():
        raise DisturbanceError(
            f"no airborne samples: z >= {min_altitude_m} m nowhere in {log.duration:.1f} s of log"
        )

    def reduce(a: FloatArray) -> FloatArray:
        b = blocks(a)
        out: FloatArray = b.mean(axis=1) if downsample == "mean" else b[:, -1]
        return out

    return DisturbanceSamples(
        t=reduce(t)[ok],
        xy=reduce(xy)[ok],
        d=reduce(d)[ok],
        wind=None if wind is None else reduce(wind)[ok],
    )
