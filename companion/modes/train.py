"""``companion train``: the GP disturbance map from recorded flights, and how good it is.

    companion train --data A.mcap [B.csv ...] --kernel se|matern15 [--exact] --model gp.npz
                    [--truth-wind config/wind/fan_x.toml] [--out DIR] --json OUT

Data (thesis section 2-2-2): each log is read into the flight-log table (MCAP: the companion's
recording; CSV: the flight-log header) and turned into disturbance samples
``d = (v_measured - v_predicted) / dt`` with the vehicle file's nominal model and thrust map
(:func:`companion.gp.disturbance.disturbance_samples`: 20 Hz steps, averaged to 4 Hz). The
attitude commands are delayed by the vehicle's identified transport delay before the nominal
model sees them (``command_delay_s``; the emulator and eq. 1-9 delay the attitude loop, the
nominal model of eq. 1-6 does not). Only the offboard part of an MCAP flight is used: on the
autopilot's own take-off, hold and landing the logged commands are not what flew. Segments are
the runs of ``/state`` messages with mode ``OFFBOARD``, less :data:`SEGMENT_START_TRIM_S` at the
start (the switch transient) and :data:`SEGMENT_END_TRIM_S` at the end (the mode in ``/state``
comes from the 1 Hz HEARTBEAT, so it may still read OFFBOARD up to a second into the landing).
A CSV has no mode column and is used whole (airborne rows only, as for every log).

Model: two independent SVGPs (thesis section 2-3: 30 inducing points, 20 epochs, batch
``10 x iterations``), SE (``se``) or Matern 1.5 (``matern15``) kernel, exported torch-free
(:class:`companion.gp.model.GPMap`) to ``--model``. ``--exact`` also trains the full GP on the
same data for comparison (thesis Table 2-2); the saved model is always the sparse one (the full
GP keeps every sample and is what the flight side must not carry).

Evaluation, on the 0.5 m grid over the 20 m x 20 m field (41 x 41 points): uncertainty is the
thesis' 2 sigma of the latent (noise-free) GP, ``mean_unc_2sigma`` averaged over the grid and
both outputs, ``max_unc_2sigma`` the largest over both; with the true field (``--truth-wind``,
evaluated from the emulator's own wind model, here in the composition root only) the MSE per
output and averaged, the fraction of the grid where the truth lies within the 2-sigma
band of the GP (thesis section 2-4-3), per output and for both at once;
``coverage_2sigma_if_calibrated``, per output, the coverage a calibrated map would show, drawn
from the map's own posterior on the grid (:func:`companion.gp.calibration.coverage_if_calibrated`:
median, 95 % interval, the share of draws within the 93-97 % goal, and with the truth whether
the measured coverage is ``consistent`` with calibration); and ``sample_error``:
the samples' bias, standard deviation and lag-1 autocorrelation against the truth at their
positions (the GP's noise model assumes white, unbiased samples).
"""

from __future__ import annotations

import logging
import math
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, Literal

import numpy as np
from numpy.typing import NDArray

from companion.config import VehicleParams
from companion.errors import CompanionError
from companion.explore.active import ENVIRONMENT, Bounds, candidate_grid
from companion.gp.calibration import (
    Calibration,
    correlated_noise,
    coverage_if_calibrated,
    cross_validate,
    difference_noise,
    error_statistics,
)
from companion.gp.disturbance import DisturbanceError, DisturbanceSamples, disturbance_samples
from companion.gp.model import OUTPUTS, GPMap, Kernel
from companion.model.quadrotor import NominalModel
from companion.telemetry.flightlog import FlightLog, FlightLogError
from companion.telemetry.mcap_reader import Recording, read_recording

if TYPE_CHECKING:  # torch is imported only when training runs
    from companion.gp.svgp import SVGPConfig, TrainedExactGP, TrainedSVGP, TrainReport

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

