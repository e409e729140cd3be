"""The GP-MPCC optimal control problem (thesis section 3-1), defined once in CasADi.

**State** (10): the nominal 9-state of eq. 1-6 (:mod:`companion.model.quadrotor`) plus the
progress ``s`` [m] along the path. **Input** (6): ``[phi_d, theta_d, psidot_d, T_d]`` (the
vehicle's), the progress speed ``v_s`` [m/s] and the obstacle slack ``sigma`` [m] (>= 0).

**Progress** ``s+ = s + v_s dt`` with ``v_s`` a decision input (standard MPCC, Lam et al.,
Liniger et al.) rather than the thesis' ``s+ = s + v dt`` with the vehicle's speed: the
vehicle's speed is not its speed *along the path* (in a turn, under a cross wind, round an
obstacle), so eq. 3-12 lets ``s`` drift off the vehicle; with ``v_s`` free the lag error keeps
``s`` at the vehicle's projection. The **speed cost** is the thesis' eq. 3-13 on the vehicle:
``w_s (v_ref - t(s) . v)^2``, the velocity component along the path, not on ``v_s``. This
matters: with the speed cost on ``v_s`` (the textbook MPCC) the plan may stop in front of an
obstacle that sits on the path and let ``s`` run ahead (measured: it stalled at the
lemniscate's crossing in every variant tried, Gaussian or ellipsoidal); priced on the
vehicle's own progress, stopping costs ``w_s v_ref^2`` per stage and the plan goes round.
``v_s`` keeps a tiny regularising weight ``PROGRESS_REG`` on ``(v_s - v_ref)^2``, is bounded to
``[0, progress_speed_max]`` (no reversing), and ``s`` to ``[0, s_max]`` (open paths: the path
length, thesis eq. 3-27i; closed paths: unbounded above, ``s`` is wrapped by the path's own
``casadi_wrap`` and the controller subtracts the length after each lap).

**Contour, lag and vertical errors** at the path point ``p_r = p(s)`` with unit tangent ``t``,
horizontal left normal ``n = (-t_y, t_x, 0)/|t_xy|`` and ``b = t x n`` (up for a level path):
with ``e = p - p_r``, ``e_l = t . e`` (lag, positive when the vehicle is *ahead* of ``s``),
``e_c = n . e`` (contour, positive to the *left* of the direction of travel) and
``e_v = b . e`` (vertical, positive above). They are zero on the path and ``e_c^2 + e_l^2 +
e_v^2 = |e|^2``.

**Stage cost** (eq. 3-17, weights in :mod:`companion.mpcc.config`): ``w_c e_c^2 + w_l e_l^2 +
w_v e_v^2 + w_s (v_ref - t . v)^2 + w_a (phi_d^2 + theta_d^2) + w_y psidot_d^2 + w_T (T_d -
T_ref)^2 + rho_1 sigma + rho_2 sigma^2 + PROGRESS_REG (v_s - v_ref)^2`` at stages 0..N-1 and
the path terms at N. ``v_ref`` is a per-stage parameter (the controller ramps it down before
the end of a flight).

**Dynamics**: RK4 (one step of ``dt``) of eq. 1-6 plus ``B_d mu(p)``, the GP mean evaluated at
every RK4 stage (4 evaluations per step, as the thesis) from solver *parameters*
(:meth:`companion.gp.model.GPMap.casadi_params`, mean block), times a ``gp_gain`` parameter (0:
no GP, and a zero map gives exactly zero too).

**Obstacle rows** (:mod:`companion.mpcc.constraints`) at stage k constrain the *next* position
``p_{k+1} = F(x_k, u_k)[0:2]`` with stage k's slack, so positions 1..N are covered and every
row is a function of one stage's variables (the structure HPIPM needs).

**Input change**: ``w_r ((phi_d - phi_prev)^2 + (theta_d - theta_prev)^2)`` with per-stage
weight and previous commands, set at stage 0 to the commands sent last (the move suppression of
the first input: a cost coupling successive stages would break the one-stage structure).

Parameters: the global vector ``[model p (7), GP mean block, weights, T_ref, gp_gain]`` and per
stage ``[v_ref, w_r, phi_prev, theta_prev, obstacle slots (max_obstacles x 10)]``: a retrained
map, new weights, new obstacles or a new speed need no rebuild.

Two CasADi functions come out: :attr:`MpccOcp.qp_data`, which linearises the problem at an
iterate into the QP of one SQP step (structure: ``[x0 u0 x1 u1 ... xN]``, rows ``[gap_k,
obstacles_k]`` per stage), and :meth:`MpccOcp.nlp`, the same problem as an NLP (for the
ipopt comparison).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, Final

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.gp.model import MEAN_CONSTANT_INDEX, GPMap, casadi_gp_functions, param_layout
from companion.model.quadrotor import IPHI, IPSI, ITHETA, NP, dynamics, rk4
from companion.mpcc.constraints import N_OBST_PARAMS, casadi_rows
from companion.path.paths import Path

FloatArray = NDArray[np.float64]

NXA: Final = 10
"""OCP state size: the 9 nominal states and the progress ``s``."""
NUA: Final = 6
"""OCP input size: the 4 vehicle inputs, ``v_s`` and the slack."""
NZ: Final = NXA + NUA
IS: Final = 9
IU_VS: Final = 4
IU_SLACK: Final = 5

WEIGHT_NAMES: Final = (
    "contour",
    "lag",
    "vertical",
    "speed",
    "attitude",
    "yaw_rate",
    "thrust",
    "slack_linear",
    "slack_quadratic",
)
GLOBAL_TAIL: Final = ("thrust_ref", "gp_gain")
NONLINEAR_Z: Final = (IPHI, ITHETA, IPSI, NXA + 0, NXA + 1, NXA + 2, NXA + 3)
"""Positions in a stage's ``z = [x, u]`` where the nominal RK4 step has curvature (attitude
angles, attitude commands, thrust)."""
PATH_Z: Final = (0, 1, 2, 3, 4, 5, IS)
"""Positions where the path cost has curvature (position, velocity and progress: the errors
and the speed along the path depend on the path at ``s``). With the inputs' diagonal quadratic
terms these two blocks are all the curvature a stage has, so convexifying them (eigenvalue
clipping) convexifies the stage."""
STAGE_RATE: Final = slice(1, 4)
"""Stage parameters of the input-change cost: weight [1/rad^2], previous roll and pitch
commands [rad] (the controller sets the weight at stage 0 only: the change from the command
sent last)."""
STAGE_OBSTACLES: Final = 4
"""Where a stage's obstacle slots start in its parameters."""
PROGRESS_REG: Final = 1e-3
"""Weight [s^2/m^2] of ``(v_s - v_ref)^2``: regularises the progress input (its real price is
the lag error)."""


