"""Reference paths: arc-length parameterisation, known lengths, CasADi equivalence, tracking."""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np
import pytest
import scipy.integrate
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.path.paths import (
    Lemniscate,
    Path,
    Polyline,
    SplinePath,
    TrackingReference,
    square,
)

LEMNISCATE_CONSTANT = math.gamma(0.25) ** 2 / (2.0 * math.sqrt(2.0 * math.pi))  # 2.62205755...

PATHS: dict[str, Path] = {
    "bernoulli": Lemniscate(4.0, "bernoulli"),
    "gerono": Lemniscate(3.0, "gerono", centre=(1.0, -2.0), z=1.5),
    "square": square(4.0),
    "square_smooth": square(4.0, corner_radius=0.5),
    "spline_open": SplinePath([(0, 0), (2, 1), (4, 0), (6, -2)]),
    "spline_closed": SplinePath([(0, 0), (4, 0), (4, 4), (0, 4)], closed=True),
    "polyline_3d": Polyline([(0, 0, 0), (2, 0, 1), (2, 2, 1)]),
    "polyline_smooth": Polyline([(0, 0), (2, 0), (2, 2), (4, 3)], corner_radius=0.3),
}
SMOOTH = ["bernoulli", "gerono", "spline_open", "spline_closed"]


@pytest.fixture(params=sorted(PATHS))
def path(request: pytest.FixtureRequest) -> Path:
    return PATHS[request.param]


def test_bernoulli_length_closed_form() -> None:
    for a in (1.0, 4.0, 7.5):
        length = Lemniscate(a, "bernoulli").length
        assert length == pytest.approx(2.0 * LEMNISCATE_CONSTANT * a, rel=1e-10)


def test_gerono_length_against_adaptive_quadrature() -> None:
    a = 4.0
    speed = lambda t: a * math.hypot(math.sin(t), math.cos(2 * t))  # noqa: E731
    length, _ = scipy.integrate.quad(speed, 0.0, 2 * math.pi, epsabs=1e-13, epsrel=1e-13, limit=200)
    assert Lemniscate(a, "gerono").length == pytest.approx(length, rel=1e-10)


@pytest.mark.parametrize("kind", ["bernoulli", "gerono"])
def test_lemniscate_known_points(kind: str) -> None:
    lem = Lemniscate(4.0, kind)  # type: ignore[arg-type]
    np.testing.assert_allclose(lem.position(0.0), [4, 0, 0], atol=1e-12)
    np.testing.assert_allclose(lem.position(lem.length), [4, 0, 0], atol=1e-12)
    np.testing.assert_allclose(lem.position(lem.length / 4), [0, 0, 0], atol=1e-9)  # crossing
    np.testing.assert_allclose(lem.position(lem.length / 2), [-4, 0, 0], atol=1e-9)
    np.testing.assert_allclose(lem.tangent(0.0), [0, 1, 0], atol=1e-12)
    # curvature at the tip: 3/a (Bernoulli), 1/a (Gerono), pointing at the centre
    k = 3.0 / 4.0 if kind == "bernoulli" else 1.0 / 4.0
    np.testing.assert_allclose(lem.curvature(0.0), [-k, 0, 0], atol=1e-9)


def test_square_perimeter_and_corners() -> None:
    sq = square(4.0)
    assert sq.length == pytest.approx(16.0, abs=1e-12)
    corners = sq.position([0.0, 4.0, 8.0, 12.0, 16.0])
    np.testing.assert_allclose(
        corners, [[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0], [-2, -2, 0]]
    )
    np.testing.assert_allclose(sq.tangent(2.0), [1, 0, 0])
    np.testing.assert_allclose(sq.tangent(6.0), [0, 1, 0])


@pytest.mark.parametrize("r", [0.1, 0.5, 1.0, 2.0])
def test_smoothed_square_perimeter(r: float) -> None:
    sq = square(4.0, corner_radius=r)
    assert sq.length == pytest.approx(16.0 - 8.0 * r + 2.0 * math.pi * r, rel=1e-12)
    s = np.linspace(0.0, sq.length, 4001)
    assert np.all(np.abs(sq.position(s)[:, :2]) <= 2.0 + 1e-12)
    k = np.linalg.norm(sq.curvature(s), axis=1)
    assert k.max() == pytest.approx(1.0 / r, rel=1e-9)


