"""The exported GP disturbance map: plain arrays, NumPy prediction, CasADi functions. No torch.

A :class:`GPMap` holds, per output (``d_vx``, ``d_vy``; index 0, 1), the arrays GPyTorch's
whitened SVGP predicts with (``companion.gp.export`` writes them from a trained model)::

    kernel      "rbf":      k(x, x') = s^2 exp(-r^2 / 2)
                "matern15": k(x, x') = s^2 (1 + sqrt(3) r) exp(-sqrt(3) r)
                with r^2 = sum_i (x_i - x'_i)^2 / l_i^2 (ARD length scales l [m])
    Z  (n, 2)   inducing points [m]         m  (n,)    whitened variational mean
    L_S (n, n)  lower Cholesky factor of the whitened variational covariance S = L_S L_S^T
    l (2,), s^2, sigma_n^2 (likelihood noise), c (constant mean), jitter (the model's own)

and predicts, with ``L = chol(K_zz + jitter I)`` (computed here in float64)::

    mean(x) = k(x, Z) L^-T m + c
    var(x)  = q (k(x, x) + jitter - k(x, Z) L^-T (I - S) L^-1 k(Z, x))     (latent f)
            (+ sigma_n^2 with ``include_noise``: the variance of a new measurement)

``q`` (``variance_scale``, per output, 1 for a map straight from GPyTorch) is the calibration
of the latent variance fitted on held-out samples (:mod:`companion.gp.calibration`).

The ``+ jitter`` on ``k(x, x)`` is what GPyTorch itself returns (its ``VariationalStrategy``
adds the jitter to the test covariance too); keeping it makes the export agree with GPyTorch to
rounding. Variances are floored at 1e-10, GPyTorch's float64 ``min_variance``.

CasADi: :func:`casadi_gp_functions` builds the mean, variance and mean-Jacobian functions
*symbolically in the map's arrays*: the GP enters as a parameter vector
(:meth:`GPMap.casadi_params`), so an OCP built once takes any retrained map with the same
number of inducing points and kernel. Parameter layout (:func:`param_layout`), mean block
first so that ``p[:n_mean]`` is all the mean and its Jacobian need::

    for each output o in (0, 1):   l_x, l_y, s^2, c, Z (2n: x_1, y_1, x_2, ...), alpha (n)
    for each output o in (0, 1):   jitter', sigma_n^2, A' (n^2, column-major)

with ``alpha = L^-T m`` and ``A = L^-T (S - I) L^-1`` (symmetric), precomputed in float64; the
calibration is folded into the variance block (``jitter' = (q - 1) s^2 + q jitter``,
``A' = q A``), so the same functions give ``q`` times the latent variance.

File format (:meth:`GPMap.save`): one ``.npz`` (no pickles) with the arrays batched over the
two outputs (``Z`` (2, n, 2), ``m`` (2, n), ``L_S`` (2, n, n), ``lengthscale`` (2, 2),
``outputscale`` (2,), ``noise`` (2,), ``mean_constant`` (2,), optional ``variance_scale``
(2,), ones when absent) and a JSON header stored as UTF-8
bytes under ``header``: format name and version, kernel, jitter, units, the hyperparameters
again for people reading it, and free-form training metadata.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal, NamedTuple

import casadi as ca
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from companion.errors import CompanionError

FloatArray = NDArray[np.float64]
Kernel = Literal["rbf", "matern15"]
KERNELS: Final = ("rbf", "matern15")

FORMAT: Final = "windnav-gp-map"
VERSION: Final = 1
OUTPUTS: Final = ("d_vx", "d_vy")
INPUTS: Final = ("x", "y")
MIN_VARIANCE: Final = 1e-10
"""Variance floor [(m/s^2)^2] (GPyTorch's float64 ``min_variance``)."""
MEAN_CONSTANT_INDEX: Final = 3
"""Where the constant mean ``c`` sits in one output's mean block (layout above)."""
MATERN_EPS: Final = 1e-12
"""Added to r^2 under the square root in the CasADi Matern kernel (finite derivative at 0)."""
_SQRT3: Final = math.sqrt(3.0)
_CHUNK_ROWS: Final = 256
"""Prediction works on blocks of this many points: the (256 x n) @ (n x n) products stay under
OpenBLAS's multithreading threshold for n <= 32, so a busy second core cannot stall them
(measured: the whole 1681-point grid in 0.9 ms in blocks, 1 to 19 ms in one product)."""


class GPMapError(CompanionError, ValueError):
    """A GP map file or array set is malformed; the message names the field and the problem."""


def _kernel_np(kernel: str, r2: FloatArray) -> FloatArray:
    """Unit-variance kernel of squared scaled distances ``r2``."""
    if kernel == "rbf":
        out: FloatArray = np.exp(-0.5 * r2)
        return out
    r = np.sqrt(np.maximum(r2, 0.0))
    out = (1.0 + _SQRT3 * r) * np.exp(-_SQRT3 * r)
    return out


def _scaled_sqdist(a: FloatArray, b: FloatArray, lengthscale: FloatArray) -> FloatArray:
    """``r^2`` (len(a), len(b)) between rows of ``a`` and ``b`` with ARD ``lengthscale``."""
    sa, sb = a / lengthscale, b / lengthscale
    r2 = (sa * sa).sum(axis=1)[:, None] + (sb * sb).sum(axis=1)[None, :] - 2.0 * (sa @ sb.T)
    out: FloatArray = np.maximum(r2, 0.0)
    return out


@dataclass(frozen=True, eq=False)
class GPMap:
    """The two-output GP disturbance map (module docstring). Arrays are float64, read-only.

    Build with :meth:`from_arrays` (validates and precomputes) or :meth:`load`.
    """

    kernel: Kernel
    Z: FloatArray
    m: FloatArray
    L_S: FloatArray
    lengthscale: FloatArray
    outputscale: FloatArray
    noise: FloatArray
    mean_constant: FloatArray
    jitter: float
    meta: Mapping[str, Any] = field(default_factory=dict)
    variance_scale: FloatArray = field(default_factory=lambda: np.ones(2))
    # derived (float64): alpha = L^-T m (2, n); A = L^-T (S - I) L^-1 (2, n, n)
    alpha: FloatArray = field(init=False, repr=False)
    A: FloatArray = field(init=False, repr=False)

    @classmethod
    def from_arrays(
        cls,
        *,
        kernel: str,
        Z: ArrayLike,
        m: ArrayLike,
        L_S: ArrayLike,
        lengthscale: ArrayLike,
        outputscale: ArrayLike,
        noise: ArrayLike,
        mean_constant: ArrayLike,
        jitter: float,
        meta: Mapping[str, Any] | None = None,
        variance_scale: ArrayLike | None = None,
    ) -> GPMap:
        """Validate the arrays (shapes as in the module docstring) and build the map."""
        if kernel not in KERNELS:
            raise GPMapError(f"kernel = {kernel!r}: allowed values are {list(KERNELS)}")
        arr = {
            "Z": Z,
            "m": m,
            "L_S": L_S,
            "lengthscale": lengthscale,
            "outputscale": outputscale,
            "noise": noise,
            "mean_constant": mean_constant,
            "variance_scale": np.ones(2) if variance_scale is None else variance_scale,
        }
        a = {k: np.array(v, dtype=np.float64) for k, v in arr.items()}
        if a["Z"].ndim != 3 or a["Z"].shape[0] != 2 or a["Z"].shape[2] != 2:
            raise GPMapError(f"Z has shape {a['Z'].shape}: expected (2, n, 2)")
        n = a["Z"].shape[1]
        expected = {
            "m": (2, n),
            "L_S": (2, n, n),
            "lengthscale": (2, 2),
            "outputscale": (2,),
            "noise": (2,),
            "mean_constant": (2,),
            "variance_scale": (2,),
        }
        for k, shape in expected.items():
            if a[k].shape != shape:
                raise GPMapError(f"{k} has shape {a[k].shape}: expected {shape} (n = {n})")
        for k, v in a.items():
            if not np.all(np.isfinite(v)):
                raise GPMapError(f"{k}: non-finite values")
        for k in ("lengthscale", "outputscale", "variance_scale"):
            if np.any(a[k] <= 0):
                raise GPMapError(f"{k} = {a[k].tolist()}: must be > 0")
        if np.any(a["noise"] < 0):
            raise GPMapError(f"noise = {a['noise'].tolist()}: must be >= 0")
        if not (math.isfinite(jitter) and jitter >= 0):
            raise GPMapError(f"jitter = {jitter!r}: must be >= 0")
        a["L_S"] = np.tril(a["L_S"])
        for v in a.values():
            v.setflags(write=False)
        gp = cls(
            kernel=kernel,  # type: ignore[arg-type]
            Z=a["Z"],
            m=a["m"],
            L_S=a["L_S"],
            lengthscale=a["lengthscale"],
            outputscale=a["outputscale"],
            noise=a["noise"],
            mean_constant=a["mean_constant"],
            jitter=float(jitter),
            meta=dict(meta or {}),
            variance_scale=a["variance_scale"],
        )
        return gp

    def __post_init__(self) -> None:
        n = self.n_inducing
        alpha = np.empty((2, n))
        A = np.empty((2, n, n))
        eye = np.eye(n)
        for o in range(2):
            Kzz = self._k(o, self.Z[o], self.Z[o]) + self.jitter * eye
            try:
                L = np.linalg.cholesky(Kzz)
            except np.linalg.LinAlgError:
                raise GPMapError(
                    f"output {OUTPUTS[o]}: K_zz + jitter I is not positive definite "
                    f"(jitter = {self.jitter})"
                ) from None
            alpha[o] = scipy.linalg.solve_triangular(L, self.m[o], lower=True, trans="T")
            S = self.L_S[o] @ self.L_S[o].T
            Linv = scipy.linalg.solve_triangular(L, eye, lower=True)
            Ao = Linv.T @ (S - eye) @ Linv
            A[o] = 0.5 * (Ao + Ao.T)
        alpha.setflags(write=False)
        A.setflags(write=False)
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "A", A)

    def with_variance_scale(self, scale: ArrayLike) -> GPMap:
        """The same map with the latent variance scaled by ``scale`` (2,) per output."""
        q = np.array(scale, dtype=np.float64)
        if q.shape != (2,) or not np.all(np.isfinite(q) & (q > 0)):
            raise GPMapError(f"variance_scale = {q.tolist()}: two finite values > 0")
        q.setflags(write=False)
        return dataclasses.replace(self, variance_scale=q)

    # -- properties -------------------------------------------------------------------------

    @property
    def n_inducing(self) -> int:
        """Inducing points per output."""
        return int(self.Z.shape[1])

    # -- prediction (NumPy) -----------------------------------------------------------------

    def _k(self, o: int, a: FloatArray, b: FloatArray) -> FloatArray:
        r2 = _scaled_sqdist(a, b, self.lengthscale[o])
        out: FloatArray = self.outputscale[o] * _kernel_np(self.kernel, r2)
        return out

    def predict(
        self, xy: ArrayLike, *, include_noise: bool = False
    ) -> tuple[FloatArray, FloatArray]:
        """Mean (N, 2) [m/s^2] and variance (N, 2) [(m/s^2)^2] at positions ``xy`` (N, 2) [m].

        Columns are (d_vx, d_vy). The variance is the latent f's, plus the likelihood noise
        with ``include_noise``. A single point (2,) gives shapes (1, 2).
        """
        X = _points(xy)
        mean = np.empty((X.shape[0], 2))
        var = np.empty((X.shape[0], 2))
        for lo in range(0, X.shape[0], _CHUNK_ROWS):
            rows = slice(lo, lo + _CHUNK_ROWS)
            for o in range(2):
                Kxz = self._k(o, X[rows], self.Z[o])
                mean[rows, o] = Kxz @ self.alpha[o] + self.mean_constant[o]
                quad = np.einsum("ij,ij->i", Kxz @ self.A[o], Kxz)
                v = self.variance_scale[o] * (self.outputscale[o] + self.jitter + quad)
                if include_noise:
                    v = v + self.noise[o]
                var[rows, o] = np.maximum(v, MIN_VARIANCE)
        return mean, var

    def latent_covariance(self, xy: ArrayLike, output: int) -> FloatArray:
        """Joint covariance (N, N) [(m/s^2)^2] of the latent f of ``output`` (0: d_vx, 1: d_vy)
        at positions ``xy`` (N, 2) [m]; its diagonal is :meth:`predict`'s variance."""
        if output not in (0, 1):
            raise GPMapError(f"output = {output!r}: allowed values are 0 (d_vx), 1 (d_vy)")
        X = _points(xy)
        Kxz = self._k(output, X, self.Z[output])
        cov = self._k(output, X, X) + Kxz @ self.A[output] @ Kxz.T
        cov = self.variance_scale[output] * (0.5 * (cov + cov.T) + self.jitter * np.eye(len(X)))
        out: FloatArray = cov
        return out

    def predict_mean(self, xy: ArrayLike) -> FloatArray:
        """Mean (N, 2) [m/s^2] only (cheaper: no variance)."""
        X = _points(xy)
        mean = np.empty((X.shape[0], 2))
        for o in range(2):
            mean[:, o] = self._k(o, X, self.Z[o]) @ self.alpha[o] + self.mean_constant[o]
        return mean

    def two_sigma(self, xy: ArrayLike, *, include_noise: bool = False) -> FloatArray:
        """``2 sqrt(var)`` (N, 2) [m/s^2]: the thesis' uncertainty measure, per output."""
        _, var = self.predict(xy, include_noise=include_noise)
        out: FloatArray = 2.0 * np.sqrt(var)
        return out

    # -- CasADi -----------------------------------------------------------------------------

    def casadi_params(self, *, variance: bool = True) -> FloatArray:
        """The parameter vector of :func:`casadi_gp_functions` (layout: module docstring).

        ``variance=False`` gives only the mean block (``p[:n_mean]``), enough for the mean and
        its Jacobian.
        """
        mean_blocks = [
            np.concatenate(
                [
                    self.lengthscale[o],
                    [self.outputscale[o], self.mean_constant[o]],
                    self.Z[o].reshape(-1),  # x_1, y_1, x_2, y_2, ...
                    self.alpha[o],
                ]
            )
            for o in range(2)
        ]
        if not variance:
            return np.concatenate(mean_blocks)
        q = self.variance_scale
        var_blocks = [
            np.concatenate(
                [
                    [(q[o] - 1.0) * self.outputscale[o] + q[o] * self.jitter, self.noise[o]],
                    q[o] * self.A[o].reshape(-1, order="F"),
                ]
            )
            for o in range(2)
        ]
        return np.concatenate(mean_blocks + var_blocks)

    def casadi_functions(self, *, include_noise: bool = False) -> GPFunctions:
        """:func:`casadi_gp_functions` for this map's size and kernel."""
        return casadi_gp_functions(self.n_inducing, self.kernel, include_noise=include_noise)

    # -- files ------------------------------------------------------------------------------

    def header(self) -> dict[str, Any]:
        """The JSON header written with the arrays."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "kernel": self.kernel,
            "n_inducing": self.n_inducing,
            "inputs": list(INPUTS),
            "outputs": list(OUTPUTS),
            "units": {"inputs": "m (ENU)", "outputs": "m/s^2"},
            "input_normalisation": None,
            "jitter": self.jitter,
            "variance_includes_jitter": True,
            "whitened": True,
            "lengthscale": self.lengthscale.tolist(),
            "outputscale": self.outputscale.tolist(),
            "noise": self.noise.tolist(),
            "mean_constant": self.mean_constant.tolist(),
            "variance_scale": self.variance_scale.tolist(),
            "meta": dict(self.meta),
        }

    def save(self, path: str | Path) -> Path:
        """Write the map to ``path`` (``.npz`` appended if missing); returns the path written."""
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_name(p.name + ".npz")
        header = json.dumps(self.header(), indent=2, sort_keys=True).encode("utf-8")
        with p.open("wb") as fh:
            np.savez(
                fh,
                header=np.frombuffer(header, dtype=np.uint8),
                Z=self.Z,
                m=self.m,
                L_S=self.L_S,
                lengthscale=self.lengthscale,
                outputscale=self.outputscale,
                noise=self.noise,
                mean_constant=self.mean_constant,
                variance_scale=self.variance_scale,
            )
        return p

    @classmethod
    def load(cls, path: str | Path) -> GPMap:
        """Read a map written by :meth:`save`; errors name the file and the bad field."""
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as data:
                arrays = {k: np.array(data[k]) for k in data.files}
        except FileNotFoundError:
            raise GPMapError(f"{p}: file not found") from None
        except (OSError, ValueError) as exc:
            raise GPMapError(f"{p}: not a GP map file: {exc}") from None
        try:
            raw = arrays.pop("header")
            header = json.loads(raw.tobytes().decode("utf-8"))
        except (KeyError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise GPMapError(f"{p}: missing or unreadable JSON header ({exc})") from None
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise GPMapError(f"{p}: header format is not {FORMAT!r}")
        if header.get("version") != VERSION:
            raise GPMapError(f"{p}: version {header.get('version')!r}, this code reads {VERSION}")
        need = ("Z", "m", "L_S", "lengthscale", "outputscale", "noise", "mean_constant")
        missing = [k for k in need if k not in arrays]
        if missing:
            raise GPMapError(f"{p}: missing array(s) {missing}")
        try:
            return cls.from_arrays(
                kernel=str(header.get("kernel")),
                jitter=float(header["jitter"]),
                meta=header.get("meta") or {},
                variance_scale=arrays.get("variance_scale"),
                **{k: arrays[k] for k in need},
            )
        except (GPMapError, KeyError, TypeError, ValueError) as exc:
            raise GPMapError(f"{p}: {exc}") from None


def _points(xy: ArrayLike) -> FloatArray:
    X = np.asarray(xy, dtype=np.float64)
    if X.ndim == 1:
        X = X.reshape(1, -1)
    if X.ndim != 2 or X.shape[1] != 2:
        raise GPMapError(f"xy has shape {np.shape(xy)}: expected (N, 2) or (2,)")
    return X


# -- CasADi ---------------------------------------------------------------------------------


class ParamLayout(NamedTuple):
    """Sizes of the CasADi parameter vector for ``n`` inducing points."""

    n_inducing: int
    per_output_mean: int
    per_output_var: int
    n_mean: int
    n_total: int


def param_layout(n_inducing: int) -> ParamLayout:
    """Parameter-vector sizes (module docstring): ``n_mean = 2 (4 + 3n)``, ``+ 2 (2 + n^2)``."""
    if n_inducing < 1:
        raise GPMapError(f"n_inducing = {n_inducing!r}: must be >= 1")
    pm = 4 + 3 * n_inducing
    pv = 2 + n_inducing * n_inducing
    return ParamLayout(n_inducing, pm, pv, 2 * pm, 2 * pm + 2 * pv)


class GPFunctions(NamedTuple):
    """CasADi functions of a GP map (unpack as ``mean_fn, var_fn, jac_fn, layout``).

    ``mean(xy (2,), p_mean (n_mean,)) -> (2,)`` [m/s^2];
    ``var(xy (2,), p (n_total,)) -> (2,)`` [(m/s^2)^2] (latent, or with noise);
    ``jac(xy (2,), p_mean (n_mean,)) -> (2, 2)``: ``d mean_o / d (x, y)`` (row o, column x/y).
    """

    mean: ca.Function
    var: ca.Function
    jac: ca.Function
    layout: ParamLayout


def _kernel_sx(kernel: str, r2: Any) -> Any:
    if kernel == "rbf":
        return ca.exp(-0.5 * r2)
    r = ca.sqrt(r2 + MATERN_EPS)
    return (1.0 + _SQRT3 * r) * ca.exp(-_SQRT3 * r)


def _kxz_sx(kernel: str, xy: Any, pm: Any, n: int) -> Any:
    """Row vector (1, n) ``s^2 k(x, Z)`` from one output's mean block ``pm``."""
    ls, s2 = pm[0:2], pm[2]
    Z = ca.reshape(pm[4 : 4 + 2 * n], 2, n)  # column j = (x_j, y_j)
    diff = (Z - ca.repmat(xy, 1, n)) / ca.repmat(ls, 1, n)
    r2 = ca.sum1(diff * diff)
    return s2 * _kernel_sx(kernel, r2)