@dataclass(frozen=True, slots=True)
class OcpStructure:
    """What a build depends on (anything else is a parameter)."""

    horizon: int = 20
    dt: float = 0.05
    max_obstacles: int = 4
    n_inducing: int = 30
    kernel: str = "rbf"

    def __post_init__(self) -> None:
        if self.horizon < 2 or not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"horizon = {self.horizon!r}, dt = {self.dt!r}: need N >= 2, dt > 0")
        if self.max_obstacles < 1 or self.n_inducing < 1:
            raise ValueError(
                f"max_obstacles = {self.max_obstacles!r}, n_inducing = {self.n_inducing!r}: "
                "need >= 1"
            )
        if self.kernel not in ("rbf", "matern15"):
            raise ValueError(f"kernel = {self.kernel!r}: allowed values are ['rbf', 'matern15']")


# --- contour and lag errors ---------------------------------------------------------------


def path_errors(path: Path, p: Any, s: Any) -> tuple[Any, Any, Any]:
    """CasADi ``(e_c, e_l, e_v)`` [m] of position ``p`` (3,) against ``path`` at ``s`` [m]."""
    pr = path.casadi_position(s)
    t = path.casadi_tangent(s)
    e = p - pr
    nh = ca.vertcat(-t[1], t[0], 0) / ca.sqrt(t[0] ** 2 + t[1] ** 2 + 1e-12)
    b = ca.cross(t, nh)
    return ca.dot(nh, e), ca.dot(t, e), ca.dot(b, e)


