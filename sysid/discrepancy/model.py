"""The replay simulation: the emulator's physics as plain functions of a parameter dict.

It is the model of :mod:`sim_autopilot.physics` (attitude first order plus delay, eq. 1-9;
thrust map eq. 1-11 inverted; ``m vdot = m_b T_d R e3 - m g e3 - k_D v``; the effects of
:mod:`sim_autopilot.physics.effects`), rewritten to run on a measured log's grid with the
measured commands and voltage instead of the emulator's own battery:

- attitude (per axis, free run per airborne segment from the measured angle): the command
  ``u`` held over each grid step and delayed by ``delay`` (any real number: each step splits
  into the part still seeing the older command and the rest), first-order lag towards
  ``k u + bias`` solved exactly per piece, with the rate limit ``|phidot| <= max_rate`` solved
  exactly too (ramp, then exponential);
- translational (per grid interval, from the measured state, see :mod:`.data`)::

      a = s(t) G(z) L[T_d(T_c, U)] b - g e3 - (k_D / m) v - (c / m) |v| v + w(x, y)

  with ``T_d = (T_c - T_h - b_T (U - U_ref)) / a_T * (1 + curvature (T_c - T_c_ref))`` (or the
  power-law voltage map ``(T_c - T_h) / a_T (U / U_ref)^volt_exp``), ``L`` the first-order
  thrust lag averaged over the interval (exact for a held command), ``G`` the ground-effect
  gain at the interval's mid altitude, ``s = m_b / m`` (thrust is normalised by the vehicle
  file's mass ``m_b``; ``m = m_b + payload`` plus ``dm`` after the log's ``t_change``), ``b``
  the thrust axis, ``w`` the wind map (Gaussian radial basis on x, y plus a constant);
- position: ``horizon`` steps ahead from the measured position and velocity with the simulated
  attitude (a short-horizon prediction; closed-loop data diverge in a free run).

Parameter keys (those of :func:`nominal_params`, plus ``t_change@<track>`` and ``wind_x@<k>``,
``wind_y@<k>``) belong to the catalog's causes (:mod:`.catalog`, :mod:`.causes`), which give
their null values, their values in an emulator file and the constants they fix.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter, lfiltic

from companion.config import VehicleParams
from sim_autopilot.config import EffectsConfig
from sysid.discrepancy.catalog import CATALOG
from sysid.discrepancy.causes.attitude import second_order_of as second_order_of
from sysid.discrepancy.causes.spec import G as G
from sysid.discrepancy.causes.spec import hover_command as hover_command
from sysid.discrepancy.causes.thrust import ground_gain as ground_gain
from sysid.discrepancy.causes.thrust import lag_interval_mean as lag_interval_mean
from sysid.discrepancy.causes.wind import wind_acc as wind_acc
from sysid.discrepancy.data import FloatArray, Track, thrust_axis, window_mean
from sysid.discrepancy.timing import start_instants, steps_of

Params = Mapping[str, float]

AXES: tuple[str, ...] = ("roll", "pitch")
C2_FIRST_ORDER = 1e-6
"""``c = 1 / omega_n^2`` [s^2] below which the attitude loop is replayed as first order
(omega_n above 1000 rad/s: no 50 Hz log tells them apart, and the exact step overflows)."""


@dataclass(frozen=True, slots=True)
class WindBasis:
    """Gaussian radial basis over (x, y) [m]: ``centers`` (k, 2), ``width`` [m]."""

    centers: FloatArray
    width: float

    @property
    def size(self) -> int:
        """Number of coefficients per axis (the constant included)."""
        return 1 + len(self.centers)

    def features(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """(n, size) design matrix: a constant, then one bump per centre."""
        d2 = (x[:, None] - self.centers[None, :, 0]) ** 2 + (
            y[:, None] - self.centers[None, :, 1]
        ) ** 2
        phi = np.exp(-0.5 * d2 / (self.width * self.width))
        return np.column_stack([np.ones(len(x)), phi])


def wind_basis_for(tracks: list[Track], per_axis: int = 6) -> WindBasis:
    """A ``per_axis`` x ``per_axis`` grid of centres over the airborne positions of ``tracks``."""
    xs = np.concatenate([tr.p_mid[tr.interval_ok, 0] for tr in tracks] or [np.zeros(1)])
    ys = np.concatenate([tr.p_mid[tr.interval_ok, 1] for tr in tracks] or [np.zeros(1)])
    if xs.size == 0:
        xs = ys = np.zeros(1)
    x0, x1 = float(np.percentile(xs, 1)), float(np.percentile(xs, 99))
    y0, y1 = float(np.percentile(ys, 1)), float(np.percentile(ys, 99))
    span = max(x1 - x0, y1 - y0, 0.5)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    g = np.linspace(-0.5, 0.5, per_axis) * span
    X, Y = np.meshgrid(cx + g, cy + g)
    width = span / max(per_axis - 1, 1)
    return WindBasis(np.column_stack([X.ravel(), Y.ravel()]), float(width))


@dataclass(frozen=True, slots=True)
class Context:
    """What the model needs besides the parameters: fixed constants of the simulation.

    ``m_body`` [kg] the vehicle file's mass (thrust normalisation); ``U_ref`` [V]; ``T_c_ref``
    the command about which the thrust curve bends (the nominal hover command); ``voltage_power``
    whether the simulation uses the power-law voltage map; ``wind`` the wind basis.
    """

    m_body: float
    U_ref: float
    T_c_ref: float
    voltage_power: bool
    wind: WindBasis


def nominal_params(
    vehicle: VehicleParams, effects: EffectsConfig | None = None
) -> dict[str, float]:
    """The simulation as given: every cause's null values from the vehicle file, plus the
    values of the effects an emulator file switches on (the catalog's ``null`` and
    ``emulator`` hooks)."""
    P: dict[str, float] = {}
    for cause in CATALOG.values():
        P.update(cause.null(vehicle))
    if effects is not None:
        for cause in CATALOG.values():
            P.update(cause.emulator(effects))
    return P


def make_context(
    vehicle: VehicleParams, effects: EffectsConfig | None, tracks: list[Track]
) -> Context:
    """The context of a diagnosis: constants from the files (and the constants the effects an
    emulator file switches on fix: the catalog's ``context`` hooks), the wind basis from the
    tracks."""
    ctx = Context(
        m_body=vehicle.body.mass,
        U_ref=vehicle.thrust.U_ref,
        T_c_ref=hover_command(vehicle),
        voltage_power=False,
        wind=wind_basis_for(tracks),
    )
    if effects is not None:
        for cause in CATALOG.values():
            if cause.context is not None:
                ctx = cause.context(ctx, effects)
    return ctx


# -- attitude -------------------------------------------------------------------------------------


def _limited_step(y: float, target: float, dt: float, tau: float, rate: float) -> float:
    """Exact solution over ``dt`` of ``ydot = clip((target - y) / tau, -rate, rate)``."""
    e = target - y
    ae = abs(e)
    edge = rate * tau
    if ae <= edge:
        return target - e * math.exp(-dt / tau)
    t1 = (ae - edge) / rate
    sgn = 1.0 if e > 0.0 else -1.0
    if t1 >= dt:
        return y + sgn * rate * dt
    return target - sgn * edge * math.exp(-(dt - t1) / tau)


def change_instants(tr: Track, delay: float) -> FloatArray:
    """When the command logged at each sample reaches the loop [s]: the reconstructed change
    instant (:mod:`.timing`) plus the transport delay. Non-decreasing."""
    out: FloatArray = start_instants(tr.t, tr.timing.lead) + delay
    return out


def second_order_step(c: float, tau: float, s: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(Phi(s), Gamma(s)) of ``c y'' + tau y' + y = u`` (``c > 0``, ``tau >= 0``) for a held
    input over each ``s`` [s]: shapes (k, 2, 2) and (k, 2); state ``[y, y']``.

    Closed form of ``exp(A s)``, ``A = [[0, 1], [-1/c, -tau/c]]``: with ``mu = -tau / (2c)`` and
    ``q = mu^2 - 1/c``, ``exp(A s) = e^(mu s) [C I + S (A - mu I)]``, ``C = cosh(sqrt(q) s)``
    and ``S = sinh(sqrt(q) s) / sqrt(q)`` (cos and sin for ``q < 0``, ``S -> s`` as ``q -> 0``);
    for a large ``sqrt(q) s`` the two real exponentials are formed directly, which cannot
    overflow. ``Gamma = A^-1 (Phi - I) B``: ``[1 - Phi_00, Phi_01 / c]``.
    """
    s = np.asarray(s, dtype=float)
    mu = -0.5 * tau / c
    q = mu * mu - 1.0 / c
    decay = np.exp(mu * s)
    if q < 0.0:
        w = math.sqrt(-q)
        ec = decay * np.cos(w * s)
        es = decay * s * np.sinc(w * s / math.pi)
    else:
        nu = math.sqrt(q)
        x = nu * s
        small = x < 1.0
        xs = np.where(small, x, 0.0)
        shc = np.divide(np.sinh(xs), xs, out=np.ones_like(xs), where=xs > 0.0)
        fast, slow = np.exp((mu - nu) * s), np.exp((mu + nu) * s)
        ec = np.where(small, decay * np.cosh(xs), 0.5 * (slow + fast))
        es = np.where(small, decay * s * shc, (slow - fast) / (2.0 * max(nu, 1e-300)))
    k = 0.5 * tau / c
    Phi = np.empty((len(s), 2, 2))
    Phi[:, 0, 0] = ec + k * es
    Phi[:, 0, 1] = es
    Phi[:, 1, 0] = -es / c
    Phi[:, 1, 1] = ec - k * es
    Gam = np.column_stack([1.0 - Phi[:, 0, 0], es / c])
    return Phi, Gam


def simulate_axis(tr: Track, P: Params, axis: str) -> FloatArray:
    """Free-run replay of one attitude axis [rad] on the track's grid; NaN off the segments.

    The target ``k u + bias`` of the command logged at ``t_j`` acts from
    :func:`change_instants` on, so a grid step holds the value active at its start plus the
    changes that fall inside it, each solved exactly for its part of the step. First order
    ``tau y' + y = target`` (``c = 0``) or second order ``c y'' + tau y' + y = target``
    (``c = 1 / omega_n^2`` [s^2], ``tau = 2 zeta / omega_n``), with the rate limit
    ``|y'| <= max_rate`` (exact for first order; for second order the rate is clipped after
    each piece).
    """
    u = tr.cols[f"{axis}_cmd"]
    y_meas = tr.cols[axis]
    h = tr.h
    t = tr.t
    k = P[f"k_{axis}"]
    tau = P[f"tau_{axis}"]
    c2 = P.get(f"c2_{axis}", 0.0)
    if c2 < C2_FIRST_ORDER:
        c2 = 0.0
    target = k * u + P[f"bias_{axis}"]
    e = change_instants(tr, max(P["delay"], 0.0))
    n = len(u)
    # value active at the start of each step; the changes inside each step
    act = np.clip(np.searchsorted(e, t, side="right") - 1, 0, n - 1)
    start = target[act]
    dtarget = np.diff(target, prepend=target[0])
    step_of = steps_of(t, e)
    inside = (step_of >= 0) & (step_of < n - 1) & (dtarget != 0.0)
    j_in = np.flatnonzero(inside)
    s_in = t[step_of[j_in] + 1] - e[j_in]  # part of the step after the change
    ch = _Changes(start, step_of[j_in], dtarget[j_in], s_in)
    out = np.full(n, np.nan)
    if P["inv_rate"] <= 0.0 and c2 <= 0.0:
        a = math.exp(-h / tau)
        w = (1.0 - a) * start
        np.add.at(w, ch.step, ch.delta * (1.0 - np.exp(-ch.after / tau)))
        for i0, i1 in tr.segments:
            y0 = float(y_meas[i0])
            out[i0] = y0
            if i1 - i0 > 1:
                out[i0 + 1 : i1] = lfilter([1.0], [1.0, -a], w[i0 : i1 - 1], zi=[a * y0])[0]
        return out
    if P["inv_rate"] <= 0.0:
        return _second_order_free(tr, y_meas, ch, c2, tau)
    return _piecewise(tr, y_meas, ch, c2, tau, P["inv_rate"])


@dataclass(frozen=True, slots=True)
class _Changes:
    """The input of an attitude replay: ``start`` the target active at each step's start, and
    per change inside a step its ``step``, its ``delta`` and the time ``after`` it to the
    step's end [s]."""

    start: FloatArray
    step: NDArray[np.int64]
    delta: FloatArray
    after: FloatArray


def _initial_rate(y: FloatArray, i0: int, i1: int, h: float) -> float:
    """The attitude rate at a segment's first sample [rad/s] (a difference over 2 samples)."""
    j = min(i0 + 2, i1 - 1)
    return float(y[j] - y[i0]) / (max(j - i0, 1) * h)


def _second_order_free(
    tr: Track, y_meas: FloatArray, ch: _Changes, c2: float, tau: float
) -> FloatArray:
    """Second-order replay without rate limit: exact per step, as a two-pole filter; the
    initial rate of each segment (the loop's hidden state) is fitted by least squares, as the
    response is linear in it."""
    n = len(y_meas)
    h = tr.h
    Phi, Gam = second_order_step(c2, tau, np.array([h]))
    F, g_h = Phi[0], Gam[0]
    g = ch.start[:, None] * g_h[None, :]
    if len(ch.step):
        uniq, inv = np.unique(np.round(ch.after, 9), return_inverse=True)
        _, G_u = second_order_step(c2, tau, uniq)
        np.add.at(g, ch.step, ch.delta[:, None] * G_u[inv])
    tr_f = float(F[0, 0] + F[1, 1])
    det = float(F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0])
    den = [1.0, -tr_f, det]
    out = np.full(n, np.nan)
    for i0, i1 in tr.segments:
        y0 = float(y_meas[i0])
        out[i0] = y0
        if i1 - i0 < 3:
            continue
        # the response to the inputs from rest at 0, and to a unit initial angle and rate
        m = i1 - i0 - 1
        f = g[i0 + 1 : i1 - 1, 0] - F[1, 1] * g[i0 : i1 - 2, 0] + F[0, 1] * g[i0 : i1 - 2, 1]
        free = _two_pole(den, f, float(g[i0, 0]), 0.0, m)
        unit_y = _two_pole(den, np.zeros(m - 1), float(F[0, 0]), 1.0, m)
        unit_v = _two_pole(den, np.zeros(m - 1), float(F[0, 1]), 0.0, m)
        # the initial state (the rate is not measured; a delay line warmed with guessed
        # commands leaves a state error) by least squares over the segment
        sel = tr.att_mask[i0 + 1 : i1]
        A = np.column_stack([unit_y, unit_v])[sel]
        r = (y_meas[i0 + 1 : i1] - free)[sel]
        x0 = np.linalg.lstsq(A, r, rcond=None)[0] if len(r) >= 2 else np.array([y0, 0.0])
        out[i0 + 1 : i1] = free + x0[0] * unit_y + x0[1] * unit_v
    return out


