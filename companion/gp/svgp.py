"""Training the disturbance map with GPyTorch (thesis section 2-3): SVGP, and an exact GP.

This module and :mod:`companion.gp.export` are the only ones that import torch / gpytorch; the
flight path never imports them (it loads the exported arrays, :class:`companion.gp.model.GPMap`).

Model (one per output ``d_vx``, ``d_vy``, the two independent, thesis eq. 2-9)::

    f ~ GP(c, s^2 k(x, x')),  y = f + eps,  eps ~ N(0, sigma_n^2)

on inputs ``(x, y)`` [m] (not normalised: length scales are in metres), ``k`` the SE kernel
with ARD length scales (``"rbf"``, the thesis' choice) or Matern nu = 1.5 (``"matern15"``),
``c`` a constant mean. The sparse model: 30 inducing points initialised by k-means on the
inputs and learnt, a Cholesky variational distribution, the whitened
``VariationalStrategy``, trained by Adam on the ELBO (``VariationalELBO``) over minibatches.

The two outputs are one GPyTorch model with ``batch_shape = [2]``: every parameter (kernel,
likelihood, inducing points, variational mean and covariance) has a separate entry per output,
the loss is the sum of the two ELBOs, and Adam is element-wise, so this is exactly two
independent SVGPs trained on the same minibatch sequence, at half the Python overhead.

Training defaults (thesis section 2-3-2): 20 epochs; batch size "10 x the iteration count",
read as 10 times the number of exploration (active-learning) iterations that produced the
data. When that count is not given it is estimated as ``round(n / 300)`` (at least 1): the
thesis collected about 300 samples per iteration (1196 in 4), so the rule keeps about 30
minibatches per epoch, i.e. about 600 Adam steps in 20 epochs, whatever the data size.
The minibatch is enlarged where the rule would make more than ``max_steps`` (300) Adam steps
in all (``ceil(epochs N / max_steps)``): the structured and lemniscate baselines fly one
"iteration" of 400-600 samples, which the rule cut into 40-60 minibatches (1000 steps, 4-6 s);
300 steps is what the rule gives an active-learning map of 300 samples in 2 iterations.
Adam ``lr = 0.05``. Hyperparameters start from the data: length scales ``3 m`` (the thesis
learnt 2.4-4.7 m), output scale ``var(y)``, noise ``0.1 var(y)``, mean ``mean(y)``.

Computation is float64 by default: on this CPU it is faster than float32 for these sizes
(gpytorch does its Cholesky factorisations in float64 anyway) and it makes the export agree with
GPyTorch to ~1e-12. Threads: ``torch.set_num_threads(1)`` during training by default (the
matrices are 30x30 and 30x40; a second thread costs more in synchronisation than it gains,
measured 2x slower); the previous value and the global RNG state are restored afterwards.
Randomness (minibatch order, the variational initialisation) comes from
``torch.manual_seed(seed)`` inside ``torch.random.fork_rng``; the k-means initialisation from
``np.random.default_rng(seed)``. Same seed, same model.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Any, Literal

import gpytorch
import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from scipy.cluster.vq import kmeans2

from companion.errors import CompanionError
from companion.gp.model import KERNELS, Kernel

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
DType = Literal["float64", "float32"]

N_OUT = 2
SAMPLES_PER_ITERATION = 300
"""Samples one exploration iteration gives in the thesis (1196 in 4): estimates the count."""


class GPTrainingError(CompanionError, ValueError):
    """Training data or configuration is unusable (shapes, too few samples, bad value)."""


@dataclass(frozen=True, slots=True)
class SVGPConfig:
    """Sparse variational GP training settings (defaults: thesis section 2-3).

    ``batch_size`` None means ``10 * iterations`` (``iterations`` None: estimated from the
    data size, module docstring), enlarged to keep at most ``max_steps`` Adam steps (None: no
    bound). ``fixed_noise`` (2,) [(m/s^2)^2]: the likelihood noise, not learnt (None: learnt).
    ``jitter`` is the diagonal added to ``K_zz`` (gpytorch's float32 default, also used in
    float64: robust when inducing points crowd); it is exported.
    """

    n_inducing: int = 30
    kernel: Kernel = "rbf"
    epochs: int = 20
    batch_size: int | None = None
    iterations: int | None = None
    lr: float = 0.05
    jitter: float = 1e-4
    lengthscale_init: float = 3.0
    noise_init_fraction: float = 0.1
    inducing_init: Literal["kmeans", "subset"] = "kmeans"
    learn_inducing_locations: bool = True
    dtype: DType = "float64"
    num_threads: int = 1
    fixed_noise: tuple[float, float] | None = None
    max_steps: int | None = 300

    def __post_init__(self) -> None:
        if self.kernel not in KERNELS:
            raise GPTrainingError(f"kernel = {self.kernel!r}: allowed values are {list(KERNELS)}")
        if self.fixed_noise is not None and not (
            len(self.fixed_noise) == N_OUT
            and all(math.isfinite(v) and v > 0 for v in self.fixed_noise)
        ):
            raise GPTrainingError(
                f"fixed_noise = {self.fixed_noise!r}: two positive variances [(m/s^2)^2] or None"
            )
        if self.inducing_init not in ("kmeans", "subset"):
            raise GPTrainingError(
                f"inducing_init = {self.inducing_init!r}: allowed values are ['kmeans', 'subset']"
            )
        if self.dtype not in ("float64", "float32"):
            raise GPTrainingError(
                f"dtype = {self.dtype!r}: allowed values are ['float64', 'float32']"
            )
        for name in ("n_inducing", "epochs", "num_threads"):
            if getattr(self, name) < 1:
                raise GPTrainingError(f"{name} = {getattr(self, name)!r}: must be >= 1")
        for name in ("batch_size", "iterations", "max_steps"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise GPTrainingError(f"{name} = {v!r}: must be >= 1 or None")
        for name in ("lr", "jitter", "lengthscale_init", "noise_init_fraction"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise GPTrainingError(f"{name} = {v!r}: must be a positive number")

    def resolved_batch_size(self, n_samples: int) -> int:
        """The minibatch size for ``n_samples``: ``batch_size`` or ``10 x iterations``."""
        if self.batch_size is not None:
            return min(self.batch_size, n_samples)
        it = self.iterations or max(1, round(n_samples / SAMPLES_PER_ITERATION))
        batch = 10 * it
        if self.max_steps is not None:
            batch = max(batch, math.ceil(self.epochs * n_samples / self.max_steps))
        return min(batch, n_samples)


@dataclass(frozen=True, slots=True)
class ExactGPConfig:
    """Exact GP (comparison, thesis Table 2-2): Adam on the exact marginal likelihood.

    One step costs O(n^3) (Cholesky of n x n and its backward: about 0.8 s for n = 1200 on one
    thread here, 0.44 s on two when the machine is otherwise idle), so the default is 50 steps
    from the data-based initial values. One thread by default: on a shared 2-core machine the
    second OpenMP thread spin-waits and small problems run 10x slower.
    """

    kernel: Kernel = "rbf"
    iterations: int = 50
    lr: float = 0.1
    lengthscale_init: float = 3.0
    noise_init_fraction: float = 0.1
    dtype: DType = "float64"
    num_threads: int = 1

    def __post_init__(self) -> None:
        if self.kernel not in KERNELS:
            raise GPTrainingError(f"kernel = {self.kernel!r}: allowed values are {list(KERNELS)}")
        if self.iterations < 1 or self.num_threads < 1:
            raise GPTrainingError(
                f"iterations = {self.iterations!r}, num_threads = {self.num_threads!r}: "
                "must be >= 1"
            )


@dataclass(frozen=True, slots=True)
class TrainReport:
    """What training did: samples, minibatch size, optimiser steps, wall time [s], final loss,
    and the CPU time [s] of the training thread (``time.thread_time``: on a shared machine the
    wall time also counts the other jobs)."""

    n_samples: int
    batch_size: int
    steps: int
    train_time_s: float
    final_loss: float
    seed: int
    config: dict[str, Any]
    train_cpu_s: float = math.nan


@dataclass
class TrainedSVGP:
    """A trained two-output SVGP (torch objects, eval mode) and its training report."""

    model: DisturbanceSVGP
    likelihood: gpytorch.likelihoods.GaussianLikelihood
    report: TrainReport
    kernel: Kernel


@dataclass
class TrainedExactGP:
    """A trained two-output exact GP (torch objects, eval mode) and its training report."""

    model: DisturbanceExactGP
    likelihood: gpytorch.likelihoods.GaussianLikelihood
    report: TrainReport
    kernel: Kernel


def _torch_dtype(name: DType) -> torch.dtype:
    return torch.float64 if name == "float64" else torch.float32


def _base_kernel(kernel: Kernel, batch: torch.Size) -> gpytorch.kernels.Kernel:
    if kernel == "rbf":
        return gpytorch.kernels.RBFKernel(ard_num_dims=2, batch_shape=batch)
    return gpytorch.kernels.MaternKernel(nu=1.5, ard_num_dims=2, batch_shape=batch)


class DisturbanceSVGP(gpytorch.models.ApproximateGP):  # type: ignore[misc]
    """Two independent SVGPs (``batch_shape = [2]``) on inputs (x, y) [m]."""

    def __init__(self, inducing: torch.Tensor, kernel: Kernel, jitter: float, learn: bool) -> None:
        batch = torch.Size([N_OUT])
        n_ind = inducing.shape[-2]
        q_u = gpytorch.variational.CholeskyVariationalDistribution(n_ind, batch_shape=batch)
        strategy = gpytorch.variational.VariationalStrategy(
            self, inducing, q_u, learn_inducing_locations=learn, jitter_val=jitter
        )
        super().__init__(strategy)
        self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            _base_kernel(kernel, batch), batch_shape=batch
        )

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


class DisturbanceExactGP(gpytorch.models.ExactGP):  # type: ignore[misc]
    """Two independent exact GPs (``batch_shape = [2]``) on inputs (x, y) [m]."""

    def __init__(
        self,
        x: torch.Tensor,
        y: torch.Tensor,
        likelihood: gpytorch.likelihoods.GaussianLikelihood,
        kernel: Kernel,
    ) -> None:
        super().__init__(x, y, likelihood)
        batch = torch.Size([N_OUT])
        self.mean_module = gpytorch.means.ConstantMean(batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(
            _base_kernel(kernel, batch), batch_shape=batch
        )

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


def check_data(xy: ArrayLike, d: ArrayLike, min_samples: int = 2) -> tuple[FloatArray, FloatArray]:
    """Inputs (N, 2) [m] and targets (N, 2) [m/s^2] as float64, finite, N >= ``min_samples``."""
    X = np.asarray(xy, dtype=np.float64)
    Y = np.asarray(d, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 2 or Y.shape != X.shape:
        raise GPTrainingError(f"xy {X.shape}, d {Y.shape}: expected (N, 2) and (N, 2)")
    if X.shape[0] < min_samples:
        raise GPTrainingError(f"{X.shape[0]} samples: need at least {min_samples}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise GPTrainingError("xy and d must be finite")
    return X, Y


def initial_inducing_points(
    xy: FloatArray, n_inducing: int, method: Literal["kmeans", "subset"], seed: int
) -> FloatArray:
    """``n_inducing`` points (n, 2) [m]: k-means centres of the inputs or a random subset.

    With fewer distinct inputs than ``n_inducing`` the points are jittered copies (1 cm).
    """
    rng = np.random.default_rng(seed)
    n = xy.shape[0]
    if n < n_inducing:
        idx = rng.choice(n, n_inducing, replace=True)
        return xy[idx] + 0.01 * rng.standard_normal((n_inducing, 2))
    if method == "subset":
        return xy[rng.choice(n, n_inducing, replace=False)].copy()
    init = xy[rng.choice(n, n_inducing, replace=False)]
    centres, labels = kmeans2(xy, init, iter=20, minit="matrix", seed=rng)
    empty = np.setdiff1d(np.arange(n_inducing), labels)
    if empty.size:  # an empty cluster keeps its start, which is a data point
        centres[empty] = init[empty]
    out: FloatArray = np.asarray(centres, dtype=np.float64)
    return out


@contextlib.contextmanager
def _torch_session(seed: int, num_threads: int) -> Iterator[None]:
    """Seeded torch RNG and thread count for one training run; both restored afterwards."""
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            yield
    finally:
        torch.set_num_threads(prev_threads)


def _seed_int(seed: int | np.random.Generator) -> int:
    if isinstance(seed, np.random.Generator):
        return int(seed.integers(0, 2**31 - 1))
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise GPTrainingError(f"seed = {seed!r}: expected a non-negative int or a Generator")
    return seed


def _init_hypers(
    model: DisturbanceSVGP | DisturbanceExactGP,
    likelihood: gpytorch.likelihoods.GaussianLikelihood,
    Y: FloatArray,
    lengthscale: float,
    noise_fraction: float,
) -> None:
    var = np.maximum(Y.var(axis=0), 1e-2)
    model.covar_module.outputscale = torch.as_tensor(var)
    model.covar_module.base_kernel.lengthscale = torch.full((N_OUT, 1, 2), lengthscale)
    model.mean_module.constant = torch.as_tensor(Y.mean(axis=0))
    likelihood.noise = torch.as_tensor(np.maximum(noise_fraction * var, 2e-4)).reshape(N_OUT, 1)


def train_svgp(
    xy: ArrayLike,
    d: ArrayLike,
    config: SVGPConfig | None = None,
    *,
    seed: int | np.random.Generator = 0,
) -> TrainedSVGP:
    """Train the two-output SVGP on inputs ``xy`` (N, 2) [m], targets ``d`` (N, 2) [m/s^2].

    Returns the model in eval mode with its :class:`TrainReport` (``train_time_s`` is the wall
    time of the optimisation loop alone, after model construction).
    """
    cfg = config or SVGPConfig()
    X, Y = check_data(xy, d)
    s = _seed_int(seed)
    n = X.shape[0]
    dtype = _torch_dtype(cfg.dtype)
    batch = cfg.resolved_batch_size(n)
    Z0 = initial_inducing_points(X, cfg.n_inducing, cfg.inducing_init, s)
    with _torch_session(s, cfg.num_threads):
        Xt = torch.as_tensor(X, dtype=dtype)
        Yt = torch.as_tensor(Y.T.copy(), dtype=dtype)  # (2, N)
        Zt = torch.as_tensor(Z0, dtype=dtype).unsqueeze(0).repeat(N_OUT, 1, 1)
        model = DisturbanceSVGP(Zt, cfg.kernel, cfg.jitter, cfg.learn_inducing_locations)
        likelihood = gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([N_OUT]))
        _init_hypers(model, likelihood, Y, cfg.lengthscale_init, cfg.noise_init_fraction)
        model = model.to(dtype)
        likelihood = likelihood.to(dtype)
        model.train()
        likelihood.train()
        params = list(model.parameters())
        if cfg.fixed_noise is None:
            params += list(likelihood.parameters())
        else:  # the noise measured from the data, not learnt (it would absorb the misfit)
            likelihood.noise = torch.as_tensor(cfg.fixed_noise, dtype=dtype).reshape(N_OUT, 1)
        optimiser = torch.optim.Adam(params, lr=cfg.lr)
        elbo = gpytorch.mlls.VariationalELBO(likelihood, model, num_data=n)
        steps = 0
        loss_value = math.nan
        t0, c0 = time.perf_counter(), time.thread_time()
        with (
            gpytorch.settings.lazily_evaluate_kernels(False),
            gpytorch.settings.debug(False),
        ):
            for _ in range(cfg.epochs):
                perm = torch.randperm(n)
                for i in range(0, n, batch):
                    idx = perm[i : i + batch]
                    optimiser.zero_grad()
                    loss = -elbo(model(Xt[idx]), Yt[:, idx]).sum()
                    loss.backward()
                    optimiser.step()
                    steps += 1
                loss_value = float(loss.detach())
        elapsed, cpu = time.perf_counter() - t0, time.thread_time() - c0
        model.eval()
        likelihood.eval()
    report = TrainReport(n, batch, steps, elapsed, loss_value, s, asdict(cfg), cpu)
    log.info("SVGP trained on %d samples: %d steps of %d in %.2f s", n, steps, batch, elapsed)
    return TrainedSVGP(model, likelihood, report, cfg.kernel)


def train_exact_gp(
    xy: ArrayLike,
    d: ArrayLike,
    config: ExactGPConfig | None = None,
    *,
    seed: int | np.random.Generator = 0,
) -> TrainedExactGP:
    """Train the two-output exact GP (Cholesky, no CG) on ``xy`` (N, 2), ``d`` (N, 2)."""
    cfg = config or ExactGPConfig()
    X, Y = check_data(xy, d)
    s = _seed_int(seed)
    n = X.shape[0]
    dtype = _torch_dtype(cfg.dtype)
    with _torch_session(s, cfg.num_threads):
        Xt = torch.as_tensor(X, dtype=dtype).unsqueeze(0).repeat(N_OUT, 1, 1)
        Yt = torch.as_tensor(Y.T.copy(), dtype=dtype)
        likelihood = gpytorch.likelihoods.GaussianLikelihood(batch_shape=torch.Size([N_OUT]))
        model = DisturbanceExactGP(Xt, Yt, likelihood, cfg.kernel)
        _init_hypers(model, likelihood, Y, cfg.lengthscale_init, cfg.noise_init_fraction)
        model = model.to(dtype)
        likelihood = likelihood.to(dtype)
        model.train()
        likelihood.train()
        optimiser = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(likelihood, model)
        loss_value = math.nan
        t0 = time.perf_counter()
        with gpytorch.settings.max_cholesky_size(100_000):
            for _ in range(cfg.iterations):
                optimiser.zero_grad()
                loss = -mll(model(Xt), Yt).sum()
                loss.backward()
                optimiser.step()
                loss_value = float(loss.detach())
        elapsed = time.perf_counter() - t0
        model.eval()
        likelihood.eval()
    report = TrainReport(n, n, cfg.iterations, elapsed, loss_value, s, asdict(cfg))
    return TrainedExactGP(model, likelihood, report, cfg.kernel)


def predict_torch(
    trained: TrainedSVGP | TrainedExactGP, xy: ArrayLike, *, include_noise: bool = False
) -> tuple[FloatArray, FloatArray]:
    """GPyTorch's own prediction at ``xy`` (M, 2): mean (M, 2), variance (M, 2) (latent f, or
    with the noise). The reference the exported map is tested against."""
    X = np.asarray(xy, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 2:
        raise GPTrainingError(f"xy has shape {X.shape}: expected (M, 2)")
    dtype = next(trained.model.parameters()).dtype
    trained.model.eval()
    trained.likelihood.eval()
    with torch.no_grad(), gpytorch.settings.max_cholesky_size(100_000):
        Xt = torch.as_tensor(X, dtype=dtype)
        if isinstance(trained, TrainedExactGP):
            Xt = Xt.unsqueeze(0).repeat(N_OUT, 1, 1)
        f = trained.model(Xt)
        out = trained.likelihood(f) if include_noise else f
        mean = out.mean.detach().cpu().numpy().T.astype(np.float64)
        var = out.variance.detach().cpu().numpy().T.astype(np.float64)
    return mean, var
