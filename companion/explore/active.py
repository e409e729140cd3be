"""Active-learning exploration of the wind map (thesis section 2-2-3), plus two baselines.

One iteration, given the current map and the vehicle's position:

1. Uncertainty on a predefined candidate grid over the environment (default 20 m x 20 m,
   ``[-10, 10]^2``, 0.5 m spacing): the thesis' 2-sigma measure, combined over the two outputs
   (d_vx, d_vy) by ``combine``:
   ``"max"`` (default): ``max(2 sigma_x, 2 sigma_y)``, so the stopping threshold reads "every
   component's 2-sigma below the threshold" in the outputs' own unit [m/s^2];
   ``"sum"``: ``2 sigma_x + 2 sigma_y`` (rewards points uncertain in both).
   The latent (noise-free) variance is used: exploring cannot reduce the noise.
2. Greedy selection with suppression: take the most uncertain candidate, discard every
   candidate within ``radius`` (2 m) of it, repeat until ``n_points`` (10) are chosen or no
   candidate is left (then fewer are returned).
3. Order: the shortest *open* path from the current position through all chosen points (no
   return), a travelling-salesman problem. Up to :data:`EXACT_TSP_MAX_POINTS` points it is
   solved exactly (python-tsp's Held-Karp dynamic programming: 10 points + start take 30 ms,
   12 take 0.2 s); beyond, or without python-tsp installed (it is in the ``gp`` extra, not a
   core dependency), nearest neighbour followed by 2-opt (deterministic, a local optimum).
4. Stopping rule: stop exploring when the maximum combined 2-sigma over the grid is below
   ``threshold`` (thesis: 1 m/s^2 for the x-fan field, 1.5 for crossing fans).

Baselines (thesis Table 2-1): a structured lawnmower sweep and a lemniscate, as waypoints.

Everything here is a pure function of its arguments (no flying, no randomness, no I/O). The
map is anything with ``predict(xy) -> (mean (N, 2), var (N, 2))``, e.g.
:class:`companion.gp.model.GPMap`.
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass
from typing import Final, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.errors import CompanionError

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
Combine = Literal["max", "sum"]
Bounds = tuple[float, float, float, float]
"""``(x_min, x_max, y_min, y_max)`` [m, ENU]."""

ENVIRONMENT: Final[Bounds] = (-10.0, 10.0, -10.0, 10.0)
"""The thesis' 20 m x 20 m environment [m]."""
EXACT_TSP_MAX_POINTS: Final = 12
"""Largest number of points (excluding the start) ordered by the exact solver."""


class ExploreError(CompanionError, ValueError):
    """Bad exploration arguments (bounds, sizes, shapes); the message carries the value."""


class UncertaintyMap(Protocol):
    """What exploration needs from a map: mean and (latent) variance at positions."""

    def predict(
        self, xy: ArrayLike, *, include_noise: bool = False
    ) -> tuple[FloatArray, FloatArray]: ...


@dataclass(frozen=True, slots=True)
class ExploreConfig:
    """Active-learning settings (defaults: thesis section 2-2-3 and 2-4-3)."""

    bounds: Bounds = ENVIRONMENT
    resolution: float = 0.5
    n_points: int = 10
    radius: float = 2.0
    threshold: float = 1.0
    combine: Combine = "max"

    def __post_init__(self) -> None:
        _check_bounds(self.bounds)
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise ExploreError(f"resolution = {self.resolution!r}: must be > 0 m")
        if self.n_points < 1:
            raise ExploreError(f"n_points = {self.n_points!r}: must be >= 1")
        if not (math.isfinite(self.radius) and self.radius >= 0):
            raise ExploreError(f"radius = {self.radius!r}: must be >= 0 m")
        if not (math.isfinite(self.threshold) and self.threshold > 0):
            raise ExploreError(f"threshold = {self.threshold!r}: must be > 0 m/s^2")
        if self.combine not in ("max", "sum"):
            raise ExploreError(f"combine = {self.combine!r}: allowed values are ['max', 'sum']")


@dataclass(frozen=True, slots=True)
class Selection:
    """Chosen points (k, 2) [m] in selection order, their combined 2-sigma (k,) [m/s^2] and
    their indices into the candidate array."""

    points: FloatArray
    two_sigma: FloatArray
    indices: IntArray


