"""Solving the GP-MPCC in real time: a structure-exploiting SQP on compiled, cached code.

**Method.** Sequential quadratic programming with full steps on the OCP of
:mod:`companion.mpcc.ocp`, warm-started from the previous plan shifted by one step:

* Hessian: Gauss-Newton for the least-squares cost plus the *exact* curvature of the nominal
  RK4 step weighted by the dynamics multipliers (``-lam^T d2F_nom``), the GP's own second
  derivatives left out. The nominal curvature lives in a 7 x 7 block per stage (attitude,
  attitude commands, thrust); it is made positive definite by clipping its eigenvalues at
  ``hess_min_eig`` (the rest of the block is Gauss-Newton, hence positive semidefinite).
  Measured on this problem (start from rest at the lemniscate's tip): pure Gauss-Newton does
  not converge in 60 iterations for the Table 3-1 weights (the 0.02 roll/pitch weight is small
  against the neglected curvature); with the nominal curvature the iteration converges
  quadratically (8 iterations cold, 2-5 warm). The Jacobians include the GP exactly.
* QP: HPIPM (interior point, Riccati recursion over the horizon), CasADi's ``hpipm`` conic with
  the OCP structure ``[x0 u0 ... xN]``. Among CasADi 3.8's QP plugins it was the fastest on this
  QP (~0.8 ms; osqp 1-8 ms, proxqp 3-7 ms, qrqp 12-19 ms, daqp failed).
* Iterations stop when the step's inf-norm is below ``tol``, after ``max_iter`` (thesis: 60)
  or when the next iteration would overrun the step's wall-time budget (``budget_s``); an
  iterate after at least one successful QP is a valid plan (the real-time-iteration scheme:
  one Newton-type step per sample, converging over the samples).

**Compiled code and the cache.** The QP-data function (the mapped stage function: RK4 with the
GP, its Jacobians, the Hessian blocks, and the QP assembly) is code-generated to C and built
with the system compiler into a shared library in the cache directory (``WINDNAV_CACHE`` or
``$XDG_CACHE_HOME/windnav`` or ``~/.cache/windnav``, subfolder ``mpcc``), named by the SHA-256 of
the generated source (which encodes the path, the structure and CasADi's version), so a cache
entry can never be stale. :func:`build` compiles (about 10-20 s on this machine at ``-O2``);
constructing a solver never compiles unless asked (``compile=True``): without a cache entry it
runs the same function in CasADi's virtual machine (about 10x slower) and says so in the log.
A flight must call :func:`build` (``python -m companion.mpcc.build``) beforehand.
"""

from __future__ import annotations

import hashlib
import logging
import os
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any, Final

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from companion.mpcc.ocp import NUA, NXA, NZ, MpccOcp

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

CODE_VERSION: Final = "mpcc-qp-1"
CFLAGS: Final = ("-O2", "-fPIC", "-shared")


def cache_dir() -> FsPath:
    """Where compiled solvers live: ``$WINDNAV_CACHE``, ``$XDG_CACHE_HOME/windnav`` or
    ``~/.cache/windnav``; subfolder ``mpcc``."""
    env = os.environ.get("WINDNAV_CACHE")
    if env:
        return FsPath(env) / "mpcc"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = FsPath(xdg) if xdg else FsPath.home() / ".cache"
    return base / "windnav" / "mpcc"


@dataclass(frozen=True, slots=True)
class GeneratedCode:
    """C source of an OCP's QP-data function and its cache key."""

    source: str
    key: str
    name: str

    def library(self, directory: FsPath) -> FsPath:
        """The shared library's path in ``directory``."""
        return directory / f"{self.name}_{self.key[:20]}.so"