def path_errors_np(path: Path, p: ArrayLike, s: ArrayLike) -> FloatArray:
    """NumPy ``(e_c, e_l, e_v)`` (..., 3) [m] of positions ``p`` (..., 3) at ``s`` (...)."""
    P = np.asarray(p, dtype=np.float64)
    sv = np.asarray(s, dtype=np.float64)
    pr = path.position(sv)
    t = path.tangent(sv)
    e = P - pr
    nh = np.stack([-t[..., 1], t[..., 0], np.zeros_like(t[..., 0])], axis=-1)
    nh = nh / np.sqrt(t[..., 0:1] ** 2 + t[..., 1:2] ** 2 + 1e-12)
    b = np.cross(t, nh)
    return np.stack(
        [np.sum(nh * e, axis=-1), np.sum(t * e, axis=-1), np.sum(b * e, axis=-1)], axis=-1
    )


def zero_gp_params(n_inducing: int) -> FloatArray:
    """A GP mean block that predicts exactly zero (unit length scales, zero weights)."""
    lay = param_layout(n_inducing)
    out = np.zeros(lay.n_mean)
    for o in range(2):
        out[o * lay.per_output_mean : o * lay.per_output_mean + 2] = 1.0
    return out


def gp_params(gp: GPMap | None, n_inducing: int, kernel: str) -> FloatArray:
    """The GP mean block for a solver built for ``n_inducing`` points and ``kernel``.

    A map with fewer inducing points is zero-padded (padded points carry ``alpha = 0``, so the
    mean is unchanged); ``None`` gives :func:`zero_gp_params`.
    """
    if gp is None:
        return zero_gp_params(n_inducing)
    if gp.kernel != kernel:
        raise ValueError(f"GP kernel {gp.kernel!r}: the solver was built for {kernel!r}")
    n = gp.n_inducing
    if n > n_inducing:
        raise ValueError(
            f"GP map has {n} inducing points: the solver was built for at most {n_inducing}"
        )
    raw = gp.casadi_params(variance=False)
    src = param_layout(n).per_output_mean
    lay = param_layout(n_inducing)
    out = np.zeros(lay.n_mean)
    for o in range(2):
        blk = raw[o * src : (o + 1) * src]
        dst = o * lay.per_output_mean
        out[dst : dst + 4] = blk[0:4]
        out[dst + 4 : dst + 4 + 2 * n] = blk[4 : 4 + 2 * n]
        out[dst + 4 + 2 * n_inducing : dst + 4 + 2 * n_inducing + n] = blk[4 + 2 * n : 4 + 3 * n]
    return out


def with_constant_mean(block: ArrayLike, offset: ArrayLike, n_inducing: int) -> FloatArray:
    """A copy of the GP mean ``block`` whose constant mean term is raised by ``offset`` (2,)
    [m/s^2] per output (the offset-free estimate, :mod:`companion.mpcc.disturbance`)."""
    out = np.array(block, dtype=np.float64)
    step = param_layout(n_inducing).per_output_mean
    off = np.asarray(offset, dtype=np.float64)
    for o in range(2):
        out[o * step + MEAN_CONSTANT_INDEX] += off[o]
    return out


# --- the OCP ------------------------------------------------------------------------------