def test_smoothing_too_large_raises() -> None:
    with pytest.raises(ValueError, match="corner_radius"):
        square(4.0, corner_radius=2.5)
    with pytest.raises(ValueError, match="waypoints"):
        Polyline([(0, 0)])
    with pytest.raises(ValueError, match="distinct"):
        SplinePath([(0, 0), (0, 0), (1, 1)])


def test_start_and_end(path: Path) -> None:
    p0, pL = path.position(0.0), path.position(path.length)
    if path.closed:
        np.testing.assert_allclose(p0, pL, atol=1e-9)
    wp = getattr(path, "waypoints", None)
    if wp is not None and not (isinstance(path, Polyline) and path.corner_radius > 0):
        np.testing.assert_allclose(p0, wp[0], atol=1e-9)
        if not path.closed:
            np.testing.assert_allclose(pL, wp[-1], atol=1e-9)


def test_tangent_is_unit_and_is_the_derivative(path: Path) -> None:
    s = np.linspace(0.0, path.length, 997)[1:-1] + 1e-3  # avoid corner knots
    T = path.tangent(s)
    np.testing.assert_allclose(np.linalg.norm(T, axis=1), 1.0, atol=1e-12)
    h = 1e-6
    fd = (path.position(s + h) - path.position(s - h)) / (2 * h)
    np.testing.assert_allclose(np.linalg.norm(fd, axis=1), 1.0, atol=1e-7)  # arc length
    np.testing.assert_allclose(fd, T, atol=1e-6)


@pytest.mark.parametrize("name", SMOOTH)
def test_curvature_is_the_second_derivative(name: str) -> None:
    path = PATHS[name]
    s = np.linspace(0.0, path.length, 301)[1:-1]
    h = 1e-4
    fd2 = (path.position(s + h) - 2 * path.position(s) + path.position(s - h)) / h**2
    np.testing.assert_allclose(path.curvature(s), fd2, atol=1e-5)


def test_spline_passes_through_waypoints() -> None:
    sp = PATHS["spline_open"]
    assert isinstance(sp, SplinePath)
    chords = np.linalg.norm(np.diff(sp.waypoints, axis=0), axis=1)
    knots = np.concatenate([[0.0], np.cumsum(chords)])
    s_at = sp.arc_length(knots)
    np.testing.assert_allclose(sp.position(s_at), sp.waypoints, atol=1e-9)
    assert sp.length > chords.sum()  # a curve is longer than its chords


@settings(max_examples=100, deadline=None)
@given(s=st.floats(-100.0, 100.0), name=st.sampled_from(sorted(PATHS)))
def test_wrapping_and_clipping(s: float, name: str) -> None:
    path = PATHS[name]
    if path.closed:
        np.testing.assert_allclose(path.position(s), path.position(s + path.length), atol=1e-8)
    else:
        np.testing.assert_allclose(
            path.position(s), path.position(min(max(s, 0.0), path.length)), atol=1e-12
        )
    assert np.linalg.norm(path.tangent(s)) == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(
    pts=st.lists(
        st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=2, max_size=8, unique=True
    )
)
def test_polyline_length_is_sum_of_segments(pts: list[tuple[float, float]]) -> None:
    w = np.array(pts)
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    if np.any(seg < 1e-6):
        return
    line = Polyline(w)
    assert line.length == pytest.approx(seg.sum(), rel=1e-12)
    np.testing.assert_allclose(line.position(np.cumsum(seg))[:, :2], w[1:], atol=1e-9)


def test_points_for_plotting(path: Path) -> None:
    pts = path.points(50)
    assert pts.shape == (50, 3)
    if path.closed:
        np.testing.assert_allclose(pts[0], pts[-1], atol=1e-12)
    with pytest.raises(ValueError):
        path.points(1)


def test_array_shapes(path: Path) -> None:
    assert path.position(1.0).shape == (3,)
    assert path.tangent(np.zeros((2, 5))).shape == (2, 5, 3)
    with pytest.raises(ValueError, match="finite"):
        path.position(math.nan)


@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
def test_casadi_evaluation_matches_numpy(path: Path, sym: Any) -> None:
    s = sym.sym("s")
    fun = ca.Function("f", [s], [path.casadi_position(s), path.casadi_tangent(s)])
    exact = not (isinstance(path, Polyline) and path.corner_radius > 0)
    tol_p, tol_t = (1e-9, 1e-7) if exact else (1e-5, 2e-3)
    for si in np.linspace(-3.0, path.length + 3.0, 37) + 0.0123:
        p, t = (np.asarray(v).ravel() for v in fun(si))
        np.testing.assert_allclose(p, path.position(si), atol=tol_p)
        np.testing.assert_allclose(t, path.tangent(si), atol=tol_t)