@functools.cache
def casadi_gp_functions(
    n_inducing: int, kernel: Kernel = "rbf", *, include_noise: bool = False
) -> GPFunctions:
    """Mean, variance and mean-Jacobian of a map with ``n_inducing`` points as CasADi SX
    functions of ``(xy, p)``; ``p`` from :meth:`GPMap.casadi_params` (layout in the module
    docstring). Built once per (size, kernel); cached."""
    if kernel not in KERNELS:
        raise GPMapError(f"kernel = {kernel!r}: allowed values are {list(KERNELS)}")
    lay = param_layout(n_inducing)
    n, pm_n, pv_n = n_inducing, lay.per_output_mean, lay.per_output_var
    xy = ca.SX.sym("xy", 2)
    p_mean = ca.SX.sym("p_mean", lay.n_mean)
    p_var = ca.SX.sym("p_var", lay.n_total - lay.n_mean)
    p = ca.vertcat(p_mean, p_var)
    means, variances = [], []
    for o in range(2):
        pm = p_mean[o * pm_n : (o + 1) * pm_n]
        pv = p_var[o * pv_n : (o + 1) * pv_n]
        k = _kxz_sx(kernel, xy, pm, n)
        alpha = pm[4 + 2 * n : 4 + 3 * n]
        means.append(ca.mtimes(k, alpha) + pm[MEAN_CONSTANT_INDEX])
        A = ca.reshape(pv[2:], n, n)
        v = pm[2] + pv[0] + ca.mtimes(ca.mtimes(k, A), k.T)
        if include_noise:
            v = v + pv[1]
        variances.append(ca.fmax(v, MIN_VARIANCE))
    mu = ca.vertcat(*means)
    mean_fn = ca.Function("gp_mean", [xy, p_mean], [mu], ["xy", "p_mean"], ["mean"])
    var_fn = ca.Function("gp_var", [xy, p], [ca.vertcat(*variances)], ["xy", "p"], ["var"])
    jac_fn = ca.Function(
        "gp_mean_jac", [xy, p_mean], [ca.jacobian(mu, xy)], ["xy", "p_mean"], ["jac"]
    )
    return GPFunctions(mean_fn, var_fn, jac_fn, lay)