def _two_pole(den: list[float], f: FloatArray, y1: float, y0: float, m: int) -> FloatArray:
    """``y_1 .. y_m`` of ``y_{k+2} = -den[1] y_{k+1} - den[2] y_k + f_k`` from ``y_0, y_1``."""
    rest = lfilter([1.0], den, f[: m - 1], zi=lfiltic([1.0], den, [y1, y0]))[0]
    out: FloatArray = np.concatenate([[y1], rest])
    return out


def _piecewise(
    tr: Track, y_meas: FloatArray, ch: _Changes, c2: float, tau: float, inv_rate: float
) -> FloatArray:
    """The rate-limited replay, piece by piece (see :func:`simulate_axis`)."""
    n = len(y_meas)
    h = tr.h
    rate = 1.0 / inv_rate
    changes: dict[int, list[tuple[float, float]]] = {}
    for i, d, s in zip(ch.step.tolist(), ch.delta.tolist(), ch.after.tolist(), strict=True):
        changes.setdefault(i, []).append((h - s, d))
    out = np.full(n, np.nan)
    st = ch.start.tolist()
    for i0, i1 in tr.segments:
        y = float(y_meas[i0])
        v = _initial_rate(y_meas, i0, i1, h)
        out[i0] = y
        seg = [y]
        for i in range(i0, i1 - 1):
            tgt = st[i]
            t_prev = 0.0
            for t_at, d in (*changes.get(i, ()), (h, 0.0)):
                dt = t_at - t_prev
                if dt > 0.0:
                    if c2 > 0.0:
                        Phi, Gam = second_order_step(c2, tau, np.array([dt]))
                        x = Phi[0] @ np.array([y, v]) + Gam[0] * tgt
                        y, v = float(x[0]), max(-rate, min(rate, float(x[1])))
                    else:
                        y = _limited_step(y, tgt, dt, tau, rate)
                tgt += d
                t_prev = t_at
            seg.append(y)
        out[i0:i1] = seg
    return out