def generate(ocp: MpccOcp) -> GeneratedCode:
    """Generate the C code of ``ocp.qp_data`` (no compilation) and hash it."""
    with tempfile.TemporaryDirectory(prefix="windnav_mpcc_") as tmp:
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            gen = ca.CodeGenerator("mpcc_qp.c", {"with_header": False})
            gen.add(ocp.qp_data)
            gen.generate()
        finally:
            os.chdir(cwd)
        source = (FsPath(tmp) / "mpcc_qp.c").read_text()
    h = hashlib.sha256()
    for part in (CODE_VERSION, str(ca.CasadiMeta.version()), " ".join(CFLAGS), source):
        h.update(part.encode())
    return GeneratedCode(source=source, key=h.hexdigest(), name=ocp.qp_data.name())


def build(ocp: MpccOcp, directory: FsPath | None = None, compiler: str = "gcc") -> FsPath:
    """Compile ``ocp``'s QP-data function into the cache (no-op if present); returns the path.

    Raises ``RuntimeError`` with the compiler's output when compilation fails.
    """
    code = generate(ocp)
    dest_dir = directory or cache_dir()
    dest = code.library(dest_dir)
    if dest.exists():
        return dest
    dest_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="windnav_mpcc_") as tmp:
        src = FsPath(tmp) / "mpcc_qp.c"
        src.write_text(code.source)
        out = FsPath(tmp) / "mpcc_qp.so"
        proc = subprocess.run(
            [compiler, *CFLAGS, str(src), "-o", str(out), "-lm"],
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            raise RuntimeError(f"compiling the MPCC failed ({compiler}): {proc.stderr[-2000:]}")
        partial = dest.with_suffix(f".{os.getpid()}.tmp")
        partial.write_bytes(out.read_bytes())
        os.replace(partial, dest)
    log.info("compiled the MPCC QP function in %.1f s: %s", time.perf_counter() - t0, dest)
    return dest


class _Buffers:
    """Evaluate a CasADi Function on NumPy nonzero vectors through its buffer API."""

    def __init__(self, fun: ca.Function) -> None:
        self.fun = fun
        self.args = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        self.res = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
        buf: Any
        buf, self._eval = fun.buffer()
        for i, a in enumerate(self.args):
            buf.set_arg(i, a.data)
        for i, r in enumerate(self.res):
            buf.set_res(i, r.data)
        self._buf = buf

    def __call__(self) -> list[FloatArray]:
        self._eval()
        return self.res

    def stats(self) -> dict[str, Any]:
        """The statistics of the last call (solvers inside report theirs)."""
        out: dict[str, Any] = self._buf.stats()
        return out


@dataclass
class SolveResult:
    """Outcome of one solve. ``status``: ``"converged"``, ``"max_iter"``, ``"budget"`` (stopped
    before overrunning the step's time budget), ``"qp_failed"``, ``"not_finite"``;
    ``success`` says whether ``w`` is a usable plan. ``solve_ms`` wall time, ``cpu_ms`` the
    calling thread's CPU time (what the solve costs when the machine is shared) [ms]."""

    status: str
    success: bool
    w: FloatArray
    lam: FloatArray
    iterations: int
    solve_ms: float
    cpu_ms: float = float("nan")
    qp_ms: float = 0.0
    qp_iterations: int = 0
    step_inf: float = float("nan")
    cost: float = float("nan")
    defect_inf: float = float("nan")
    max_slack: float = 0.0
    qp_inexact: int = 0
    lam_x: FloatArray | None = field(default=None, repr=False)


@dataclass(frozen=True, slots=True)
class SqpOptions:
    """Iteration control of :class:`SqpSolver` (times in seconds)."""

    max_iter: int = 60
    tol: float = 1e-3
    budget_s: float = 0.040
    hess_min_eig: float = 1e-6
    qp_iter_max: int = 50


class SqpSolver:
    """The real-time SQP of the module docstring for one :class:`MpccOcp`.

    ``compile``: build the cache entry if missing (takes seconds: never during a flight).
    ``compiled`` tells whether the shared library is in use; ``library`` its path.
    """

    def __init__(
        self,
        ocp: MpccOcp,
        options: SqpOptions | None = None,
        *,
        compile: bool = False,
        directory: FsPath | None = None,
    ) -> None:
        self.ocp = ocp
        self.options = options or SqpOptions()
        self.library: FsPath | None = None
        fun = ocp.qp_data
        code = generate(ocp)
        lib = code.library(directory or cache_dir())
        if not lib.exists() and compile:
            log.warning("no compiled MPCC in the cache (%s): compiling it now (once)", lib)
            lib = build(ocp, directory)
        if lib.exists():
            fun = ca.external(code.name, str(lib))
            self.library = lib
        else:
            log.warning(
                "no compiled MPCC in the cache (%s): running uncompiled, about 10x slower; "
                "build it first with `python -m companion.mpcc.build`",
                lib,
            )
        self.compiled = self.library is not None
        self._data = _Buffers(fun)
        N = ocp.N
        qp = ca.conic(
            "mpcc_qp_hpipm",
            "hpipm",
            {"h": ocp.h_sparsity, "a": ocp.a_sparsity},
            {
                "N": N,
                "nx": [NXA] * (N + 1),
                "nu": [NUA] * N + [0],
                "ng": [ocp.n_obs] * N + [0],
                "error_on_fail": False,
                "hpipm": {"mode": "speed", "iter_max": self.options.qp_iter_max},
            },
        )
        # called through an MX wrapper: its buffer API takes NumPy nonzeros without building
        # DMs (0.6 ms a call saved), and its stats carry HPIPM's status
        sym = [
            ca.MX.sym("h", ocp.h_sparsity),
            ca.MX.sym("g", ocp.nw),
            ca.MX.sym("a", ocp.a_sparsity),
            ca.MX.sym("lba", ocp.n_rows),
            ca.MX.sym("uba", ocp.n_rows),
            ca.MX.sym("lbx", ocp.nw),
            ca.MX.sym("ubx", ocp.nw),
        ]
        out = qp(h=sym[0], g=sym[1], a=sym[2], lba=sym[3], uba=sym[4], lbx=sym[5], ubx=sym[6])
        self._qp = _Buffers(ca.Function("mpcc_qp_step", sym, [out["x"], out["lam_a"]]))
        self._gap_rows = np.concatenate(
            [np.arange(k * (NXA + ocp.n_obs), k * (NXA + ocp.n_obs) + NXA) for k in range(N)]
        )
        self._slack_idx = np.array([k * NZ + NXA + 5 for k in range(N)])

    def _convexify(self, H: FloatArray) -> None:
        floor = self.options.hess_min_eig
        for idx in self.ocp.hess_block_nz:
            B = H[idx]
            B = 0.5 * (B + np.swapaxes(B, 1, 2))
            try:  # cheap test first: every block positive definite with margin?
                np.linalg.cholesky(B - floor * np.eye(B.shape[1]))
                continue
            except np.linalg.LinAlgError:
                pass
            lam, V = np.linalg.eigh(B)
            if lam.min() < floor:
                H[idx] = np.einsum("kij,kj,klj->kil", V, np.maximum(lam, floor), V)

    def solve(
        self,
        w0: FloatArray,
        lam0: FloatArray,
        p_global: FloatArray,
        p_stage: FloatArray,
        lbw: FloatArray,
        ubw: FloatArray,
        *,
        max_iter: int | None = None,
        budget_s: float | None = None,
    ) -> SolveResult:
        """Iterate from ``w0`` (nw,) and gap multipliers ``lam0`` (10, N).

        ``p_stage`` (n_stage, N); ``lbw``/``ubw`` (nw,) variable bounds (``x_0`` fixed by
        ``lbw = ubw``). Never raises on numerical trouble: see :class:`SolveResult`.
        """
        t0 = time.perf_counter()
        c0 = time.thread_time()
        opt = self.options
        iters_max = opt.max_iter if max_iter is None else max_iter
        budget = opt.budget_s if budget_s is None else budget_s
        ocp = self.ocp
        d = self._data
        a = d.args
        a[0][:] = w0
        a[1][:] = np.asarray(lam0, dtype=np.float64).reshape(-1, order="F")
        a[2][:] = p_global
        a[3][:] = np.asarray(p_stage, dtype=np.float64).reshape(-1, order="F")
        a[4][:] = lbw
        a[5][:] = ubw
        w = np.array(w0, dtype=np.float64)
        lam = np.array(lam0, dtype=np.float64)
        status, it, qp_ms, qp_it, qp_inexact = "max_iter", 0, 0.0, 0, 0
        step_inf = cost = defect_inf = float("nan")
        last_iter = 0.0
        while it < iters_max:
            t_it = time.perf_counter()
            if it > 0 and (t_it - t0) + last_iter > budget:
                status = "budget"
                break
            a[0][:] = w
            a[1][:] = lam.reshape(-1, order="F")
            H, g, A, lba, uba, lbx, ubx, c, defect, _ = d()
            cost = float(c[0])
            defect_inf = float(np.max(np.abs(defect)))
            if not (np.isfinite(cost) and np.all(np.isfinite(H)) and np.all(np.isfinite(A))):
                status = "not_finite"
                break
            q = self._qp.args
            q[0][:] = H
            self._convexify(q[0])
            q[1][:] = g
            q[2][:] = A
            q[3][:] = lba
            q[4][:] = uba
            q[5][:] = lbx
            q[6][:] = ubx
            tq = time.perf_counter()
            dw, lam_a = self._qp()
            qp_ms += (time.perf_counter() - tq) * 1e3
            stats = self._qp.stats()
            qp_it += int(stats.get("iter_count", 0))
            # HPIPM status 1 (iteration limit) leaves an inexact but usable step: on a cold
            # start the first QPs often end there and the SQP still converges quadratically.
            qp_status = int(stats.get("return_status", -1))
            if qp_status not in (0, 1) or not np.all(np.isfinite(dw)):
                status = "qp_failed"
                break
            qp_inexact += int(qp_status == 1)
            w = w + dw
            lam = lam_a[self._gap_rows].reshape(ocp.N, NXA).T.copy()
            it += 1
            step_inf = float(np.max(np.abs(dw)))
            last_iter = time.perf_counter() - t_it
            if step_inf <= opt.tol:
                status = "converged"
                break
        success = it > 0 and status in ("converged", "max_iter", "budget", "qp_failed")
        if status == "qp_failed" and it == 0:
            success = False
        if not np.all(np.isfinite(w)):
            status, success = "not_finite", False
        return SolveResult(
            status=status,
            success=success,
            w=w,
            lam=lam,
            iterations=it,
            solve_ms=(time.perf_counter() - t0) * 1e3,
            cpu_ms=(time.thread_time() - c0) * 1e3,
            qp_ms=qp_ms,
            qp_iterations=qp_it,
            step_inf=step_inf,
            cost=cost,
            defect_inf=defect_inf,
            max_slack=float(np.max(w[self._slack_idx])) if success else 0.0,
            qp_inexact=qp_inexact,
        )


class IpoptSolver:
    """CasADi + ipopt on the same NLP (:attr:`MpccOcp.nlp_problem`), for comparison.

    Exact Hessian, CasADi's SX virtual machine (no code generation), warm-started with the
    previous primal and dual solution shifted by one stage (``warm_start_init_point``), at
    most ``max_iter`` iterations.
    """

    def __init__(self, ocp: MpccOcp, max_iter: int = 60) -> None:
        self.ocp = ocp
        self._solver = ca.nlpsol(
            "mpcc_ipopt",
            "ipopt",
            ocp.nlp_problem,
            {
                "print_time": False,
                # warm start with ipopt's defaults otherwise: measured, a small mu_init with
                # tight bound pushes halves the median but 16 % of the solves then hit the
                # 60-iteration cap
                "ipopt": {
                    "print_level": 0,
                    "sb": "yes",
                    "max_iter": max_iter,
                    "warm_start_init_point": "yes",
                },
            },
        )
        self._lbg, self._ubg = ocp.nlp_bounds_g()
        self._lam_g: FloatArray | None = None
        self._lam_x: FloatArray | None = None

    def solve(
        self,
        w0: FloatArray,
        p_global: FloatArray,
        p_stage: FloatArray,
        lbw: FloatArray,
        ubw: FloatArray,
        *,
        shift_duals: bool = True,
    ) -> SolveResult:
        """Solve from ``w0`` with the last duals (shifted by one stage) as the dual guess."""
        ocp = self.ocp
        p = np.concatenate([p_global, np.asarray(p_stage).reshape(-1, order="F")])
        args: dict[str, Any] = {
            "x0": w0,
            "p": p,
            "lbx": np.where(lbw <= -1e19, -np.inf, lbw),
            "ubx": np.where(ubw >= 1e19, np.inf, ubw),
            "lbg": self._lbg,
            "ubg": self._ubg,
        }
        if self._lam_g is not None and self._lam_x is not None:
            lg, lx = self._lam_g, self._lam_x
            if shift_duals:
                rows = NXA + ocp.n_obs
                lg = np.concatenate([lg[rows:], lg[-rows:]])
                lx = np.concatenate([lx[NZ:], lx[-NZ:-NXA], lx[-NXA:]])
            args["lam_g0"] = lg
            args["lam_x0"] = lx
        t0 = time.perf_counter()
        c0 = time.thread_time()
        sol = self._solver(**args)
        ms = (time.perf_counter() - t0) * 1e3
        cpu = (time.thread_time() - c0) * 1e3
        stats = self._solver.stats()
        w = np.asarray(sol["x"], dtype=np.float64).reshape(-1)
        ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(w)))
        if ok:
            self._lam_g = np.asarray(sol["lam_g"], dtype=np.float64).reshape(-1)
            self._lam_x = np.asarray(sol["lam_x"], dtype=np.float64).reshape(-1)
        return SolveResult(
            status=str(stats.get("return_status", "")),
            success=ok,
            w=w,
            lam=np.zeros((NXA, ocp.N)),
            iterations=int(stats.get("iter_count", 0)),
            solve_ms=ms,
            cpu_ms=cpu,
            cost=float(sol["f"]),
        )

    def reset(self) -> None:
        """Forget the dual warm start."""
        self._lam_g = None
        self._lam_x = None


def shift_plan(ocp: MpccOcp, w: FloatArray, steps: int = 1) -> FloatArray:
    """``w`` shifted by ``steps`` stages (the tail repeats the last input and state)."""
    X, U = ocp.unpack(w)
    k = min(max(steps, 0), ocp.N)
    Xs = np.vstack([X[k:], np.repeat(X[-1:], k, axis=0)])
    Us = (
        np.vstack([U[k:], np.repeat(U[-1:], k, axis=0)])
        if k < ocp.N
        else np.repeat(U[-1:], ocp.N, 0)
    )
    return ocp.pack(Xs, Us)


def shift_multipliers(lam: FloatArray, steps: int = 1) -> FloatArray:
    """Gap multipliers (10, N) shifted by ``steps`` stages (last column repeated)."""
    k = min(max(steps, 0), lam.shape[1])
    if k == 0:
        return lam.copy()
    return np.hstack([lam[:, k:], np.repeat(lam[:, -1:], k, axis=1)])


__all__: Sequence[str] = (
    "GeneratedCode",
    "IpoptSolver",
    "SolveResult",
    "SqpOptions",
    "SqpSolver",
    "build",
    "cache_dir",
    "generate",
    "shift_multipliers",
    "shift_plan",
)
