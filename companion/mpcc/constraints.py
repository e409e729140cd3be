"""Static circular obstacles under position uncertainty: Gaussian and ellipsoidal constraints.

An obstacle is a vertical cylinder (circle in x, y) of radius ``r_obst`` [m] at ``(x, y)``
[m, ENU]; the vehicle is a circle of radius ``r_quad`` [m]; ``b = r_quad + r_obst``. The
predicted position ``p ~ N(p_hat, Sigma)`` (2-D, from :mod:`companion.mpcc.uncertainty`) is
kept clear of it with probability ``1 - delta`` by either

* **Gaussian chance constraint** (thesis eq. 3-21..3-26): the collision region is enlarged to
  the half space ``a^T (p - p_o) <= b`` with ``a`` the unit normal from the obstacle to the
  *previous* predicted position (a parameter: linearised), and the constraint

      a^T (p - p_o) - b >= erfinv(1 - 2 delta) sqrt(2 a^T Sigma a)

  (``erfinv(1 - 2 delta) sqrt(2) = Phi^-1(1 - delta)``: 1.645 sigma for delta = 0.05) is
  linear in ``p``;
* **ellipsoidal constraint** (eq. 3-20): the confidence ellipse of ``Sigma`` with probability
  ``1 - delta`` (semi-axes ``kappa sqrt(lambda_i)``, ``kappa = sqrt(-2 ln delta)`` the 2-D
  chi-square quantile, axes and rotation from the SVD of Sigma), enlarged by ``b``
  (``alpha = kappa sqrt(lambda_1) + b``, ``beta = kappa sqrt(lambda_2) + b``), must not contain
  the obstacle centre: ``d^T M d >= 1`` with ``d = p - p_o``,
  ``M = U diag(1/alpha^2, 1/beta^2) U^T``. In the solver it is written in metres as
  ``min(alpha, beta) (sqrt(d^T M d) - 1) >= 0`` (same zero set, a distance-like scale, so its
  slack is comparable to the Gaussian one). With ``Sigma = 0`` both reduce to ``|d| >= b``
  (the Gaussian one to its tangent half space).

The ellipse is more conservative than the half space (``kappa = 2.45`` against ``1.645`` sigma
at delta = 0.05): it bounds the whole 2-D position, the chance constraint only the direction
towards the obstacle.

Soft constraints: each stage has one slack ``sigma >= 0`` shared by its obstacle rows
(``h_j + sigma >= 0``) with an exact linear penalty plus a small quadratic one
(:class:`~companion.mpcc.config.MpccWeights`): the QP is always feasible, and the slack is
zero whenever the hard problem is feasible and the linear weight exceeds the multiplier.
The solver reports the largest slack used (``SolveResult.max_slack``).

Per stage and obstacle slot the solver takes :data:`N_OBST_PARAMS` numbers, in the order
:data:`OBST_FIELDS`; unused slots are filled with :func:`inactive_params` (always satisfied).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import casadi as ca
import numpy as np
import scipy.special
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

OBST_FIELDS: Final = ("cx", "cy", "ax", "ay", "r_eff", "m11", "m12", "m22", "w_lin", "w_ell")
N_OBST_PARAMS: Final = len(OBST_FIELDS)
ELLIPSE_EPS: Final = 1e-9
"""Added under the square root of the ellipsoidal constraint (smooth at the obstacle centre)."""
_INACTIVE_OFFSET: Final = 1e3


@dataclass(frozen=True, slots=True)
class Obstacle:
    """A static circular obstacle: centre ``(x, y)`` [m, ENU], radius ``radius`` [m]."""

    x: float
    y: float
    radius: float = 0.3

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x) and math.isfinite(self.y)):
            raise ValueError(f"obstacle centre ({self.x!r}, {self.y!r}): must be finite")
        if not (math.isfinite(self.radius) and self.radius >= 0):
            raise ValueError(f"obstacle radius = {self.radius!r}: must be >= 0 m")

    @property
    def centre(self) -> FloatArray:
        """``(x, y)`` [m]."""
        return np.array([self.x, self.y])


THESIS_OBSTACLE: Final = Obstacle(0.0, 0.0, 0.3)
"""The thesis scenario: one obstacle of radius 0.3 m at the lemniscate's crossing point."""


def chance_margin(a: ArrayLike, sigma: ArrayLike, delta: float) -> FloatArray:
    """Right-hand side of eq. 3-26: ``erfinv(1 - 2 delta) sqrt(2 a^T Sigma a)`` [m].

    ``a`` (..., 2) unit normals, ``sigma`` (..., 2, 2) position covariances [m^2].
    """
    if not 0.0 < delta < 0.5:
        raise ValueError(f"delta = {delta!r}: must be in (0, 0.5)")
    av = np.asarray(a, dtype=np.float64)
    sv = np.asarray(sigma, dtype=np.float64)
    quad = np.einsum("...i,...ij,...j->...", av, sv, av)
    out: FloatArray = scipy.special.erfinv(1.0 - 2.0 * delta) * np.sqrt(2.0 * np.maximum(quad, 0.0))
    return out