def attitude_residuals(tr: Track, P: Params, axes: Sequence[str]) -> FloatArray:
    """Measured minus replayed attitude [rad] on the track's attitude samples, ``axes`` in
    turn."""
    m = tr.att_mask
    out: FloatArray = np.concatenate([(tr.cols[a] - simulate_axis(tr, P, a))[m] for a in axes])
    return out


def simulate_attitude(tr: Track, P: Params) -> dict[str, FloatArray]:
    """Both axes (see :func:`simulate_axis`)."""
    return {ax: simulate_axis(tr, P, ax) for ax in AXES}


# -- thrust and translational dynamics -------------------------------------------------------------

_THRUST_SHAPES = tuple(c.thrust_shape for c in CATALOG.values() if c.thrust_shape is not None)
_THRUST_FILTERS = tuple(c.thrust_filter for c in CATALOG.values() if c.thrust_filter is not None)


def thrust_per_body_mass(Tc: FloatArray, U: FloatArray, P: Params, ctx: Context) -> FloatArray:
    """Commanded thrust acceleration ``T_d`` [m/s^2] (per the file's mass), before the lag."""
    if ctx.voltage_power:
        Td = (Tc - P["T_h"]) / P["a_T"] * np.power(np.maximum(U, 1e-9) / ctx.U_ref, P["volt_exp"])
    else:
        Td = (Tc - P["T_h"] - P["b_T"] * (U - ctx.U_ref)) / P["a_T"]
    for shape in _THRUST_SHAPES:  # the catalog's (the thrust curve)
        shaped = shape(Td, Tc, P, ctx)
        if shaped is not None:
            Td = shaped
    out: FloatArray = np.where(Tc > 0.0, np.maximum(Td, 0.0), 0.0)
    return out


