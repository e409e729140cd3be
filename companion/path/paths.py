"""Reference paths parameterised by arc length ``s`` [m], and constant-speed tracking references.

All positions are ENU world [m], shape (3,) for a scalar ``s`` and (N, 3) for an array.
``tangent(s)`` is the unit vector ``dp/ds``; ``curvature(s)`` is ``d^2p/ds^2`` [1/m] (points to
the centre of curvature, magnitude = curvature). Closed paths wrap ``s`` modulo ``length``;
open paths clip ``s`` to ``[0, length]``.

Every path also evaluates on CasADi expressions (``casadi_position``, ``casadi_tangent``) for
the MPCC: the lemniscate analytically in its curve parameter through a B-spline lookup of the
parameter as a function of ``s``; the sharp polyline exactly with linear interpolants; other
paths through dense B-spline lookup tables of the arc-length-parameterised positions.

Default scenario (thesis ch. 3): a lemniscate of Bernoulli centred at the obstacle at the
origin, half-width 4 m (x in [-4, 4] m, y in [-1.41, 1.41] m, inside the 20 m x 20 m field,
length 20.98 m), flown at a constant altitude. Its crossing point is the origin, so the
obstacle constraint is active. Bernoulli rather than Gerono because its tightest turn is
milder (curvature 3/a = 0.75 1/m against about 1.2 1/m for Gerono at a = 4 m): 3 m/s^2 at
the thesis' 2 m/s instead of 4.8 m/s^2.
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from companion.control.base import Reference

FloatArray = NDArray[np.float64]

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def _gauss_legendre(fun: Callable[[FloatArray], FloatArray], a: FloatArray, b: FloatArray) -> Any:
    """8-point Gauss-Legendre integral of ``fun`` over each ``[a_i, b_i]`` (vectorised)."""
    mid, half = (a + b) / 2.0, (b - a) / 2.0
    nodes = mid[:, None] + half[:, None] * _GL_X[None, :]
    vals = fun(nodes.reshape(-1)).reshape(nodes.shape)
    return half * (vals @ _GL_W)


class Path(ABC):
    """A curve in ENU [m] parameterised by arc length ``s`` in ``[0, length]``."""

    length: float
    closed: bool

    # --- implemented by subclasses on wrapped 1-D arrays of s -------------------------------

    @abstractmethod
    def _eval(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, unit tangent and curvature vector, each (N, 3), for ``s`` in range."""

    # --- public API -------------------------------------------------------------------------

    def wrap(self, s: ArrayLike) -> FloatArray:
        """``s`` [m] brought into ``[0, length]``: modulo for closed paths, clipped otherwise."""
        sv = np.asarray(s, dtype=np.float64)
        if self.closed:
            return np.mod(sv, self.length)
        return np.clip(sv, 0.0, self.length)

    def _shaped(self, s: ArrayLike, which: int) -> FloatArray:
        sv = np.asarray(s, dtype=np.float64)
        if not np.all(np.isfinite(sv)):
            raise ValueError(f"s = {s!r}: must be finite")
        out = self._eval(self.wrap(sv).reshape(-1))[which]
        return out.reshape((*sv.shape, 3))

    def position(self, s: ArrayLike) -> FloatArray:
        """Position [m, ENU] at arc length ``s`` [m]: (3,) or (..., 3)."""
        return self._shaped(s, 0)

    def tangent(self, s: ArrayLike) -> FloatArray:
        """Unit tangent ``dp/ds`` at ``s`` [m]: (3,) or (..., 3)."""
        return self._shaped(s, 1)

    def curvature(self, s: ArrayLike) -> FloatArray:
        """Curvature vector ``d^2p/ds^2`` [1/m] at ``s`` [m]: (3,) or (..., 3)."""
        return self._shaped(s, 2)

    def evaluate(self, s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, unit tangent and curvature vector, each (3,), at one ``s`` [m] (one pass)."""
        if not math.isfinite(s):
            raise ValueError(f"s = {s!r}: must be finite")
        p, t, k = self._eval(self.wrap(np.array([s], dtype=np.float64)))
        return p[0], t[0], k[0]

    def points(self, n: int = 400) -> FloatArray:
        """``n`` positions (n, 3) at uniform ``s`` from 0 to ``length`` (for plotting)."""
        if n < 2:
            raise ValueError(f"n = {n!r}: need at least 2 points")
        s = np.linspace(0.0, self.length, n)
        if self.closed:
            s[-1] = 0.0  # the closing point, exactly the start
        return self.position(s)

    # --- CasADi -----------------------------------------------------------------------------

    def casadi_wrap(self, s: Any) -> Any:
        """CasADi version of :meth:`wrap` for an SX/MX expression ``s``."""
        if self.closed:
            return s - self.length * ca.floor(s / self.length)
        return ca.fmin(ca.fmax(s, 0.0), self.length)

    def casadi_position(self, s: Any) -> Any:
        """Position (3, 1) as a CasADi expression of the arc length ``s`` (SX or MX)."""
        return self._casadi_fn(s)[0]

    def casadi_tangent(self, s: Any) -> Any:
        """Unit tangent (3, 1) as a CasADi expression of ``s`` (SX or MX)."""
        return self._casadi_fn(s)[1]

    @functools.cached_property
    def _casadi_fn(self) -> ca.Function:
        sw = ca.SX.sym("s_wrapped")
        pos = self._casadi_position_expr(sw)
        d = ca.jacobian(pos, sw)
        inner = ca.Function("path_inner", [sw], [pos, d / ca.norm_2(d)])
        s = ca.SX.sym("s")
        return ca.Function("path", [s], inner(self.casadi_wrap(s)), ["s"], ["p", "t"])

    def _casadi_position_expr(self, sw: Any) -> Any:
        """Position of a wrapped SX symbol ``sw``; default: dense B-spline lookup tables."""
        n = max(math.ceil(self.length / 0.01), 200) + 1
        grid = np.linspace(0.0, self.length, n)
        return _lookup(grid, self._eval(grid)[0], "bspline", sw)


def _lookup(grid: FloatArray, values: FloatArray, method: str, s: Any) -> Any:
    """CasADi interpolants of each column of ``values`` (N, 3) over ``grid``, at ``s``."""
    return ca.vertcat(
        *[
            ca.interpolant(f"p{i}", method, [grid], np.ascontiguousarray(values[:, i]))(s)
            for i in range(values.shape[1])
        ]
    )


class ParametricPath(Path):
    """A curve ``c(t)``, ``t`` in ``[t0, t1]``, reparameterised by arc length numerically.

    ``s(t)`` is tabulated on ``n_panels`` panels with 8-point Gauss-Legendre quadrature (exact
    to rounding for smooth curves); ``t(s)`` is a cubic-spline inverse of the table (on the
    default 4096 panels of the lemniscate ``|s(t(s)) - s|`` is below 1e-13 m, so no Newton
    step on the exact ``s(t)`` is taken: it cost most of the MPCC's path evaluations).
    """

    def __init__(self, t0: float, t1: float, closed: bool, n_panels: int = 4096) -> None:
        if not t1 > t0:
            raise ValueError(f"parameter range [{t0!r}, {t1!r}]: need t1 > t0")
        self.closed = closed
        self._t0, self._t1 = float(t0), float(t1)
        self._t_nodes = np.linspace(t0, t1, n_panels + 1)
        seg = _gauss_legendre(self._speed, self._t_nodes[:-1], self._t_nodes[1:])
        self._s_nodes = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(self._s_nodes[-1])
        if not np.all(seg > 0):
            raise ValueError("curve has zero speed somewhere: cannot parameterise by arc length")
        self._t_of_s = CubicSpline(self._s_nodes, self._t_nodes)

    @abstractmethod
    def _curve(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``c(t)``, ``c'(t)``, ``c''(t)``, each (N, 3)."""

    def _speed(self, t: FloatArray) -> FloatArray:
        return np.asarray(np.linalg.norm(self._curve(t)[1], axis=1), dtype=np.float64)

    def arc_length(self, t: ArrayLike) -> FloatArray:
        """Arc length ``s(t)`` [m] from ``t0`` (exact quadrature from the nearest table node)."""
        tv = np.clip(np.asarray(t, dtype=np.float64).reshape(-1), self._t0, self._t1)
        k = np.clip(np.searchsorted(self._t_nodes, tv, side="right") - 1, 0, len(self._t_nodes) - 2)
        return np.asarray(
            self._s_nodes[k] + _gauss_legendre(self._speed, self._t_nodes[k], tv), dtype=np.float64
        )

    def parameter(self, s: ArrayLike) -> FloatArray:
        """Curve parameter ``t(s)`` for ``s`` in ``[0, length]``."""
        sv = np.asarray(s, dtype=np.float64).reshape(-1)
        return np.asarray(np.clip(self._t_of_s(sv), self._t0, self._t1), dtype=np.float64)

    def _eval(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        c, dc, ddc = self._curve(self.parameter(s))
        speed = np.linalg.norm(dc, axis=1, keepdims=True)
        tan = dc / speed
        along = np.sum(ddc * tan, axis=1, keepdims=True)
        curv = (ddc - along * tan) / speed**2
        return c, tan, curv


class Lemniscate(ParametricPath):
    """Figure-eight centred at ``centre`` (x, y) [m] at altitude ``z`` [m].

    ``kind="bernoulli"`` (default): ``c(t) = centre + a (cos t, sin t cos t) / (1 + sin^2 t)``
    (length ``2 varpi a``, varpi the lemniscate constant); ``kind="gerono"``: ``c(t) = centre +
    a (cos t, sin t cos t)`` (y in [-a/2, a/2]). ``a = half_width`` [m]; ``s = 0`` at
    ``(a, 0)``, travelling with +y first (counter-clockwise on the right lobe).
    """

    def __init__(
        self,
        half_width: float = 4.0,
        kind: Literal["gerono", "bernoulli"] = "bernoulli",
        centre: tuple[float, float] = (0.0, 0.0),
        z: float = 0.0,
        n_panels: int = 4096,
    ) -> None:
        if not (math.isfinite(half_width) and half_width > 0):
            raise ValueError(f"half_width = {half_width!r}: must be > 0 m")
        if kind not in ("gerono", "bernoulli"):
            raise ValueError(f"kind = {kind!r}: allowed values are ['gerono', 'bernoulli']")
        self.half_width = float(half_width)
        self.kind = kind
        self.centre = (float(centre[0]), float(centre[1]))
        self.z = float(z)
        super().__init__(0.0, 2.0 * math.pi, closed=True, n_panels=n_panels)

    def _xy(self, t: Any, xp: Any) -> tuple[Any, Any]:
        """``(x, y)`` offsets from the centre; ``xp`` is ``numpy`` or ``casadi``."""
        a = self.half_width
        x, y = a * xp.cos(t), a * xp.sin(t) * xp.cos(t)
        if self.kind == "bernoulli":
            den = 1.0 + xp.sin(t) ** 2
            x, y = x / den, y / den
        return x, y

    def _curve(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        a = self.half_width
        st, ct = np.sin(t), np.cos(t)
        if self.kind == "gerono":
            x, y = a * ct, a * st * ct
            dx, dy = -a * st, a * np.cos(2 * t)
            ddx, ddy = -a * ct, -2 * a * np.sin(2 * t)
        else:
            den = 1.0 + st**2
            dden = 2 * st * ct
            ddden = 2 * np.cos(2 * t)
            nx, ny = a * ct, a * st * ct
            dnx, dny = -a * st, a * np.cos(2 * t)
            ddnx, ddny = -a * ct, -2 * a * np.sin(2 * t)
            x, y = nx / den, ny / den
            dx = (dnx * den - nx * dden) / den**2
            dy = (dny * den - ny * dden) / den**2
            ddx = (
                ddnx / den - 2 * dnx * dden / den**2 + nx * (2 * dden**2 / den**3 - ddden / den**2)
            )
            ddy = (
                ddny / den - 2 * dny * dden / den**2 + ny * (2 * dden**2 / den**3 - ddden / den**2)
            )
        zero = np.zeros_like(t)
        c = np.stack([x + self.centre[0], y + self.centre[1], zero + self.z], axis=1)
        dc = np.stack([dx, dy, zero], axis=1)
        ddc = np.stack([ddx, ddy, zero], axis=1)
        return c, dc, ddc

    def _casadi_position_expr(self, sw: Any) -> Any:
        t = ca.interpolant("t_of_s", "bspline", [self._s_nodes], self._t_nodes)(sw)
        x, y = self._xy(t, ca)
        return ca.vertcat(x + self.centre[0], y + self.centre[1], self.z)


def _as_points(waypoints: ArrayLike, z: float) -> FloatArray:
    w = np.asarray(waypoints, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] not in (2, 3) or w.shape[0] < 2 or not np.all(np.isfinite(w)):
        raise ValueError(f"waypoints of shape {w.shape}: expected (N >= 2, 2 or 3) finite values")
    if w.shape[1] == 2:
        w = np.hstack([w, np.full((w.shape[0], 1), z)])
    return w


class SplinePath(ParametricPath):
    """Cubic spline through waypoints (N, 2) at altitude ``z`` or (N, 3), by arc length.

    The spline (``scipy.interpolate.CubicSpline``, periodic when ``closed``, not-a-knot
    otherwise) is built on the cumulative chord length and then reparameterised by arc length.
    ``s = 0`` is the first waypoint.
    """

    def __init__(
        self, waypoints: ArrayLike, closed: bool = False, z: float = 0.0, n_panels: int = 4096
    ) -> None:
        w = _as_points(waypoints, z)
        if closed and not np.allclose(w[0], w[-1]):
            w = np.vstack([w, w[:1]])
        chord = np.linalg.norm(np.diff(w, axis=0), axis=1)
        if np.any(chord <= 1e-9):
            raise ValueError("waypoints: consecutive points must be distinct")
        knots = np.concatenate([[0.0], np.cumsum(chord)])
        if closed and len(w) < 4:
            raise ValueError("a closed spline needs at least 3 distinct waypoints")
        self.waypoints = w
        self._spline = CubicSpline(knots, w, bc_type="periodic" if closed else "not-a-knot")
        self._d1 = self._spline.derivative(1)
        self._d2 = self._spline.derivative(2)
        super().__init__(0.0, float(knots[-1]), closed=closed, n_panels=n_panels)

    def _curve(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        return (
            np.asarray(self._spline(t), dtype=np.float64),
            np.asarray(self._d1(t), dtype=np.float64),
            np.asarray(self._d2(t), dtype=np.float64),
        )


class Polyline(Path):
    """Straight segments through waypoints (N, 2) at altitude ``z`` or (N, 3).

    ``corner_radius`` [m] > 0 replaces each corner by a circular arc tangent to both segments
    (planar corners only: the waypoints of a smoothed polyline must share one altitude). A sharp
    polyline starts at the first waypoint; a smoothed closed one starts where the arc of the
    first corner meets the first segment.
    """

    def __init__(
        self,
        waypoints: ArrayLike,
        closed: bool = False,
        corner_radius: float = 0.0,
        z: float = 0.0,
    ) -> None:
        w = _as_points(waypoints, z)
        if closed and np.allclose(w[0], w[-1]):
            w = w[:-1]
        if not (math.isfinite(corner_radius) and corner_radius >= 0):
            raise ValueError(f"corner_radius = {corner_radius!r}: must be >= 0 m")
        if corner_radius > 0 and not np.allclose(w[:, 2], w[0, 2]):
            raise ValueError("corner smoothing needs all waypoints at one altitude")
        self.closed = closed
        self.waypoints = w
        self.corner_radius = float(corner_radius)
        pts = np.vstack([w, w[:1]]) if closed else w
        d = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(d, axis=1)
        if np.any(seg_len <= 1e-9):
            raise ValueError("waypoints: consecutive points must be distinct")
        dirs = d / seg_len[:, None]
        n_seg = len(seg_len)
        corners = range(n_seg) if closed else range(1, n_seg)  # corner i joins seg i-1 and i
        cut = np.zeros(n_seg + 1)  # cut[i]: trimmed at the start of segment i / end of i-1
        arcs: dict[int, tuple[FloatArray, float, FloatArray, float]] = {}
        for i in corners:
            d_in, d_out = dirs[i - 1], dirs[i]
            cos_a = float(np.clip(d_in @ d_out, -1.0, 1.0))
            turn = math.acos(cos_a)
            if corner_radius == 0.0 or turn < 1e-9:
                continue
            if turn > math.pi - 1e-6:
                raise ValueError(f"corner {i}: a U-turn cannot be smoothed")
            c = corner_radius * math.tan(turn / 2.0)
            cut[i] = c
            start = pts[i] - c * d_in
            side = float(np.sign(d_in[0] * d_out[1] - d_in[1] * d_out[0]))
            normal = side * np.array([-d_in[1], d_in[0], 0.0])
            centre = start + corner_radius * normal
            arcs[i] = (centre, corner_radius, start - centre, side * turn)
        if closed:
            cut[n_seg] = cut[0]
        for i in range(n_seg):
            if cut[i] + cut[i + 1] > seg_len[i] + 1e-9:
                raise ValueError(
                    f"corner_radius = {corner_radius!r}: too large for segment {i} "
                    f"of length {seg_len[i]:.3f} m"
                )
        # piece list: ("line", start point, direction, length) / ("arc", ...) in travel order
        pieces: list[tuple[str, Any]] = []
        for i in range(n_seg):
            if i in arcs and not (closed and i == 0):
                pieces.append(("arc", arcs[i]))
            p0 = pts[i] + cut[i] * dirs[i]
            pieces.append(("line", (p0, dirs[i], seg_len[i] - cut[i] - cut[i + 1])))
        if closed and 0 in arcs:
            pieces.append(("arc", arcs[0]))
        self._pieces = pieces
        lengths = [(p[1][2] if p[0] == "line" else abs(p[1][3]) * p[1][1]) for p in pieces]
        self._starts = np.concatenate([[0.0], np.cumsum(lengths)])
        self.length = float(self._starts[-1])

    def _eval(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        n = s.shape[0]
        pos, tan, curv = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
        k = np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self._pieces) - 1)
        for j, (kind, data) in enumerate(self._pieces):
            m = k == j
            if not np.any(m):
                continue
            ds = s[m] - self._starts[j]
            if kind == "line":
                p0, dirv, _ = data
                pos[m] = p0 + ds[:, None] * dirv
                tan[m] = dirv
            else:
                centre, r, r0, sweep = data  # r0: centre to arc start; sweep [rad], + = left
                sgn = np.sign(sweep)
                perp = np.array([-r0[1], r0[0], 0.0])  # r0 turned +90 deg about +z
                ang = sgn * ds / r
                c_a, s_a = np.cos(ang)[:, None], np.sin(ang)[:, None]
                radial = c_a * r0 + s_a * perp
                pos[m] = centre + radial
                tan[m] = sgn * (c_a * perp - s_a * r0) / r
                curv[m] = -radial / r**2
        return pos, tan, curv

    def _casadi_position_expr(self, sw: Any) -> Any:
        if self.corner_radius > 0.0:
            return super()._casadi_position_expr(sw)
        pts = self._eval(self._starts)[0]  # sharp: exact with linear interpolation
        pts[-1] = self.waypoints[0] if self.closed else self.waypoints[-1]
        return _lookup(self._starts, pts, "linear", sw)


def square(
    side: float = 4.0,
    centre: tuple[float, float] = (0.0, 0.0),
    corner_radius: float = 0.0,
    z: float = 0.0,
) -> Polyline:
    """Closed square of ``side`` [m] (default 4 m, perimeter 16 m) centred at ``centre``.

    Corners counter-clockwise from ``centre + (-side/2, -side/2)``; optional corner arcs.
    """
    if not (math.isfinite(side) and side > 0):
        raise ValueError(f"side = {side!r}: must be > 0 m")
    h = side / 2.0
    cx, cy = centre
    wps = [(cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)]
    return Polyline(wps, closed=True, corner_radius=corner_radius, z=z)


class TrackingReference:
    """Follow ``path`` at constant ``speed`` [m/s] with smooth (cosine) ramps up and down.

    Progress ``s(t)`` starts at ``s_start`` [m] at ``t_start`` [s] (same clock as
    ``VehicleState.t``), accelerates over ``ramp_time`` [s], cruises, and stops after
    ``distance`` [m] (default one length of the path); before ``t_start`` and after the end it
    holds the end points. If ``distance`` is shorter than ``speed * ramp_time`` the peak speed is
    lowered. Yields a :class:`Reference` with position, velocity ``t ds/dt``, acceleration
    ``kappa (ds/dt)^2 + t d2s/dt2`` and a fixed ``yaw`` [rad].
    """

    def __init__(
        self,
        path: Path,
        speed: float,
        t_start: float = 0.0,
        ramp_time: float = 2.0,
        distance: float | None = None,
        s_start: float = 0.0,
        yaw: float = 0.0,
    ) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed = {speed!r}: must be > 0 m/s")
        if not (math.isfinite(ramp_time) and ramp_time >= 0):
            raise ValueError(f"ramp_time = {ramp_time!r}: must be >= 0 s")
        dist = path.length if distance is None else float(distance)
        if not (math.isfinite(dist) and dist > 0):
            raise ValueError(f"distance = {distance!r}: must be > 0 m")
        if not path.closed and not 0.0 <= s_start + dist <= path.length + 1e-9:
            raise ValueError(
                f"s_start + distance = {s_start + dist!r} m: beyond the open path's "
                f"length {path.length!r} m"
            )
        self.path = path
        self.t_start = float(t_start)
        self.ramp_time = float(ramp_time)
        self.distance = dist
        self.s_start = float(s_start)
        self.yaw = float(yaw)
        self.speed = min(float(speed), dist / ramp_time) if ramp_time > 0 else float(speed)
        self.cruise_time = (dist - self.speed * self.ramp_time) / self.speed

    @property
    def duration(self) -> float:
        """Time from ``t_start`` to the stop [s]."""
        return 2.0 * self.ramp_time + self.cruise_time

    def progress(self, t: float) -> tuple[float, float, float]:
        """``(s - s_start, ds/dt, d2s/dt2)`` at time ``t`` [s]."""
        v, tr, tc = self.speed, self.ramp_time, self.cruise_time
        tau = t - self.t_start
        if tau <= 0.0:
            return 0.0, 0.0, 0.0
        if tau < tr:
            w = math.pi / tr
            return (
                v / 2.0 * (tau - math.sin(w * tau) / w),
                v / 2.0 * (1.0 - math.cos(w * tau)),
                v / 2.0 * w * math.sin(w * tau),
            )
        if tau < tr + tc:
            return v * tr / 2.0 + v * (tau - tr), v, 0.0
        tau_d = tau - tr - tc
        if tau_d < tr:
            w = math.pi / tr
            return (
                v * tr / 2.0 + v * tc + v / 2.0 * (tau_d + math.sin(w * tau_d) / w),
                v / 2.0 * (1.0 + math.cos(w * tau_d)),
                -v / 2.0 * w * math.sin(w * tau_d),
            )
        return self.distance, 0.0, 0.0

    def at(self, t: float) -> Reference:
        """The :class:`Reference` at time ``t`` [s]."""
        ds, sd, sdd = self.progress(t)
        s = self.s_start + ds
        p, tan, kap = self.path.evaluate(s)
        return Reference(p_enu=p, v_enu=tan * sd, a_enu=kap * sd**2 + tan * sdd, yaw=self.yaw)


NAMED_PATHS = ("square", "lemniscate")


def named_path(name: str, altitude: float) -> Path:
    """The reference paths the CLI flies, at ``altitude`` [m]: a 4 m square, or the thesis'
    lemniscate (Bernoulli, half-width 4 m, centred on the obstacle at the origin)."""
    if name == "square":
        return square(4.0, z=altitude)
    if name == "lemniscate":
        return Lemniscate(half_width=4.0, z=altitude)
    raise ValueError(f"path {name!r}: allowed {list(NAMED_PATHS)}")