KERNELS: Final = {"se": "rbf", "matern15": "matern15"}
"""CLI kernel names -> the GP code's names (``se`` is the squared exponential, ``rbf``)."""
Uncertainty = Literal["scaled", "correlated"]
UNCERTAINTIES: Final = ("scaled", "correlated")
"""How the map's variance is made honest (:func:`fit_map`): a latent variance scale fitted on
held-out samples, or a noise inflated for the samples' correlation (checked on held-out
samples)."""
DEFAULT_KERNEL: Final[Kernel] = "matern15"
DEFAULT_KERNEL_NAME: Final = next(name for name, k in KERNELS.items() if k == DEFAULT_KERNEL)
DEFAULT_UNCERTAINTY: Final[Uncertainty] = "correlated"
"""The map's defaults: Matern 1.5 with the noise inflated for the samples' correlation (no
variance scale fitted; the held-out coverage is a check). The thesis' SE kernel with a latent
variance scaled on held-out samples (``--kernel se --uncertainty scaled``) covers the true
field at 83-88 % on the crossing fans' d_vy: too smooth for the jets' edges (README,
"Correlated samples, measured"). The correlated Matern maps are overconfident early, so the
active learning trusts a map's variance only once it foresaw a flown batch
(:func:`companion.modes.explore.trusts_its_variance`)."""
SEGMENT_START_TRIM_S: Final = 0.5
"""Dropped after the first OFFBOARD state of a segment [s] (switch transient)."""
SEGMENT_END_TRIM_S: Final = 1.0
"""Dropped before the last OFFBOARD state of a segment [s]: the HEARTBEAT period."""
MIN_SEGMENT_S: Final = 1.0
"""Shorter offboard segments (after trimming) are ignored [s]."""
PREDICT_REPEATS: Final = 7
"""Whole-grid predictions timed; the median is reported."""


class TrainModeError(CompanionError, ValueError):
    """Unusable training input (no file, no offboard data, unknown kernel); names the input."""


# -- the evaluation grid and the truth ------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EvalGrid:
    """The evaluation grid: ``points`` (ny*nx, 2) [m], row ``j * nx + i`` = ``(xs[i], ys[j])``.

    The same grid as the active-learning candidates (:func:`companion.explore.candidate_grid`)
    and, for the default 0.5 m over ``[-10, 10]^2``, as the emulator's fan raster.
    """

    bounds: Bounds
    resolution: float
    xs: FloatArray
    ys: FloatArray
    points: FloatArray

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)``: reshape a per-point column to an image with ``.reshape(grid.shape)``."""
        return len(self.ys), len(self.xs)


def eval_grid(bounds: Bounds = ENVIRONMENT, resolution: float = 0.5) -> EvalGrid:
    """The grid over ``bounds`` [m] at ``resolution`` [m], edges included."""
    pts = candidate_grid(bounds, resolution)
    xs = np.unique(pts[:, 0])
    ys = np.unique(pts[:, 1])
    return EvalGrid(bounds, float(resolution), xs, ys, pts)


def truth_on_grid(wind_file: Path, grid: EvalGrid) -> FloatArray:
    """The emulator's mean wind field ``(a_x, a_y)`` [m/s^2] at the grid points (M, 2).

    The true field comes from the emulator's wind model (``sim_autopilot.wind``): only the
    composition root may look at it, the companion core never does.
    """
    from sim_autopilot.wind import evaluate_on_grid, load_wind

    AX, AY = evaluate_on_grid(load_wind(wind_file), grid.xs, grid.ys)
    return np.column_stack([AX.ravel(), AY.ravel()])


def truth_at(wind_file: Path, xy: FloatArray) -> FloatArray:
    """The emulator's mean wind field ``(a_x, a_y)`` [m/s^2] at the points ``xy`` (N, 2) [m]
    (:func:`truth_on_grid`'s model, at the samples' positions)."""
    from sim_autopilot.wind import load_wind

    wind = load_wind(wind_file)
    return np.array([wind.acc(float(x), float(y)) for x, y in xy], dtype=np.float64).reshape(-1, 2)


def sample_error(samples: DisturbanceSamples, wind_file: Path) -> dict[str, dict[str, float]]:
    """How the samples differ from the true field at their positions, per output: bias, sd
    [m/s^2] and lag-1 autocorrelation (:func:`companion.gp.calibration.error_statistics`)."""
    stats = error_statistics(samples.t, samples.d - truth_at(wind_file, samples.xy))
    return {name: {key: float(v[o]) for key, v in stats.items()} for o, name in enumerate(OUTPUTS)}


def emulator_wind_file(emulator: Path | None, wind: Path | None) -> Path:
    """The wind file the bundled emulator flies in: ``wind`` or the emulator file's own."""
    if wind is not None:
        return wind
    from companion.embedded import default_emulator
    from sim_autopilot.config import load_emulator

    return Path(load_emulator(emulator or default_emulator()).wind.file)


