"""Causes of the attitude loop: delay, gain, time constant (vehicle-file values); bias, rate
limit, second-order response (emulator effects). The replay is :func:`..model.simulate_axis`:
``c y'' + tau y' + y = k u(t - delay) + bias`` with ``|y'| <= max_rate``."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from companion.config import VehicleParams
from sim_autopilot.config import (
    AttitudeBias,
    AttitudeResponse,
    EffectsConfig,
    EmulatorConfig,
    RateLimit,
)
from sysid.discrepancy.causes.spec import (
    Cause,
    DataView,
    FitView,
    Hidden,
    Params,
    ParamSpec,
    axis_params,
    from_null,
    sign,
)
from sysid.discrepancy.synth import PHYSICS_DT

rep = dataclasses.replace
AXES = ("roll", "pitch")


def second_order_of(P: Params) -> tuple[float, float]:
    """(natural frequency [rad/s], damping) of a fitted second-order attitude loop, the mean of
    the axes fitted (the emulator's effect has one for both axes)."""
    axes = [ax for ax in AXES if P.get(f"c2_{ax}", 0.0) > 0.0]
    wn = [1.0 / math.sqrt(P[f"c2_{ax}"]) for ax in axes]
    zeta = [P[f"tau_{ax}"] * w / 2.0 for ax, w in zip(axes, wn, strict=True)]
    # within the emulator's ranges (sim_autopilot.config.AttitudeResponse)
    return float(np.clip(np.mean(wn), 2.0, 200.0)), float(np.clip(np.mean(zeta), 0.1, 3.0))


def _few_transients(data: DataView) -> str | None:
    """Delay, time constant and rate limit need command changes to show."""
    steps = 0
    for ax in data.axes:
        for tr in data.train:
            du = np.abs(np.diff(tr.cols[f"{ax}_cmd"]))[tr.att_mask[1:]]
            steps += int(np.sum(du > math.radians(1.0)))
    if steps < 5:
        return (
            f"the attitude command hardly changes ({steps} changes above 1 deg per sample): "
            "transients are needed to see a delay, a time constant or a rate limit"
        )
    return None


def _random_axes(rng: np.random.Generator) -> tuple[str, ...]:
    return [("roll",), ("pitch",), ("roll", "pitch")][int(rng.integers(0, 3))]


# -- delay ----------------------------------------------------------------------------------------


def _delay_hidden(vehicle: VehicleParams, rng: np.random.Generator, sg: float) -> Hidden:
    a = vehicle.attitude
    lo, hi = (0.003, 0.12) if sg > 0 else (0.003, 0.06)

    def snapped(s: float) -> float:  # the emulator rounds the delay to its physics step
        return round((a.delay + sg * s) / PHYSICS_DT) * PHYSICS_DT

    return Hidden(
        "delay",
        lambda c, s: rep(c, attitude=rep(c.attitude, delay=snapped(s))),
        (lo, hi),
        True,
        lambda s: {"delay": snapped(s) - a.delay},
        info={"sign": sg},
    )


DELAY = Cause(
    "delay",
    "parameter",
    "attitude",
    (ParamSpec("delay", "delay", "s", 0.0, 0.4, timing=True, fd_step=1e-3),),
    "attitude",
    "model attitude rate",
    "roll/pitch residual proportional to the response rate, cross-correlated with the "
    "command at small lags (response early or late)",
    order=0,
    null=lambda v: {"delay": v.attitude.delay},
    generator=_delay_hidden,
    size_channel="att",
    untestable=_few_transients,
    starts=lambda view, P: [{"delay": float(d)} for d in np.arange(0.0, 0.3 + 1e-9, view.h / 2.0)],
    vehicle_file=lambda P, m_b: {"attitude.delay": P["delay"]},
)

# -- gain and time constant -----------------------------------------------------------------------


def _scaled_axes(
    name: str,
    key: str,
    vehicle: VehicleParams,
    rng: np.random.Generator,
    sg: float,
    rng_s: tuple[float, float],
) -> Hidden:
    """A per-axis vehicle-file value ``<key>_<axis>`` scaled by ``1 + sign s`` on random axes."""
    a = vehicle.attitude
    axes = _random_axes(rng)

    def ap(c: EmulatorConfig, s: float) -> EmulatorConfig:
        kw = {f"{key}_{ax}": getattr(a, f"{key}_{ax}") * (1 + sg * s) for ax in axes}
        return rep(c, attitude=rep(c.attitude, **kw))

    return Hidden(
        name,
        ap,
        rng_s,
        True,
        lambda s: {f"{key}_{ax}": getattr(a, f"{key}_{ax}") * sg * s for ax in axes},
        info={"axes": axes, "sign": sg},
    )


ATTITUDE_GAIN = Cause(
    "attitude_gain",
    "parameter",
    "attitude",
    axis_params("k", "k", "-", 0.3, 2.0, fd_step=1e-3),
    "attitude",
    "commanded angle",
    "roll/pitch residual proportional to the commanded angle (steady-state error)",
    order=1,
    null=lambda v: {"k_roll": v.attitude.k_roll, "k_pitch": v.attitude.k_pitch},
    generator=lambda v, rng, sg: _scaled_axes("attitude_gain", "k", v, rng, sg, (0.003, 0.3)),
    size_channel="att",
    starts=from_null,
    separated_by=(("rate_limit", "attitude steps of several amplitudes, small (2 deg) to large"),),
    vehicle_file=lambda P, m_b: {"attitude.k_roll": P["k_roll"], "attitude.k_pitch": P["k_pitch"]},
)

ATTITUDE_TIME_CONSTANT = Cause(
    "attitude_time_constant",
    "parameter",
    "attitude",
    axis_params("tau", "tau", "s", 0.005, 1.0, timing=True, fd_step=2e-4),
    "attitude",
    "model attitude rate",
    "roll/pitch residual in the transients only (response too fast or too slow), none in "
    "steady state",
    order=2,
    null=lambda v: {"tau_roll": v.attitude.tau_roll, "tau_pitch": v.attitude.tau_pitch},
    generator=lambda v, rng, sg: _scaled_axes(
        "attitude_time_constant", "tau", v, rng, sg, (0.01, 1.0) if sg > 0 else (0.01, 0.6)
    ),
    size_channel="att",
    starts=from_null,
    untestable=_few_transients,
    vehicle_file=lambda P, m_b: {
        "attitude.tau_roll": P["tau_roll"],
        "attitude.tau_pitch": P["tau_pitch"],
    },
)

# -- bias -----------------------------------------------------------------------------------------


def _bias_hidden(vehicle: VehicleParams, rng: np.random.Generator, sg: float) -> Hidden:
    axes = _random_axes(rng)
    signs = {ax: sign(rng) for ax in axes}

    def ab(c: EmulatorConfig, s: float) -> EmulatorConfig:
        bias = AttitudeBias(True, signs.get("roll", 0.0) * s, signs.get("pitch", 0.0) * s)
        return rep(c, effects=rep(c.effects, attitude_bias=bias))

    return Hidden(
        "attitude_bias",
        ab,
        (0.0003, 0.1),
        True,
        lambda s: {f"bias_{ax}": signs[ax] * s for ax in axes},
        info={"axes": axes, "signs": signs},
    )


def _bias_emulator(e: EffectsConfig) -> dict[str, float]:
    b = e.attitude_bias
    return {"bias_roll": b.roll, "bias_pitch": b.pitch} if b.enabled else {}


ATTITUDE_BIAS = Cause(
    "attitude_bias",
    "structural",
    "attitude",
    axis_params("bias", "bias", "rad", -0.3, 0.3, fd_step=1e-4),
    "attitude",
    "constant",
    "constant roll/pitch residual (IMU misalignment or CG offset)",
    order=11,
    null=lambda v: {"bias_roll": 0.0, "bias_pitch": 0.0},
    generator=_bias_hidden,
    size_channel="att",
    starts=from_null,
    emulator=_bias_emulator,
    emulator_table=lambda P, ctx: (
        "attitude_bias",
        {"roll": P["bias_roll"], "pitch": P["bias_pitch"]},
    ),
)

# -- rate limit -----------------------------------------------------------------------------------


def _rate_emulator(e: EffectsConfig) -> dict[str, float]:
    r = e.rate_limit
    return {"inv_rate": 1.0 / r.max_rate} if r.enabled else {}


def _rate_table(P: Params, ctx: object) -> tuple[str, dict[str, float]] | None:
    if P["inv_rate"] <= 0:
        return None
    return "rate_limit", {"max_rate": min(1.0 / P["inv_rate"], 20.0)}


RATE_LIMIT = Cause(
    "rate_limit",
    "structural",
    "attitude",
    (ParamSpec("inv_rate", "max_rate", "rad/s", 0.0, 20.0, transform="inverse", fd_step=5e-3),),
    "attitude",
    "model attitude rate",
    "roll/pitch residual after large command steps only (the response ramps instead of "
    "following the exponential), none after small ones",
    order=12,
    null=lambda v: {"inv_rate": 0.0},
    generator=lambda v, rng, sg: Hidden(
        "rate_limit",
        lambda c, s: rep(c, effects=rep(c.effects, rate_limit=RateLimit(True, s))),
        (0.5, 8.0),
        False,
        lambda s: {"max_rate": s},
    ),
    size_channel="att",
    emulator=_rate_emulator,
    untestable=_few_transients,
    starts=lambda view, P: [
        {"inv_rate": 1.0 / v} for v in (0.3, 0.5, 0.8, 1.2, 2.0, 3.0, 5.0, 8.0)
    ],
    emulator_table=_rate_table,
    emulator_off={"max_rate": math.inf},
)

# -- second-order response ------------------------------------------------------------------------


def _response_hidden(vehicle: VehicleParams, rng: np.random.Generator, sg: float) -> Hidden:
    a = vehicle.attitude
    tau = 0.5 * (a.tau_roll + a.tau_pitch)

    def second(s: float) -> AttitudeResponse:  # c = s tau^2: zeta = 1 / (2 sqrt(s))
        return AttitudeResponse(True, 1.0 / (tau * math.sqrt(s)), 0.5 / math.sqrt(s))

    return Hidden(
        "attitude_response",
        lambda c, s: rep(c, effects=rep(c.effects, attitude_response=second(s))),
        (0.03, 2.0),
        True,
        lambda s: {f"omega_n_{ax}": second(s).natural_frequency for ax in AXES},
    )


def _response_emulator(e: EffectsConfig) -> dict[str, float]:
    ar = e.attitude_response
    if not ar.enabled:
        return {}
    out: dict[str, float] = {}
    for ax in AXES:
        out[f"c2_{ax}"] = 1.0 / ar.natural_frequency**2
        out[f"tau_{ax}"] = 2.0 * ar.damping / ar.natural_frequency
    return out


def _response_starts(view: FitView, P: Params) -> list[dict[str, float]]:
    out = []
    for wn in (6.0, 10.0, 16.0, 25.0, 40.0):
        for zeta in (0.5, 0.8, 1.2):
            out.append(
                {
                    k: (1.0 / wn**2 if k.startswith("c2") else 2.0 * zeta / wn)
                    for k in view.keys("attitude_response")
                }
            )
    return out


def _response_table(P: Params, ctx: object) -> tuple[str, dict[str, float]] | None:
    if not any(P.get(f"c2_{ax}", 0.0) > 0.0 for ax in AXES):
        return None  # first order: the effect is off
    wn, zeta = second_order_of(P)
    return "attitude_response", {"natural_frequency": wn, "damping": zeta}


ATTITUDE_RESPONSE = Cause(
    "attitude_response",
    "structural",
    "attitude",
    axis_params("omega_n", "c2", "rad/s", 0.0, 0.05, "rsqrt", fd_step=2e-5),
    "attitude",
    "model attitude rate",
    "roll/pitch residual that oscillates after command steps or starts late and catches up "
    "(an S-shaped step response): the attitude loop is not first order",
    order=16,
    null=lambda v: {"c2_roll": 0.0, "c2_pitch": 0.0},
    generator=_response_hidden,
    size_channel="att",
    also_free=("tau_roll", "tau_pitch"),
    emulator=_response_emulator,
    starts=_response_starts,
    emulator_table=_response_table,
    emulator_off={"natural_frequency": math.inf, "damping": 0.0},
)

CAUSES = (
    DELAY,
    ATTITUDE_GAIN,
    ATTITUDE_TIME_CONSTANT,
    ATTITUDE_BIAS,
    RATE_LIMIT,
    ATTITUDE_RESPONSE,
)