def inverse_mass(tr: Track, P: Params, ctx: Context) -> FloatArray:
    """``1 / m`` [1/kg] per interval (a payload change blends over its interval)."""
    m0 = ctx.m_body + P["payload"]
    n = len(tr.Tc)
    inv = np.full(n, 1.0 / m0)
    dm = P["dm"]
    key = f"t_change@{tr.index}"
    if dm != 0.0 and key in P:
        tc = P[key]
        frac = np.clip((tr.t[1:] - tc) / tr.h, 0.0, 1.0)
        inv = (1.0 - frac) / m0 + frac / (m0 + dm)
    return inv


def thrust_series(tr: Track, P: Params, ctx: Context) -> FloatArray:
    """Thrust acceleration of the vehicle's actual mass, lagged, per interval [m/s^2] (before
    the ground effect, which depends on the state)."""
    Td = thrust_per_body_mass(tr.Tc, tr.U, P, ctx)
    for filt in _THRUST_FILTERS:  # the catalog's (the thrust lag)
        filtered = filt(Td, P, tr.h)
        if filtered is not None:
            Td = filtered
    out: FloatArray = Td * (ctx.m_body * inverse_mass(tr, P, ctx))
    return out


_ACC_TERMS = tuple(c.acc_term for c in CATALOG.values() if c.acc_term is not None)
"""The catalog's additive accelerations, in catalog order."""
_THRUST_GAINS = tuple(c.thrust_gain for c in CATALOG.values() if c.thrust_gain is not None)