# -- metrics --------------------------------------------------------------------------------------


def map_metrics(
    mean: FloatArray, var: FloatArray, truth: FloatArray | None = None
) -> dict[str, Any]:
    """Uncertainty (and, with ``truth``, accuracy) of a map on the grid (module docstring).

    ``mean``, ``var`` (M, 2) the GP's prediction (latent variance) and ``truth`` (M, 2) the
    true field, all [m/s^2] or [(m/s^2)^2]. MSE in (m/s^2)^2, 2 sigma in m/s^2.
    """
    two_sigma = 2.0 * np.sqrt(np.maximum(var, 0.0))
    out: dict[str, Any] = {
        "mean_unc_2sigma": float(two_sigma.mean()),
        "max_unc_2sigma": float(two_sigma.max()),
        "unc_2sigma": {
            name: {"mean": float(two_sigma[:, o].mean()), "max": float(two_sigma[:, o].max())}
            for o, name in enumerate(OUTPUTS)
        },
    }
    if truth is None:
        return out
    err = mean - truth
    within = np.abs(err) <= two_sigma
    out["mse"] = float(np.mean(err**2))
    for o, name in enumerate(OUTPUTS):
        out[f"mse_{name}"] = float(np.mean(err[:, o] ** 2))
    out["coverage_2sigma"] = {
        **{name: float(within[:, o].mean()) for o, name in enumerate(OUTPUTS)},
        "both": float(within.all(axis=1).mean()),
    }
    return out


COVERAGE_GOAL: Final = (0.93, 0.97)
"""The 2-sigma grid coverage the project aims at (issue 14), per output."""
CALIBRATED_DRAWS: Final = 2000
"""Truths drawn from the map's posterior for :func:`coverage_if_calibrated_summary`."""


def coverage_if_calibrated_summary(
    gp: GPMap, points: FloatArray, measured: dict[str, float] | None = None, seed: int = 0
) -> dict[str, dict[str, Any]]:
    """Per output, the grid coverage a calibrated map would show (module docstring): median,
    2.5-97.5 % interval, and the share of calibrated draws inside :data:`COVERAGE_GOAL`; with
    the ``measured`` coverages, whether each lies inside the interval (``consistent``)."""
    out: dict[str, dict[str, Any]] = {}
    for o, name in enumerate(OUTPUTS):
        c = coverage_if_calibrated(gp.latent_covariance(points, o), CALIBRATED_DRAWS, seed + o)
        lo, med, hi = np.quantile(c, [0.025, 0.5, 0.975])
        entry: dict[str, Any] = {
            "median": float(med),
            "interval_95": [float(lo), float(hi)],
            "share_in_goal": float(np.mean((c >= COVERAGE_GOAL[0]) & (c <= COVERAGE_GOAL[1]))),
        }
        if measured is not None:
            entry["consistent"] = bool(lo <= measured[name] <= hi)
        out[name] = entry
    return out


def prediction_time_s(gp: GPMap, points: FloatArray, repeats: int = PREDICT_REPEATS) -> float:
    """Median wall time [s] of one whole-grid prediction (mean and variance) with the map."""
    gp.predict(points)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        gp.predict(points)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def hyperparameters(gp: GPMap) -> dict[str, Any]:
    """Length scales [m], output variances [(m/s^2)^2] and noise variances per output."""
    return {
        "lengthscales": {n: gp.lengthscale[o].tolist() for o, n in enumerate(OUTPUTS)},
        "outputscale": {n: float(gp.outputscale[o]) for o, n in enumerate(OUTPUTS)},
        "noise": {n: float(gp.noise[o]) for o, n in enumerate(OUTPUTS)},
    }


# -- data -----------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class LogSegment:
    """A piece of one flight used for training: its log rows and where it came from."""

    source: str
    log: FlightLog
    t_start: float
    t_end: float


def offboard_segments(rec: Recording) -> list[tuple[float, float]]:
    """Time spans [s] of the recording flown in OFFBOARD, trimmed (module docstring)."""
    states = rec.topic("/state")
    spans: list[tuple[float, float]] = []
    start: float | None = None
    last = math.nan
    for m in states:
        t = float(m.data["t"])
        if m.data.get("mode") == "OFFBOARD":
            if start is None:
                start = t
            last = t
        elif start is not None:
            spans.append((start, last))
            start = None
    if start is not None:
        spans.append((start, last))
    out = []
    for a, b in spans:
        a, b = a + SEGMENT_START_TRIM_S, b - SEGMENT_END_TRIM_S
        if b - a >= MIN_SEGMENT_S:
            out.append((a, b))
    return out