def ellipse_quantile(delta: float) -> float:
    """``kappa = sqrt(-2 ln delta)``: a 2-D Gaussian lies in ``kappa`` sigma w.p. ``1 - delta``."""
    if not 0.0 < delta < 1.0:
        raise ValueError(f"delta = {delta!r}: must be in (0, 1)")
    return math.sqrt(-2.0 * math.log(delta))


def ellipse_axes(sigma: ArrayLike, delta: float) -> tuple[FloatArray, FloatArray]:
    """Confidence-ellipse semi-axes (..., 2) [m] (major first) and rotations U (..., 2, 2).

    From the SVD ``Sigma = U diag(lambda) U^T``: semi-axes ``kappa sqrt(lambda_i)`` with
    :func:`ellipse_quantile`; the columns of ``U`` are the axis directions.
    """
    sv = np.asarray(sigma, dtype=np.float64)
    sym = 0.5 * (sv + np.swapaxes(sv, -1, -2))
    U, lam, _ = np.linalg.svd(sym)
    axes: FloatArray = ellipse_quantile(delta) * np.sqrt(np.maximum(lam, 0.0))
    return axes, np.asarray(U, dtype=np.float64)


def ellipsoid_matrix(sigma: ArrayLike, delta: float, b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """``M`` (..., 2, 2) of eq. 3-20 and ``min(alpha, beta)`` (...,) for clearance ``b`` [m]
    (scalar or (...,)).

    ``alpha, beta = kappa sqrt(lambda_1,2) + b`` (the ellipse enlarged by the radii).
    """
    axes, U = ellipse_axes(sigma, delta)
    ab = axes + np.asarray(b, dtype=np.float64)[..., None]
    inv = 1.0 / ab**2
    M: FloatArray = np.einsum("...ik,...k,...jk->...ij", U, inv, U)
    return M, np.asarray(np.min(ab, axis=-1), dtype=np.float64)


def halfspace_normals(p_pred: ArrayLike, centre: ArrayLike) -> FloatArray:
    """Unit normals (N, 2) from the obstacle ``centre`` to the predicted positions (N, 2).

    A prediction on the centre itself takes the previous row's normal (or +x for the first).
    """
    P = np.atleast_2d(np.asarray(p_pred, dtype=np.float64))[:, :2]
    d = P - np.asarray(centre, dtype=np.float64)[None, :2]
    n = np.linalg.norm(d, axis=1)
    out = np.empty_like(d)
    prev = np.array([1.0, 0.0])
    for i in range(d.shape[0]):
        if n[i] > 1e-9:
            prev = d[i] / n[i]
        out[i] = prev
    return out


def biased_normals(
    p_pred: ArrayLike,
    centre: ArrayLike,
    tangents: ArrayLike,
    side: float,
    gain: float,
    r_eff: ArrayLike,
) -> FloatArray:
    """Half-space normals (N, 2) turned sideways when the path runs head-on into the obstacle.

    The thesis' normal ``e_r`` (obstacle to predicted position, :func:`halfspace_normals`)
    makes a wall *across* the path when the path goes through the obstacle (the lemniscate's
    crossing): the plan stops in front of it, a deadlock. Any unit normal gives a safe
    (conservative) half space, so ``e_r`` is turned towards ``side`` (+1: pass on the path's
    left, -1: right) by ``atan(gain h^2)``, ``h = max(0, -e_r . t)`` the head-on measure
    (``t`` the path's unit tangent (N, 2+) at the predicted progress), but never so far that
    the predicted point itself leaves the half space (``|d| cos(angle) >= r_eff``, (N,) [m]):
    the wall tilts, the plan slides round the obstacle, and once alongside (``h = 0``) the
    normal is radial again. ``gain = 0`` is the thesis' normal.
    """
    P = np.atleast_2d(np.asarray(p_pred, dtype=np.float64))[:, :2]
    er = halfspace_normals(P, centre)
    dist = np.linalg.norm(P - np.asarray(centre, dtype=np.float64)[None, :2], axis=1)
    T = np.atleast_2d(np.asarray(tangents, dtype=np.float64))[:, :2]
    T = T / np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-12)
    n = side * np.stack([-T[:, 1], T[:, 0]], axis=1)
    head = np.maximum(0.0, -np.einsum("ij,ij->i", er, T))
    limit = np.arccos(np.clip(np.asarray(r_eff, dtype=np.float64) / np.maximum(dist, 1e-12), 0, 1))
    ang = np.minimum(np.arctan(gain * head**2), limit)
    m = np.stack([-er[:, 1], er[:, 0]], axis=1)
    m *= np.where(np.einsum("ij,ij->i", m, n) >= 0.0, 1.0, -1.0)[:, None]
    out: FloatArray = np.cos(ang)[:, None] * er + np.sin(ang)[:, None] * m
    return out


def inactive_params(n: int) -> FloatArray:
    """Parameters (n, N_OBST_PARAMS) of an unused obstacle slot: ``h = 1000 >= 0`` always."""
    out = np.zeros((n, N_OBST_PARAMS))
    out[:, 4] = -_INACTIVE_OFFSET  # r_eff: h = 0 - (-1000)
    out[:, 8] = 1.0  # w_lin
    return out