def test_casadi_path_is_differentiable_in_an_ocp() -> None:
    lem = PATHS["bernoulli"]
    s = ca.SX.sym("s")
    lag = ca.sumsqr(lem.casadi_position(s) - ca.DM([0.0, 0.0, 0.0]))  # distance to the crossing
    grad = ca.Function("g", [s], [ca.gradient(lag, s)])
    si = lem.length / 4 + 0.1
    h = 1e-6
    fd = (np.sum(lem.position(si + h) ** 2) - np.sum(lem.position(si - h) ** 2)) / (2 * h)
    assert float(grad(si)) == pytest.approx(fd, rel=1e-5)


# --- tracking reference ----------------------------------------------------------------------


@pytest.mark.parametrize(("speed", "ramp"), [(1.0, 2.0), (2.0, 1.0), (0.5, 0.0)])
def test_tracking_reference_profile(speed: float, ramp: float) -> None:
    path = PATHS["square_smooth"]
    ref = TrackingReference(path, speed, t_start=3.0, ramp_time=ramp)
    assert ref.progress(0.0) == (0.0, 0.0, 0.0)
    assert ref.progress(3.0 + ref.duration + 1.0) == (path.length, 0.0, 0.0)
    t = np.linspace(3.0, 3.0 + ref.duration, 2001)
    prog = np.array([ref.progress(ti) for ti in t])
    assert np.all(np.diff(prog[:, 0]) >= -1e-12)
    assert prog[:, 1].max() == pytest.approx(speed)
    assert prog[-1, 0] == pytest.approx(path.length, abs=1e-9)
    assert ref.duration == pytest.approx(path.length / speed + ramp)
    if ramp > 0:
        np.testing.assert_allclose(np.gradient(prog[:, 0], t), prog[:, 1], atol=5e-3)
        np.testing.assert_allclose(np.gradient(prog[:, 1], t), prog[:, 2], atol=5e-2)


def test_tracking_reference_derivatives_are_consistent() -> None:
    path = PATHS["bernoulli"]
    ref = TrackingReference(path, 2.0, t_start=0.0, ramp_time=2.0)
    h = 1e-4
    for t in np.linspace(0.1, ref.duration - 0.1, 23):
        r = ref.at(t)
        v_fd = (ref.at(t + h).p_enu - ref.at(t - h).p_enu) / (2 * h)
        a_fd = (ref.at(t + h).v_enu - ref.at(t - h).v_enu) / (2 * h)
        np.testing.assert_allclose(r.v_enu, v_fd, atol=1e-6)
        np.testing.assert_allclose(r.a_enu, a_fd, atol=1e-4)


def test_short_distance_lowers_peak_speed() -> None:
    ref = TrackingReference(PATHS["square"], 2.0, ramp_time=2.0, distance=1.0)
    assert ref.speed == pytest.approx(0.5)
    assert ref.progress(ref.duration)[0] == pytest.approx(1.0)


def test_tracking_reference_validates() -> None:
    with pytest.raises(ValueError, match="speed"):
        TrackingReference(PATHS["square"], 0.0)
    with pytest.raises(ValueError, match="beyond"):
        TrackingReference(PATHS["spline_open"], 1.0, distance=100.0)


def test_evaluate_matches_separate_calls(path: Path) -> None:
    for s in (0.0, 0.37 * path.length, path.length + 1.0):
        p, t, k = path.evaluate(s)
        np.testing.assert_array_equal(p, path.position(s))
        np.testing.assert_array_equal(t, path.tangent(s))
        np.testing.assert_array_equal(k, path.curvature(s))


@pytest.mark.parametrize("name", SMOOTH)
def test_spline_inverse_of_the_arc_length_is_exact(name: str) -> None:
    """``t(s)`` without a Newton step: the arc length of ``t(s)`` is ``s`` to 1e-9 m."""
    path = PATHS[name]
    s = np.linspace(0.0, path.length, 20001)
    assert np.max(np.abs(path.arc_length(path.parameter(s)) - s)) < 1e-9