def load_segments(paths: Sequence[Path]) -> list[LogSegment]:
    """The training segments of MCAP (offboard parts) and CSV (whole) flight logs."""
    segments: list[LogSegment] = []
    for p in paths:
        if not p.exists():
            raise TrainModeError(f"{p}: no such flight log")
        if p.suffix.lower() == ".csv":
            flog = FlightLog.from_csv(p)
            segments.append(LogSegment(str(p), flog, float(flog.t[0]), float(flog.t[-1])))
            continue
        rec = read_recording(p)
        flog = rec.flight_log()
        if not rec.topic("/state"):  # the emulator's truth recording: rows as they are
            segments.append(LogSegment(str(p), flog, float(flog.t[0]), float(flog.t[-1])))
            continue
        spans = offboard_segments(rec)
        if not spans:
            log.warning("%s: no OFFBOARD segment of %.1f s or more: not used", p, MIN_SEGMENT_S)
        for a, b in spans:
            try:
                segments.append(LogSegment(str(p), flog.between(a, b), a, b))
            except FlightLogError as exc:
                log.warning("%s: segment [%.2f, %.2f] s skipped: %s", p, a, b, exc)
    if not segments:
        raise TrainModeError(f"no offboard flight data in {[str(p) for p in paths]}")
    return segments


def segment_samples(
    segments: Sequence[LogSegment], vehicle: VehicleParams, command_delay_s: float | None = None
) -> DisturbanceSamples:
    """Disturbance samples of all segments, concatenated (4 Hz; module docstring).

    ``command_delay_s`` None: the vehicle's identified attitude delay.
    """
    model = NominalModel.from_vehicle(vehicle)
    delay = vehicle.attitude.delay if command_delay_s is None else command_delay_s
    out: DisturbanceSamples | None = None
    for seg in segments:
        try:
            s = disturbance_samples(seg.log, model, vehicle.thrust, command_delay_s=delay)
        except DisturbanceError as exc:
            log.warning(
                "%s [%.1f, %.1f] s: no samples (%s)", seg.source, seg.t_start, seg.t_end, exc
            )
            continue
        out = s if out is None else out.concat(s)
    if out is None:
        raise TrainModeError("the logs give no airborne disturbance samples")
    return out


# -- training -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FittedMap:
    """A trained sparse map: exported (``gp``), its report, and the GPyTorch model."""

    gp: GPMap
    report: TrainReport
    trained: TrainedSVGP
    calibration: Calibration | None = None
    calibration_time_s: float = 0.0
    uncertainty: Uncertainty = "scaled"
    residual_lag1: FloatArray | None = None
    config: SVGPConfig | None = None

    def calibration_summary(self) -> dict[str, Any]:
        """The noise and the held-out calibration as JSON-ready values (``variance_scale`` is
        the held-out fit; applied to the map only when ``uncertainty`` is ``scaled``)."""
        c = self.calibration
        if c is None:
            return {"calibrated": False}
        trained = None if self.config is None else self.config.fixed_noise
        return {
            "calibrated": True,
            "uncertainty": self.uncertainty,
            "noise": dict(zip(OUTPUTS, c.noise.tolist(), strict=True)),
            "noise_trained": None if trained is None else dict(zip(OUTPUTS, trained, strict=True)),
            "residual_lag1": None
            if self.residual_lag1 is None
            else dict(zip(OUTPUTS, self.residual_lag1.tolist(), strict=True)),
            "variance_scale": dict(zip(OUTPUTS, c.variance_scale.tolist(), strict=True)),
            "variance_scale_applied": self.uncertainty == "scaled",
            "heldout_coverage_2sigma_raw": dict(zip(OUTPUTS, c.heldout_raw.tolist(), strict=True)),
            "heldout_coverage_2sigma": dict(zip(OUTPUTS, c.heldout.tolist(), strict=True)),
            "folds": c.folds,
            "time_s": self.calibration_time_s,
        }


def load_training_backend() -> None:
    """Import torch and GPyTorch now (seconds), e.g. before a flight that trains in the air."""
    import companion.gp.export
    import companion.gp.svgp  # noqa: F401