def obstacle_params(
    obstacles: Sequence[Obstacle],
    p_pred: ArrayLike,
    sigma: ArrayLike,
    *,
    kind: str,
    delta: float,
    r_quad: float,
    max_obstacles: int,
    tangents: ArrayLike | None = None,
    sides: Sequence[float] | None = None,
    bias: float = 0.0,
    extra_clearance: ArrayLike = 0.0,
) -> FloatArray:
    """Solver parameters (N, max_obstacles * N_OBST_PARAMS) for N predicted positions.

    ``p_pred`` (N, 2+) the linearisation points (the previous plan, shifted), ``sigma``
    (N, 2, 2) their position covariances [m^2], ``kind`` ``"gaussian"`` or ``"ellipsoidal"``.
    With ``tangents`` (N, 2+), ``sides`` (one per obstacle) and ``bias > 0`` the Gaussian
    normals are :func:`biased_normals`. ``extra_clearance`` (scalar or (N,)) [m] is added to
    ``b = r_quad + r_obst`` at each point (the sampling margin of
    :func:`companion.mpcc.tightening.sampling_margin`).
    """
    if kind not in ("gaussian", "ellipsoidal"):
        raise ValueError(f"kind = {kind!r}: allowed values are ['gaussian', 'ellipsoidal']")
    if len(obstacles) > max_obstacles:
        raise ValueError(
            f"{len(obstacles)} obstacles: the solver was built for at most {max_obstacles}"
        )
    P = np.atleast_2d(np.asarray(p_pred, dtype=np.float64))[:, :2]
    S = np.asarray(sigma, dtype=np.float64).reshape(P.shape[0], 2, 2)
    n = P.shape[0]
    extra = np.broadcast_to(np.asarray(extra_clearance, dtype=np.float64), (n,))
    if not np.all(np.isfinite(extra) & (extra >= 0)):
        raise ValueError("extra_clearance: must be finite and >= 0 m")
    blocks: list[FloatArray] = []
    for ob in obstacles:
        out = np.zeros((n, N_OBST_PARAMS))
        out[:, 0], out[:, 1] = ob.x, ob.y
        b = r_quad + ob.radius + extra
        if kind == "gaussian":
            a = halfspace_normals(P, ob.centre)
            r_eff = b + chance_margin(a, S, delta)
            if tangents is not None and sides is not None and bias > 0:
                a = biased_normals(P, ob.centre, tangents, sides[len(blocks)], bias, r_eff)
                r_eff = b + chance_margin(a, S, delta)
            out[:, 2:4] = a
            out[:, 4] = r_eff
            out[:, 8] = 1.0
        else:
            M, scale = ellipsoid_matrix(S, delta, b)
            out[:, 4] = scale
            out[:, 5], out[:, 6], out[:, 7] = M[:, 0, 0], M[:, 0, 1], M[:, 1, 1]
            out[:, 9] = 1.0
        blocks.append(out)
    blocks.extend(inactive_params(n) for _ in range(max_obstacles - len(obstacles)))
    return np.hstack(blocks)


def constraint_values(params: ArrayLike, p: ArrayLike) -> FloatArray:
    """NumPy ``h`` (N, n_slots) [m] of :func:`casadi_rows` at positions ``p`` (N, 2+).

    ``h >= 0`` is the constraint without slack (feasible, clear of the obstacle).
    """
    Pm = np.atleast_2d(np.asarray(params, dtype=np.float64))
    P = np.atleast_2d(np.asarray(p, dtype=np.float64))[:, :2]
    slots = Pm.shape[1] // N_OBST_PARAMS
    out = np.empty((P.shape[0], slots))
    for j in range(slots):
        q = Pm[:, j * N_OBST_PARAMS : (j + 1) * N_OBST_PARAMS]
        d = P - q[:, 0:2]
        lin = np.einsum("ij,ij->i", q[:, 2:4], d) - q[:, 4]
        quad = q[:, 5] * d[:, 0] ** 2 + 2 * q[:, 6] * d[:, 0] * d[:, 1] + q[:, 7] * d[:, 1] ** 2
        ell = q[:, 4] * (np.sqrt(quad + ELLIPSE_EPS) - 1.0)
        out[:, j] = q[:, 8] * lin + q[:, 9] * ell
    return out


def casadi_rows(p_xy: Any, params: Any, n_slots: int) -> Any:
    """CasADi ``h`` (n_slots, 1) at position ``p_xy`` (2,) for one stage's ``params``."""
    rows = []
    for j in range(n_slots):
        q = params[j * N_OBST_PARAMS : (j + 1) * N_OBST_PARAMS]
        dx, dy = p_xy[0] - q[0], p_xy[1] - q[1]
        lin = q[2] * dx + q[3] * dy - q[4]
        quad = q[5] * dx * dx + 2 * q[6] * dx * dy + q[7] * dy * dy
        ell = q[4] * (ca.sqrt(quad + ELLIPSE_EPS) - 1.0)
        rows.append(q[8] * lin + q[9] * ell)
    return ca.vertcat(*rows)