def interval_acc(
    tr: Track,
    P: Params,
    ctx: Context,
    T: FloatArray,
    b: FloatArray,
    v: FloatArray,
    vv: FloatArray,
    p: FloatArray,
    inv_m: FloatArray,
) -> FloatArray:
    """Mean acceleration (n, 3) [m/s^2] of intervals with thrust ``T`` (lagged, mass-scaled),
    thrust axis ``b``, velocity ``v``, ``|v| v``, position ``p`` (all per interval)."""
    for gain_of in _THRUST_GAINS:  # the catalog's (the ground effect)
        gain = gain_of(p[:, 2], P)
        if gain is not None:
            T = T * gain
    acc = T[:, None] * b
    acc[:, 2] -= G
    for term in _ACC_TERMS:  # the forces of the catalog (drag, quadratic drag, wind)
        a = term(P, ctx, v, vv, p, inv_m)
        if a is not None:
            acc += a
    return acc


def predict_acc(tr: Track, P: Params, ctx: Context) -> FloatArray:
    """One-step prediction of every interval's mean acceleration (n - 1, 3) [m/s^2] from the
    measured state, commands and voltage."""
    T = thrust_series(tr, P, ctx)
    inv_m = inverse_mass(tr, P, ctx)
    return interval_acc(tr, P, ctx, T, tr.b_mid, tr.v_mid, tr.vv_mid, tr.p_mid, inv_m)