def check_uncertainty(value: str, error: type[CompanionError] = TrainModeError) -> None:
    """Raise ``error`` naming ``value`` unless it is one of :data:`UNCERTAINTIES`."""
    if value not in UNCERTAINTIES:
        raise error(f"uncertainty = {value!r}: allowed values are {list(UNCERTAINTIES)}")


def fit_map(
    samples: DisturbanceSamples,
    kernel: Kernel = DEFAULT_KERNEL,
    *,
    seed: int = 0,
    iterations: int | None = None,
    meta: dict[str, Any] | None = None,
    calibrate: bool = True,
    uncertainty: Uncertainty = DEFAULT_UNCERTAINTY,
) -> FittedMap:
    """Train the two-output SVGP (thesis defaults) on ``samples`` and export it.

    ``iterations``: the exploration iterations that produced the data (batch size
    ``10 x iterations``); None estimates it from the data size (:mod:`companion.gp.svgp`).
    With ``calibrate`` (:mod:`companion.gp.calibration`) the noise is the first-difference
    estimate of the samples, fixed, and the blocked 5-fold cross-validation (five more
    trainings) either scales the latent variance (``uncertainty="scaled"``) or, with the noise
    inflated for the samples' correlation (``"correlated"``: one more training), only checks
    it; without it the noise is learnt, as the thesis.
    """
    from companion.gp.export import to_gp_map
    from companion.gp.svgp import SVGPConfig, train_svgp

    check_uncertainty(uncertainty)
    if not calibrate:
        cfg = SVGPConfig(kernel=kernel, iterations=iterations)
        trained = train_svgp(samples.xy, samples.d, cfg, seed=seed)
        return FittedMap(to_gp_map(trained, meta), trained.report, trained)
    noise = difference_noise(samples.t, samples.d)

    def config(nz: FloatArray) -> SVGPConfig:
        return SVGPConfig(
            kernel=kernel, iterations=iterations, fixed_noise=(float(nz[0]), float(nz[1]))
        )

    cfg = config(noise)
    trained = train_svgp(samples.xy, samples.d, cfg, seed=seed)
    lag1: FloatArray | None = None
    if uncertainty == "correlated":
        mean, _ = to_gp_map(trained).predict(samples.xy)
        lag1 = error_statistics(samples.t, samples.d - mean)["lag1"]
        cfg = config(correlated_noise(noise, lag1))
        trained = train_svgp(samples.xy, samples.d, cfg, seed=seed)
    t0 = time.perf_counter()
    cal = cross_validate(  # the band of a new measurement has the samples' own noise
        samples.xy,
        samples.d,
        noise,
        lambda xy, d, s: to_gp_map(train_svgp(xy, d, cfg, seed=s)),
        seed=seed,
    )
    gp = to_gp_map(trained, meta)
    if uncertainty == "scaled":
        gp = gp.with_variance_scale(cal.variance_scale)
    return FittedMap(
        gp, trained.report, trained, cal, time.perf_counter() - t0, uncertainty, lag1, cfg
    )


def fit_exact(
    samples: DisturbanceSamples, kernel: Kernel = DEFAULT_KERNEL, *, seed: int = 0
) -> TrainedExactGP:
    """The full GP on the same samples (comparison only; it is not exported)."""
    from companion.gp.svgp import ExactGPConfig, train_exact_gp

    return train_exact_gp(samples.xy, samples.d, ExactGPConfig(kernel=kernel), seed=seed)


def torch_prediction(
    trained: TrainedSVGP | TrainedExactGP, points: FloatArray, repeats: int = 3
) -> tuple[FloatArray, FloatArray, float]:
    """GPyTorch's prediction on ``points``: mean, latent variance, median wall time [s]."""
    from companion.gp.svgp import predict_torch

    times = []
    mean = var = np.zeros((0, 2))
    for _ in range(repeats):
        t0 = time.perf_counter()
        mean, var = predict_torch(trained, points)
        times.append(time.perf_counter() - t0)
    return mean, var, statistics.median(times)


