"""Active-learning exploration: candidate grid, suppression, TSP order, stopping, baselines."""

from __future__ import annotations

import itertools
import math
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import ArrayLike

from companion.explore.active import (
    EXACT_TSP_MAX_POINTS,
    ExploreConfig,
    ExploreError,
    candidate_grid,
    combined_two_sigma,
    initial_points,
    lawnmower,
    lemniscate_waypoints,
    map_uncertainty,
    order_points,
    path_length,
    plan_iteration,
    select_points,
)
from tests.gp_maps import small_map


class FakeMap:
    """Variance grows with the distance from visited points (a caricature of a GP)."""

    def __init__(self, visited: ArrayLike, scale: float = 1.0, floor: float = 0.0) -> None:
        self.visited = np.atleast_2d(np.asarray(visited, dtype=np.float64))
        self.scale = scale
        self.floor = floor

    def predict(
        self, xy: ArrayLike, *, include_noise: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        X = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        d = np.min(np.linalg.norm(X[:, None, :] - self.visited[None], axis=2), axis=1)
        v = self.floor + self.scale * (1.0 - np.exp(-(d**2) / 8.0))
        return np.zeros((len(X), 2)), np.column_stack([v, 0.5 * v])


# -- grid and uncertainty -----------------------------------------------------------------------


def test_default_grid_covers_the_environment() -> None:
    C = candidate_grid()
    assert C.shape == (41 * 41, 2)
    assert C.min(axis=0).tolist() == [-10.0, -10.0] and C.max(axis=0).tolist() == [10.0, 10.0]


def test_grid_is_configurable() -> None:
    C = candidate_grid((0.0, 4.0, -1.0, 1.0), 1.0)
    assert C.shape == (5 * 3, 2)
    with pytest.raises(ExploreError, match="bounds"):
        candidate_grid((1.0, 0.0, 0.0, 1.0))
    with pytest.raises(ExploreError, match="resolution"):
        candidate_grid(resolution=0.0)


def test_combined_two_sigma() -> None:
    var = np.array([[0.25, 1.0], [4.0, 0.0]])
    np.testing.assert_allclose(combined_two_sigma(var, "max"), [2.0, 4.0])
    np.testing.assert_allclose(combined_two_sigma(var, "sum"), [3.0, 4.0])
    with pytest.raises(ExploreError, match="combine"):
        combined_two_sigma(var, "mean")  # type: ignore[arg-type]


# -- selection ------------------------------------------------------------------------------------


def test_selection_returns_n_points_outside_the_radius() -> None:
    C = candidate_grid()
    u = map_uncertainty(FakeMap([(0.0, 0.0), (5.0, 5.0)]), C)
    sel = select_points(C, u, n_points=10, radius=2.0)
    assert sel.points.shape == (10, 2) and len(set(sel.indices.tolist())) == 10
    D = np.linalg.norm(sel.points[:, None] - sel.points[None], axis=2)
    assert D[np.triu_indices(10, 1)].min() > 2.0
    assert sel.two_sigma[0] == pytest.approx(u.max())
    assert np.all(np.diff(sel.two_sigma) <= 1e-12)  # greedy: non-increasing


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 12),
    st.floats(0.0, 6.0),
)
def test_selection_is_greedy_with_suppression(seed: int, n_points: int, radius: float) -> None:
    rng = np.random.default_rng(seed)
    C = rng.uniform(-10, 10, (150, 2))
    u = rng.uniform(0, 3, 150)
    sel = select_points(C, u, n_points, radius)
    alive = np.ones(150, dtype=bool)
    for i in sel.indices:
        assert alive[i] and u[i] == np.max(u[alive])  # the most uncertain one left
        alive &= np.linalg.norm(C - C[i], axis=1) > radius
        alive[i] = False
    assert len(sel.indices) == n_points or not alive.any()


def test_selection_stops_when_everything_is_suppressed() -> None:
    C = candidate_grid((0.0, 2.0, 0.0, 2.0), 0.5)
    sel = select_points(C, np.ones(len(C)), n_points=10, radius=5.0)
    assert len(sel.points) == 1


def test_selection_rejects_mismatched_inputs() -> None:
    with pytest.raises(ExploreError, match="uncertainty"):
        select_points(np.zeros((3, 2)), np.zeros(2))


# -- ordering -------------------------------------------------------------------------------------


def brute_force_length(start: np.ndarray, P: np.ndarray) -> float:
    return min(path_length(start, P[list(perm)]) for perm in itertools.permutations(range(len(P))))