@dataclass(frozen=True, slots=True)
class ExplorationPlan:
    """One active-learning iteration.

    ``waypoints`` (k, 2) [m]: the chosen points in flying order (start excluded);
    ``path_length`` [m] from ``start`` through them; ``max_two_sigma`` / ``mean_two_sigma``
    [m/s^2] the combined uncertainty over the grid; ``done``: the stopping rule holds (then
    ``waypoints`` is empty).
    """

    waypoints: FloatArray
    path_length: float
    max_two_sigma: float
    mean_two_sigma: float
    done: bool
    selection: Selection


def _check_bounds(bounds: Bounds) -> None:
    if len(bounds) != 4 or not all(math.isfinite(b) for b in bounds):
        raise ExploreError(f"bounds = {bounds!r}: expected finite (x_min, x_max, y_min, y_max)")
    if not (bounds[0] < bounds[1] and bounds[2] < bounds[3]):
        raise ExploreError(f"bounds = {bounds!r}: need x_min < x_max and y_min < y_max")


def _xy(a: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or not np.all(np.isfinite(arr)):
        raise ExploreError(f"{name} has shape {arr.shape}: expected finite (N, 2)")
    return arr


def _point(a: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64).reshape(-1)
    if arr.shape[0] < 2 or not np.all(np.isfinite(arr[:2])):
        raise ExploreError(f"{name} = {a!r}: expected a finite (x, y) [m]")
    return arr[:2].copy()


def candidate_grid(bounds: Bounds = ENVIRONMENT, resolution: float = 0.5) -> FloatArray:
    """The candidate points (M, 2) [m]: a regular grid over ``bounds``, edges included."""
    _check_bounds(bounds)
    if not (math.isfinite(resolution) and resolution > 0):
        raise ExploreError(f"resolution = {resolution!r}: must be > 0 m")
    nx = math.floor((bounds[1] - bounds[0]) / resolution + 1e-9) + 1
    ny = math.floor((bounds[3] - bounds[2]) / resolution + 1e-9) + 1
    gx = bounds[0] + resolution * np.arange(nx)
    gy = bounds[2] + resolution * np.arange(ny)
    X, Y = np.meshgrid(gx, gy, indexing="xy")
    return np.column_stack([X.ravel(), Y.ravel()])


def combined_two_sigma(var: ArrayLike, combine: Combine = "max") -> FloatArray:
    """Combined 2-sigma (N,) [m/s^2] from per-output variances (N, 2) (module docstring)."""
    v = np.asarray(var, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 2:
        raise ExploreError(f"var has shape {v.shape}: expected (N, 2)")
    two_sigma = 2.0 * np.sqrt(np.maximum(v, 0.0))
    if combine == "max":
        out: FloatArray = two_sigma.max(axis=1)
    elif combine == "sum":
        out = two_sigma.sum(axis=1)
    else:
        raise ExploreError(f"combine = {combine!r}: allowed values are ['max', 'sum']")
    return out


def map_uncertainty(
    gp: UncertaintyMap, candidates: ArrayLike, combine: Combine = "max"
) -> FloatArray:
    """Combined latent 2-sigma (M,) [m/s^2] of ``gp`` at ``candidates`` (M, 2)."""
    _, var = gp.predict(_xy(candidates, "candidates"), include_noise=False)
    return combined_two_sigma(var, combine)


def select_points(
    candidates: ArrayLike, uncertainty: ArrayLike, n_points: int = 10, radius: float = 2.0
) -> Selection:
    """Greedy max-uncertainty selection with suppression radius ``radius`` [m].

    Ties go to the lowest candidate index (deterministic). Returns at most ``n_points``; fewer
    when every remaining candidate lies within ``radius`` of a chosen one.
    """
    C = _xy(candidates, "candidates")
    u = np.asarray(uncertainty, dtype=np.float64).reshape(-1)
    if u.shape[0] != C.shape[0]:
        raise ExploreError(f"uncertainty has {u.shape[0]} values for {C.shape[0]} candidates")
    if n_points < 1:
        raise ExploreError(f"n_points = {n_points!r}: must be >= 1")
    if not (math.isfinite(radius) and radius >= 0):
        raise ExploreError(f"radius = {radius!r}: must be >= 0 m")
    alive = np.isfinite(u)
    chosen: list[int] = []
    r2 = radius * radius
    while len(chosen) < n_points and alive.any():
        masked = np.where(alive, u, -np.inf)
        i = int(np.argmax(masked))
        chosen.append(i)
        d2 = np.sum((C - C[i]) ** 2, axis=1)
        alive &= d2 > r2
        alive[i] = False
    idx = np.asarray(chosen, dtype=np.intp)
    return Selection(C[idx].copy(), u[idx].copy(), idx)


def path_length(start: ArrayLike, points: ArrayLike) -> float:
    """Length [m] of the open polyline ``start -> points[0] -> points[1] -> ...``."""
    P = np.asarray(points, dtype=np.float64)
    if P.size == 0:
        return 0.0
    nodes = np.vstack([_point(start, "start"), _xy(P, "points")])
    return float(np.sum(np.linalg.norm(np.diff(nodes, axis=0), axis=1)))


def _open_path_matrix(start: FloatArray, P: FloatArray) -> FloatArray:
    nodes = np.vstack([start, P])
    D = np.linalg.norm(nodes[:, None, :] - nodes[None, :, :], axis=2)
    D[:, 0] = 0.0  # returning to the start is free: the closed tour is the open path
    out: FloatArray = D
    return out


def _tour_cost(D: FloatArray, tour: list[int]) -> float:
    return float(sum(D[a, b] for a, b in itertools.pairwise(tour)))


def _nearest_neighbour_two_opt(D: FloatArray) -> list[int]:
    """Open path from node 0: nearest neighbour, then 2-opt to a local optimum."""
    n = D.shape[0]
    tour = [0]
    left = set(range(1, n))
    while left:
        last = tour[-1]
        nxt = min(left, key=lambda j: (D[last, j], j))
        tour.append(nxt)
        left.remove(nxt)
    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            for j in range(i + 1, n):
                # reverse tour[i..j]; the open end after j has no edge
                a, b = tour[i - 1], tour[i]
                c = tour[j]
                before = D[a, b] + (D[c, tour[j + 1]] if j + 1 < n else 0.0)
                after = D[a, c] + (D[b, tour[j + 1]] if j + 1 < n else 0.0)
                if after < before - 1e-12:
                    tour[i : j + 1] = tour[i : j + 1][::-1]
                    improved = True
    return tour


def _exact_tour(D: FloatArray) -> list[int] | None:
    """Held-Karp through python-tsp (the ``gp`` extra); None when it is not installed."""
    try:
        from python_tsp.exact import solve_tsp_dynamic_programming
    except ImportError:
        log.warning("python-tsp not installed: ordering waypoints with 2-opt instead")
        return None
    tour_raw, _ = solve_tsp_dynamic_programming(D)
    return [int(i) for i in tour_raw]


def order_points(start: ArrayLike, points: ArrayLike) -> tuple[IntArray, float]:
    """Shortest open-path order through ``points`` (k, 2) from ``start`` (x, y) [m].

    Returns ``(order, length)``: a permutation of ``range(k)`` and the path length [m]
    (start to the last point, no return). Exact for ``k <= EXACT_TSP_MAX_POINTS``.
    """
    s = _point(start, "start")
    P = np.asarray(points, dtype=np.float64)
    if P.size == 0:
        return np.zeros(0, dtype=np.intp), 0.0
    P = _xy(P, "points")
    k = P.shape[0]
    if k == 1:
        return np.zeros(1, dtype=np.intp), float(np.linalg.norm(P[0] - s))
    D = _open_path_matrix(s, P)
    tour = _exact_tour(D) if k <= EXACT_TSP_MAX_POINTS else None
    if tour is None:
        tour = _nearest_neighbour_two_opt(D)
    if tour[0] != 0:  # a closed-tour solver may rotate; node 0 is the start
        r = tour.index(0)
        tour = tour[r:] + tour[:r]
    order = np.asarray([i - 1 for i in tour[1:]], dtype=np.intp)
    return order, _tour_cost(D, tour)


def plan_iteration(gp: UncertaintyMap, start: ArrayLike, config: ExploreConfig) -> ExplorationPlan:
    """One active-learning iteration (module docstring): uncertainty, stop?, select, order."""
    C = candidate_grid(config.bounds, config.resolution)
    u = map_uncertainty(gp, C, config.combine)
    u_max, u_mean = float(u.max()), float(u.mean())
    if u_max < config.threshold:
        empty = Selection(np.zeros((0, 2)), np.zeros(0), np.zeros(0, dtype=np.intp))
        return ExplorationPlan(np.zeros((0, 2)), 0.0, u_max, u_mean, True, empty)
    sel = select_points(C, u, config.n_points, config.radius)
    order, length = order_points(start, sel.points)
    return ExplorationPlan(sel.points[order], length, u_max, u_mean, False, sel)


def initial_points(
    n_points: int, bounds: Bounds = ENVIRONMENT, margin: float = 1.0, *, seed: int = 0
) -> FloatArray:
    """``n_points`` (n, 2) [m] for the first flight, before any map exists: a scrambled
    Halton sequence (well spread for any n, reproducible from ``seed``) inside ``bounds``
    shrunk by ``margin``. (The thesis samples "N initial points" without saying how.)"""
    from scipy.stats import qmc

    _check_bounds(bounds)
    x0, x1, y0, y1 = bounds[0] + margin, bounds[1] - margin, bounds[2] + margin, bounds[3] - margin
    if not (x0 < x1 and y0 < y1):
        raise ExploreError(f"margin = {margin!r} leaves no area inside bounds {bounds!r}")
    if n_points < 1:
        raise ExploreError(f"n_points = {n_points!r}: must be >= 1")
    u = qmc.Halton(d=2, scramble=True, seed=np.random.default_rng(seed)).random(n_points)
    return np.column_stack([x0 + (x1 - x0) * u[:, 0], y0 + (y1 - y0) * u[:, 1]])


# -- baselines ------------------------------------------------------------------------------


def lawnmower(
    bounds: Bounds = ENVIRONMENT, spacing: float = 2.0, margin: float = 1.0
) -> FloatArray:
    """Structured sweep (boustrophedon) waypoints (K, 2) [m]: lanes along x, ``spacing`` [m]
    apart in y, inside ``bounds`` shrunk by ``margin`` [m]; starts at (x_min, y_min).

    Lanes are as evenly spaced as fits: ``ceil(height / spacing) + 1`` of them.
    """
    _check_bounds(bounds)
    if not (math.isfinite(spacing) and spacing > 0):
        raise ExploreError(f"spacing = {spacing!r}: must be > 0 m")
    x0, x1, y0, y1 = bounds[0] + margin, bounds[1] - margin, bounds[2] + margin, bounds[3] - margin
    if not (x0 < x1 and y0 <= y1):
        raise ExploreError(f"margin = {margin!r} leaves no area inside bounds {bounds!r}")
    lanes = math.ceil((y1 - y0) / spacing - 1e-9) + 1 if y1 > y0 else 1
    ys = np.linspace(y0, y1, lanes)
    pts: list[tuple[float, float]] = []
    for i, y in enumerate(ys):
        a, b = (x0, x1) if i % 2 == 0 else (x1, x0)
        pts += [(a, float(y)), (b, float(y))]
    return np.asarray(pts, dtype=np.float64)


def lemniscate_waypoints(
    half_width: float = 8.0,
    centre: tuple[float, float] = (0.0, 0.0),
    n_points: int = 64,
    kind: Literal["bernoulli", "gerono"] = "gerono",
) -> FloatArray:
    """Figure-eight waypoints (n, 2) [m], one lap, equally spaced in the curve parameter.

    ``"gerono"`` (default, fuller lobes for coverage): ``a (cos t, sin t cos t)``;
    ``"bernoulli"``: the same over ``1 + sin^2 t`` (as :class:`companion.path.paths.Lemniscate`).
    Starts at ``centre + (a, 0)``; the last point precedes the first (closed path).
    """
    if not (math.isfinite(half_width) and half_width > 0):
        raise ExploreError(f"half_width = {half_width!r}: must be > 0 m")
    if n_points < 4:
        raise ExploreError(f"n_points = {n_points!r}: must be >= 4")
    if kind not in ("bernoulli", "gerono"):
        raise ExploreError(f"kind = {kind!r}: allowed values are ['bernoulli', 'gerono']")
    t = 2.0 * math.pi * np.arange(n_points) / n_points
    x, y = half_width * np.cos(t), half_width * np.sin(t) * np.cos(t)
    if kind == "bernoulli":
        den = 1.0 + np.sin(t) ** 2
        x, y = x / den, y / den
    return np.column_stack([centre[0] + x, centre[1] + y])