def acc_windows(tr: Track, P: Params, ctx: Context) -> tuple[FloatArray, FloatArray]:
    """(measured, predicted) window-mean accelerations (k, 3) [m/s^2]."""
    pred = predict_acc(tr, P, ctx)
    w = tr.window
    return window_mean(tr.acc_meas, tr.win_start, w), window_mean(pred, tr.win_start, w)


def predict_displacement(
    tr: Track, P: Params, ctx: Context, att: dict[str, FloatArray] | None = None
) -> tuple[FloatArray, FloatArray]:
    """(measured, predicted) displacement over the horizon (k, 3) [m] from each position start:
    integrated from the measured position and velocity with the simulated attitude."""
    if att is None:
        att = simulate_attitude(tr, P)
    starts = tr.pos_start
    H = tr.horizon
    h = tr.h
    if len(starts) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    roll = np.where(np.isnan(att["roll"]), tr.cols["roll"], att["roll"])
    pitch = np.where(np.isnan(att["pitch"]), tr.cols["pitch"], att["pitch"])
    b_pts = thrust_axis(roll, pitch, tr.cols["yaw"])
    b_mid = 0.5 * (b_pts[1:] + b_pts[:-1])
    T = thrust_series(tr, P, ctx)
    inv_m_all = inverse_mass(tr, P, ctx)
    P0 = np.column_stack([tr.cols["x"], tr.cols["y"], tr.cols["z"]])
    V0 = np.column_stack([tr.cols["vx"], tr.cols["vy"], tr.cols["vz"]])
    p = P0[starts].copy()
    v = V0[starts].copy()
    for k in range(H):
        j = starts + k
        speed = np.linalg.norm(v, axis=1)
        a = interval_acc(tr, P, ctx, T[j], b_mid[j], v, speed[:, None] * v, p, inv_m_all[j])
        p = p + v * h + 0.5 * a * h * h
        v = v + a * h
    meas = P0[starts + H] - P0[starts]
    return meas, p - P0[starts]