class MpccOcp:
    """Symbolic GP-MPCC problem for one path and structure (module docstring)."""

    def __init__(self, path: Path, structure: OcpStructure | None = None) -> None:
        self.path = path
        self.structure = st = structure or OcpStructure()
        self.N = st.horizon
        self.dt = st.dt
        self.n_obs = st.max_obstacles
        self.gp_layout = param_layout(st.n_inducing)
        self.n_gp = self.gp_layout.n_mean
        self.n_global = NP + self.n_gp + len(WEIGHT_NAMES) + len(GLOBAL_TAIL)
        self.n_stage = STAGE_OBSTACLES + self.n_obs * N_OBST_PARAMS
        self.nw = self.N * NZ + NXA
        self.n_rows = self.N * (NXA + self.n_obs)
        self._gp_fns = casadi_gp_functions(st.n_inducing, st.kernel)
        self.stage_fn, self.stage_eval_fn, self.terminal_fn = self._stage_functions()
        self.qp_data = self._qp_data_function()
        self.h_sparsity = self.qp_data.sparsity_out(0)
        self.a_sparsity = self.qp_data.sparsity_out(2)
        self.hess_block_nz = self._block_indices()

    # -- layout ------------------------------------------------------------------------------

    def x_slice(self, k: int) -> slice:
        """Indices of ``x_k`` in the decision vector ``w``."""
        return slice(k * NZ, k * NZ + NXA)

    def u_slice(self, k: int) -> slice:
        """Indices of ``u_k`` in ``w``."""
        return slice(k * NZ + NXA, (k + 1) * NZ)

    def unpack(self, w: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """States (N+1, 10) and inputs (N, 6) of a decision vector ``w`` (nw,)."""
        wv = np.asarray(w, dtype=np.float64)
        body = wv[: self.N * NZ].reshape(self.N, NZ)
        X = np.vstack([body[:, :NXA], wv[self.N * NZ :][None, :]])
        return X, body[:, NXA:].copy()

    def pack(self, X: ArrayLike, U: ArrayLike) -> FloatArray:
        """Decision vector (nw,) from states (N+1, 10) and inputs (N, 6)."""
        Xa = np.asarray(X, dtype=np.float64)
        Ua = np.asarray(U, dtype=np.float64)
        body = np.hstack([Xa[: self.N], Ua])
        return np.concatenate([body.reshape(-1), Xa[self.N]])

    def global_params(
        self,
        model_p: ArrayLike,
        gp_block: ArrayLike,
        weights: tuple[float, ...],
        thrust_ref: float,
        gp_gain: float,
    ) -> FloatArray:
        """The global parameter vector (n_global,)."""
        out = np.concatenate(
            [
                np.asarray(model_p, dtype=np.float64).reshape(-1),
                np.asarray(gp_block, dtype=np.float64).reshape(-1),
                np.asarray(weights, dtype=np.float64),
                [thrust_ref, gp_gain],
            ]
        )
        if out.shape != (self.n_global,):
            raise ValueError(f"global parameters: {out.shape}, expected ({self.n_global},)")
        return out

    # -- symbolic pieces ---------------------------------------------------------------------

    def _split_global(self, pg_all: Any) -> tuple[Any, Any, Any, Any, Any]:
        pm = pg_all[0:NP]
        gp = pg_all[NP : NP + self.n_gp]
        o = NP + self.n_gp
        w = pg_all[o : o + len(WEIGHT_NAMES)]
        o += len(WEIGHT_NAMES)
        return pm, gp, w, pg_all[o], pg_all[o + 1]

    def _path_residuals(self, x: Any, w: Any) -> Any:
        ec, el, ev = path_errors(self.path, x[0:3], x[IS])
        return ca.vertcat(ca.sqrt(w[0]) * ec, ca.sqrt(w[1]) * el, ca.sqrt(w[2]) * ev)

    def _stage_functions(self) -> tuple[ca.Function, ca.Function, ca.Function]:
        x = ca.SX.sym("x", NXA)
        u = ca.SX.sym("u", NUA)
        lam = ca.SX.sym("lam", NXA)
        pglob = ca.SX.sym("p_global", self.n_global)
        ps = ca.SX.sym("p_stage", self.n_stage)
        z = ca.vertcat(x, u)
        pm, pgp, w, thrust_ref, gain = self._split_global(pglob)
        mean = self._gp_fns.mean

        def dist(xx: Any) -> Any:
            return gain * mean(xx[0:2], pgp)

        dt = self.dt
        F = ca.vertcat(rk4(dynamics, x[:9], u[:4], dist, pm, dt), x[IS] + dt * u[IU_VS])
        F_nom = ca.vertcat(
            rk4(dynamics, x[:9], u[:4], ca.DM.zeros(2), pm, dt), x[IS] + dt * u[IU_VS]
        )
        v_along = ca.dot(self.path.casadi_tangent(x[IS]), x[3:6])
        r = ca.vertcat(
            self._path_residuals(x, w),
            ca.sqrt(w[3]) * (v_along - ps[0]),
            math.sqrt(PROGRESS_REG) * (u[IU_VS] - ps[0]),
            ca.sqrt(w[4]) * u[0],
            ca.sqrt(w[4]) * u[1],
            ca.sqrt(w[5]) * u[2],
            ca.sqrt(w[6]) * (u[3] - thrust_ref),
            ca.sqrt(w[8]) * u[IU_SLACK],
            ca.sqrt(ps[STAGE_RATE][0]) * (u[0:2] - ps[STAGE_RATE][1:3]),
        )
        ell = ca.sumsqr(r) + w[7] * u[IU_SLACK]
        curv, _ = ca.hessian(ell - ca.dot(lam, F_nom), z)
        H = ca.densify(curv)
        h = casadi_rows(F[0:2], ps[STAGE_OBSTACLES:], self.n_obs) + u[IU_SLACK]
        stage = ca.Function(
            "mpcc_stage",
            [x, u, lam, pglob, ps],
            [F, ca.jacobian(F, z), ell, ca.gradient(ell, z), H, h, ca.jacobian(h, z)],
            ["x", "u", "lam", "p_global", "p_stage"],
            ["F", "J", "l", "grad", "H", "h", "Jh"],
        )
        stage_eval = ca.Function(
            "mpcc_stage_eval",
            [x, u, pglob, ps],
            [F, ell, h],
            ["x", "u", "p_global", "p_stage"],
            ["F", "l", "h"],
        )
        lN = ca.sumsqr(self._path_residuals(x, w))
        terminal = ca.Function(
            "mpcc_terminal",
            [x, pglob],
            [lN, ca.gradient(lN, x), ca.densify(ca.hessian(lN, x)[0])],
            ["x", "p_global"],
            ["l", "grad", "H"],
        )
        return stage, stage_eval, terminal

    def _qp_data_function(self) -> ca.Function:
        N, n_obs, nw = self.N, self.n_obs, self.nw
        W = ca.MX.sym("w", nw)
        LAM = ca.MX.sym("lam", NXA, N)
        PG = ca.MX.sym("p_global", self.n_global)
        PS = ca.MX.sym("p_stage", self.n_stage, N)
        LBW = ca.MX.sym("lbw", nw)
        UBW = ca.MX.sym("ubw", nw)
        Xs = [W[self.x_slice(k)] for k in range(N + 1)]
        Us = [W[self.u_slice(k)] for k in range(N)]
        mapped = self.stage_fn.map("mpcc_stage_map", "serial", N, [3], [])
        F, J, ell, grad, H, h, Jh = mapped(ca.horzcat(*Xs[:N]), ca.horzcat(*Us), LAM, PG, PS)
        lN, gN, HN = self.terminal_fn(Xs[N], PG)
        Hq = ca.diagcat(*[H[:, k * NZ : (k + 1) * NZ] for k in range(N)], HN)
        gq = ca.vertcat(ca.vec(grad), gN)
        rows: list[Any] = []
        lba: list[Any] = []
        uba: list[Any] = []
        inf = ca.DM.inf(n_obs)
        for k in range(N):
            Jk = J[:, k * NZ : (k + 1) * NZ]
            rows.append(
                ca.horzcat(
                    ca.MX(NXA, k * NZ), -Jk, ca.MX.eye(NXA), ca.MX(NXA, nw - (k + 1) * NZ - NXA)
                )
            )
            defect = F[:, k] - Xs[k + 1]
            lba.append(defect)
            uba.append(defect)
            rows.append(
                ca.horzcat(
                    ca.MX(n_obs, k * NZ),
                    Jh[:, k * NZ : (k + 1) * NZ],
                    ca.MX(n_obs, nw - (k + 1) * NZ),
                )
            )
            lba.append(-h[:, k])
            uba.append(inf)
        cost = ca.sum2(ell) + lN
        defects = F - ca.horzcat(*Xs[1:])
        return ca.Function(
            "mpcc_qp",
            [W, LAM, PG, PS, LBW, UBW],
            [
                Hq,
                gq,
                ca.vertcat(*rows),
                ca.vertcat(*lba),
                ca.vertcat(*uba),
                LBW - W,
                UBW - W,
                cost,
                defects,
                h,
            ],
            ["w", "lam", "p_global", "p_stage", "lbw", "ubw"],
            ["H", "g", "A", "lba", "uba", "lbx", "ubx", "cost", "defect", "h"],
        )

    def _block_indices(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Nonzero indices in ``H`` of the curvature blocks: dynamics (N, 7, 7) and path
        (N+1, 4, 4) (the terminal stage has only the path block)."""
        sp = self.h_sparsity
        rows, cols = sp.get_triplet()
        lookup = {(r, c): i for i, (r, c) in enumerate(zip(rows, cols, strict=True))}

        def blocks(pos: tuple[int, ...], n_stages: int) -> NDArray[np.int64]:
            out = np.empty((n_stages, len(pos), len(pos)), dtype=np.int64)
            for k in range(n_stages):
                for a, ia in enumerate(pos):
                    for b, ib in enumerate(pos):
                        out[k, a, b] = lookup[(k * NZ + ia, k * NZ + ib)]
            return out

        return blocks(NONLINEAR_Z, self.N), blocks(PATH_Z, self.N + 1)

    @functools.cached_property
    def nlp_problem(self) -> dict[str, Any]:
        """The same problem as an SX NLP: ``x = w``, ``p = [p_global, vec(p_stage)]``.

        Constraints per stage ``[x_{k+1} - F_k (= 0), h_k (>= 0)]`` in the QP's row order.
        """
        N = self.N
        W = ca.SX.sym("w", self.nw)
        PG = ca.SX.sym("p_global", self.n_global)
        PS = ca.SX.sym("p_stage", self.n_stage, N)
        f: Any = 0
        g: list[Any] = []
        for k in range(N):
            Fk, lk, hk = self.stage_eval_fn(W[self.x_slice(k)], W[self.u_slice(k)], PG, PS[:, k])
            f += lk
            g.append(W[self.x_slice(k + 1)] - Fk)
            g.append(hk)
        f += self.terminal_fn(W[self.x_slice(N)], PG)[0]
        return {"x": W, "p": ca.vertcat(PG, ca.vec(PS)), "f": f, "g": ca.vertcat(*g)}

    def nlp_bounds_g(self) -> tuple[FloatArray, FloatArray]:
        """``(lbg, ubg)`` of :attr:`nlp_problem`."""
        lbg = np.zeros(self.n_rows)
        ubg = np.zeros(self.n_rows)
        for k in range(self.N):
            o = k * (NXA + self.n_obs) + NXA
            ubg[o : o + self.n_obs] = np.inf
        return lbg, ubg