def exact_comparison(
    samples: DisturbanceSamples,
    grid: EvalGrid,
    truth: FloatArray | None,
    kernel: Kernel = DEFAULT_KERNEL,
    *,
    seed: int = 0,
) -> dict[str, Any]:
    """Train the full GP and report it like the sparse one (thesis Table 2-2)."""
    exact = fit_exact(samples, kernel, seed=seed)
    mean, var, t_pred = torch_prediction(exact, grid.points, repeats=1)
    model = exact.model
    ls = model.covar_module.base_kernel.lengthscale.detach().cpu().numpy().reshape(2, 2)
    os_ = model.covar_module.outputscale.detach().cpu().numpy().reshape(2)
    return {
        "train_time_s": exact.report.train_time_s,
        "train_steps": exact.report.steps,
        "predict_time_s": t_pred,
        "lengthscales": {n: ls[o].tolist() for o, n in enumerate(OUTPUTS)},
        "outputscale": {n: float(os_[o]) for o, n in enumerate(OUTPUTS)},
        **map_metrics(mean, var, truth),
    }


# -- the mode -------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class TrainOptions:
    """What to train on, how, and where to put it."""

    vehicle: VehicleParams
    data: tuple[Path, ...]
    model: Path
    kernel: str = DEFAULT_KERNEL_NAME
    exact: bool = False
    truth_wind: Path | None = None
    out: Path | None = None
    seed: int = 0
    iterations: int | None = None
    command_delay_s: float | None = None
    uncertainty: Uncertainty = DEFAULT_UNCERTAINTY
    bounds: Bounds = ENVIRONMENT
    resolution: float = 0.5

    def __post_init__(self) -> None:
        if self.kernel not in KERNELS:
            raise TrainModeError(f"kernel = {self.kernel!r}: allowed values are {list(KERNELS)}")
        if not self.data:
            raise TrainModeError("no --data flight logs given")
        check_uncertainty(self.uncertainty)


def run_train(opts: TrainOptions) -> dict[str, Any]:
    """Train, save, evaluate (and draw, with ``out``); returns the machine-readable results."""
    wall0 = time.monotonic()
    kernel: Kernel = KERNELS[opts.kernel]  # type: ignore[assignment]
    segments = load_segments(opts.data)
    samples = segment_samples(segments, opts.vehicle, opts.command_delay_s)
    grid = eval_grid(opts.bounds, opts.resolution)
    truth = truth_on_grid(opts.truth_wind, grid) if opts.truth_wind is not None else None
    fitted = fit_map(
        samples,
        kernel,
        seed=opts.seed,
        iterations=opts.iterations,
        meta={"data": [str(p) for p in opts.data], "kernel_cli": opts.kernel},
        uncertainty=opts.uncertainty,
    )
    gp = fitted.gp
    opts.model.parent.mkdir(parents=True, exist_ok=True)
    model_path = gp.save(opts.model)
    mean, var = gp.predict(grid.points)
    metrics = map_metrics(mean, var, truth)
    metrics["coverage_2sigma_if_calibrated"] = coverage_if_calibrated_summary(
        gp, grid.points, metrics.get("coverage_2sigma"), seed=opts.seed
    )
    results: dict[str, Any] = {
        "mode": "train",
        "data": [str(p) for p in opts.data],
        "segments": [
            {"source": s.source, "t_start_s": s.t_start, "t_end_s": s.t_end} for s in segments
        ],
        "samples": len(samples),
        "kernel": opts.kernel,
        "seed": opts.seed,
        "model": str(model_path),
        "truth_wind": str(opts.truth_wind) if opts.truth_wind else None,
        "grid": {
            "bounds": list(grid.bounds),
            "resolution": grid.resolution,
            "points": len(grid.points),
        },
        "train_time_s": fitted.report.train_time_s,
        "train_cpu_s": fitted.report.train_cpu_s,
        "train_steps": fitted.report.steps,
        "batch_size": fitted.report.batch_size,
        "calibration": fitted.calibration_summary(),
        "predict_time_s": prediction_time_s(gp, grid.points),
        **hyperparameters(gp),
        **metrics,
    }
    if opts.truth_wind is not None:
        results["sample_error"] = sample_error(samples, opts.truth_wind)
    if opts.exact:
        results["exact"] = exact_comparison(samples, grid, truth, kernel, seed=opts.seed)
    if opts.out is not None:
        from companion.modes import wind_figures

        paths = [s.log for s in segments]
        figs = wind_figures.write_map_figures(
            opts.out,
            grid,
            mean,
            var,
            truth=truth,
            flown=[np.column_stack([p.column("x"), p.column("y")]) for p in paths],
            samples=samples.xy,
            title=f"train ({opts.kernel}, {len(samples)} samples)",
        )
        results["figures"] = [str(f) for f in figs]
    results["wall_time_s"] = time.monotonic() - wall0
    return results