@pytest.mark.parametrize("k", [1, 2, 5, 7])
def test_order_is_the_shortest_open_path(k: int) -> None:
    rng = np.random.default_rng(k)
    start = rng.uniform(-10, 10, 2)
    P = rng.uniform(-10, 10, (k, 2))
    order, length = order_points(start, P)
    assert sorted(order.tolist()) == list(range(k))
    assert length == pytest.approx(path_length(start, P[order]))
    assert length == pytest.approx(brute_force_length(start, P))


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, EXACT_TSP_MAX_POINTS + 8))
def test_order_is_a_permutation_no_longer_than_naive(seed: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    start = rng.uniform(-10, 10, 2)
    P = rng.uniform(-10, 10, (k, 2))
    order, length = order_points(start, P)
    assert sorted(order.tolist()) == list(range(k))
    assert length == pytest.approx(path_length(start, P[order]))
    assert length <= path_length(start, P) + 1e-9


def test_order_of_nothing() -> None:
    order, length = order_points((0.0, 0.0), np.zeros((0, 2)))
    assert order.size == 0 and length == 0.0


def test_order_points_on_a_line_is_monotone() -> None:
    P = np.array([[3.0, 0.0], [1.0, 0.0], [4.0, 0.0], [2.0, 0.0]])
    order, length = order_points((0.0, 0.0), P)
    assert P[order, 0].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert length == pytest.approx(4.0)


# -- one iteration and the stopping rule ----------------------------------------------------------


def test_plan_iteration() -> None:
    cfg = ExploreConfig(threshold=1.0)
    plan = plan_iteration(FakeMap([(-5.0, -5.0)], scale=4.0), (-5.0, -5.0), cfg)
    assert not plan.done
    assert plan.waypoints.shape == (10, 2)
    assert plan.max_two_sigma == pytest.approx(2.0 * math.sqrt(4.0 * (1 - math.exp(-450 / 8))))
    assert plan.path_length == pytest.approx(path_length((-5.0, -5.0), plan.waypoints))
    assert plan.path_length <= path_length((-5.0, -5.0), plan.selection.points) + 1e-9
    assert np.all(np.abs(plan.waypoints) <= 10.0)


def test_stopping_rule() -> None:
    cfg = ExploreConfig(threshold=1.0)
    calm = FakeMap([(0.0, 0.0)], scale=0.1, floor=0.01)  # 2 sigma <= 2 sqrt(0.11) = 0.66
    plan = plan_iteration(calm, (0.0, 0.0), cfg)
    assert plan.done and plan.waypoints.shape == (0, 2)
    assert plan.max_two_sigma < 1.0


def test_config_validation() -> None:
    with pytest.raises(ExploreError, match="radius"):
        ExploreConfig(radius=-1.0)
    with pytest.raises(ExploreError, match="combine"):
        ExploreConfig(combine="mean")  # type: ignore[arg-type]
    with pytest.raises(ExploreError, match="n_points"):
        ExploreConfig(n_points=0)


def test_works_with_an_exported_gp_map() -> None:
    """A GPMap whose variational covariance shrinks at its inducing points: the most
    uncertain candidates lie away from them."""
    points = np.random.default_rng(0).uniform(-3, 3, (6, 2))
    gp = small_map("rbf", points, 0.05)
    plan = plan_iteration(gp, (0.0, 0.0), ExploreConfig(threshold=0.5))
    assert len(plan.waypoints) == 10
    dmin = np.min(np.linalg.norm(plan.waypoints[:, None] - points[None], axis=2), axis=1)
    assert dmin.min() > 3.0


# -- initial points and baselines -----------------------------------------------------------------


def test_initial_points_are_reproducible_and_inside() -> None:
    a = initial_points(10, seed=3)
    b = initial_points(10, seed=3)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (10, 2) and np.all(np.abs(a) <= 9.0)
    assert not np.array_equal(a, initial_points(10, seed=4))


def test_lawnmower_sweeps_the_area() -> None:
    W = lawnmower(spacing=2.0, margin=1.0)
    assert W.shape == (20, 2)
    assert W[0].tolist() == [-9.0, -9.0]
    ys = np.unique(W[:, 1])
    assert len(ys) == 10 and np.all(np.diff(ys) <= 2.0 + 1e-9)
    assert np.all(W[0::2, 1] == W[1::2, 1])  # each lane is one y
    assert np.all(np.abs(W) <= 9.0)
    # the sweep's length: 10 lanes of 18 m plus 9 turns of 2 m
    assert path_length(W[0], W[1:]) == pytest.approx(10 * 18 + 9 * 2)


def test_lemniscate_waypoints() -> None:
    W = lemniscate_waypoints(half_width=8.0, n_points=64)
    assert W.shape == (64, 2)
    assert W[0].tolist() == pytest.approx([8.0, 0.0])
    assert np.abs(W[:, 0]).max() == pytest.approx(8.0)
    assert np.abs(W[:, 1]).max() <= 4.0 + 1e-9
    B = lemniscate_waypoints(half_width=4.0, kind="bernoulli", centre=(1.0, 2.0))
    assert B[0].tolist() == pytest.approx([5.0, 2.0])
    with pytest.raises(ExploreError, match="half_width"):
        lemniscate_waypoints(half_width=0.0)


def test_order_without_python_tsp_falls_back_to_two_opt(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "python_tsp.exact", None)  # import raises ImportError
    rng = np.random.default_rng(2)
    start, P = rng.uniform(-10, 10, 2), rng.uniform(-10, 10, (8, 2))
    order, length = order_points(start, P)
    assert sorted(order.tolist()) == list(range(8))
    assert length <= path_length(start, P) + 1e-9
    assert length <= 1.1 * brute_force_length(start, P)
