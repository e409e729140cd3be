"""What a catalog entry holds: a cause's parameters and every piece of per-cause knowledge the
analysis uses, as data or as a callable defined next to the entry (one module per family in
:mod:`sysid.discrepancy.causes`).

The hooks, by the stage that calls them:

- replay (:mod:`..model`): ``null`` the cause's model parameters at the simulation as given
  (from the vehicle file), ``emulator`` their values when an emulator file switches the
  matching effect on, ``context`` the constants that effect fixes (:class:`..model.Context`),
  ``acc_term`` its additive acceleration in the translational replay (a force: drag, wind),
  ``thrust_shape``, ``thrust_filter``, ``thrust_gain`` how it changes the thrust (curve, lag,
  ground effect); the attitude loop (delay, gain, time constant, bias, rate limit, second
  order), the thrust map (scale, offset, voltage) and the mass are the replay's own structure in
  :mod:`..model`, which reads their keys;
- testability (:mod:`..testability`): ``untestable`` why the data cannot test it (or None);
- selection (:mod:`..selection`): ``signature`` the variable its residual follows (one the
  selection computes, or its own ``signature_of``);
- fitting (:mod:`..selection`): ``keys`` the model parameters it frees (default: its
  parameters on the testable axes and ``also_free``), ``bounds`` of keys that are not
  parameters (per log, per basis function), ``fd_step`` their difference steps, ``starts`` the
  points its fit starts from, ``solve`` a linear least-squares solution of its keys (the fit
  alternates it with the other free parameters), ``event`` an event of a flight rather than a
  property of the vehicle (its time is refitted on every log);
- writing (:mod:`..extend`, :func:`..catalog.file_updates`): ``vehicle_file`` the
  vehicle-file values it sets, ``emulator_table`` the emulator ``[effects.*]`` table it
  switches on (``emulator_off`` its fields when the effect is off), ``note`` the comment lines
  of a finding no file can hold;
- the bench (:mod:`..bank`): ``generator`` the shape of a hidden effect, ``size_channel`` the
  channel of its effect size.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np

from companion.config import VehicleParams
from sim_autopilot.config import EffectsConfig, EmulatorConfig
from sim_autopilot.wind.fields import WindField
from sysid.discrepancy.data import FloatArray, Track

if TYPE_CHECKING:
    from sysid.discrepancy.fitting import Residuals
    from sysid.discrepancy.model import Context
    from sysid.discrepancy.selection import Problem

G = 9.81
"""Gravity [m/s^2], as the emulator and the thesis."""

Kind = Literal["parameter", "structural"]
Transform = Literal["identity", "sqrt", "inverse", "rsqrt"]
Group = Literal["attitude", "acc"]
"""Which sub-model a cause belongs to: the attitude loop (roll and pitch channels, free-run
replay) or the translational dynamics (acceleration channels, one-step prediction)."""
RelativeTo = Literal["nominal", "body_mass"]
SizeChannel = Literal["att", "acc", "acc_xy", "acc_z"]
Params = Mapping[str, float]
AccTerm = Callable[
    [Params, "Context", FloatArray, FloatArray, FloatArray, FloatArray], FloatArray | None
]
"""``(P, ctx, v, vv, p, inv_m) -> a``: an additive acceleration (n, 3) [m/s^2, ENU] per interval
from the velocity ``v`` [m/s], ``|v| v`` [m^2/s^2], the position ``p`` [m] and ``1 / m``
[1/kg] per interval; None when it is zero (the cause at its null)."""
SignatureFn = Callable[[Track, int, Params, "Context"], FloatArray]
"""``(tr, i, P_nominal, ctx) -> x``: a cause's own signature variable at each acceleration
window of ``tr`` for acceleration axis ``i`` (0 x, 1 y, 2 z), under the nominal parameters."""


def hover_command(vehicle: VehicleParams) -> float:
    """The nominal hover command ``a_T g + T_h`` at ``U = U_ref``."""
    return vehicle.thrust.a_T * G + vehicle.thrust.T_h


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter of a cause.

    ``key`` the model parameter (:mod:`..model`); ``name`` as reported; ``unit``; ``lower``,
    ``upper`` physical bounds of the *model* parameter, absolute or, with ``relative_to``,
    multiples of the nominal value (``"nominal"``) or of the vehicle file's mass
    (``"body_mass"``); ``transform`` how the reported value is made from the model value
    ("identity", "sqrt": the ground effect is fitted as R^2, "inverse": the rate limit is
    fitted as 1 / max_rate, "rsqrt": omega_n from c = 1 / omega_n^2); ``axis`` roll/pitch for
    per-axis parameters; ``timing``: a timing quantity (a delay, a lag, a time constant), which
    must differ from the null by more than the commands' timing resolution (:mod:`..timing`):
    a constant timing offset of the log up to one sample looks like a delay, and command
    instants known only to one sample smear the response like a slower time constant;
    ``fd_step`` the forward-difference step of the Jacobian (in the parameter's unit; times
    the body mass with ``relative_to="body_mass"``; at least ``1e-3 |value|`` with
    ``fd_relative``).
    """

    key: str
    name: str
    unit: str
    lower: float
    upper: float
    transform: Transform = "identity"
    axis: str | None = None
    relative_to: RelativeTo | None = None
    timing: bool = False
    fd_step: float = 1e-3
    fd_relative: bool = False

    def bounds(self, nominal: Params, m_body: float) -> tuple[float, float]:
        """The bounds of the model parameter [its unit]."""
        if self.relative_to is None:
            return self.lower, self.upper
        ref = m_body if self.relative_to == "body_mass" else nominal[self.key]
        lo, hi = self.lower * ref, self.upper * ref
        return min(lo, hi), max(lo, hi)

    def step(self, value: float, m_body: float) -> float:
        """The forward-difference step at ``value``."""
        if self.relative_to == "body_mass":
            return self.fd_step * m_body
        if self.fd_relative:
            return max(self.fd_step, 1e-3 * abs(value))
        return self.fd_step


def axis_params(
    name: str,
    key: str,
    unit: str,
    lo: float,
    hi: float,
    tr: Transform = "identity",
    timing: bool = False,
    fd_step: float = 1e-3,
) -> tuple[ParamSpec, ...]:
    """One parameter per attitude axis: ``<key>_roll``, ``<key>_pitch``."""
    return tuple(
        ParamSpec(
            f"{key}_{ax}",
            f"{name}_{ax}",
            unit,
            lo,
            hi,
            transform=tr,
            axis=ax,
            timing=timing,
            fd_step=fd_step,
        )
        for ax in ("roll", "pitch")
    )


class FitView(Protocol):
    """What a cause's fitting hooks see of the selection (:class:`..selection.Selector`)."""

    prob: Problem
    h: float
    bounds: dict[str, tuple[float, float]]

    def keys(self, cause: str) -> tuple[str, ...]: ...

    def train_residuals(self, P: Params, channels: Sequence[str]) -> Residuals: ...

    def acc_windows(self, tr: Track, P: Params) -> tuple[FloatArray, FloatArray]: ...

    def thrust_windows(self, tr: Track, P: Params) -> FloatArray: ...


@dataclass(frozen=True, slots=True)
class DataView:
    """What testability hooks see: the training and validation tracks and what can be
    predicted on them. ``radius`` [m] the vehicle's, ``U_ref`` [V]."""

    train: Sequence[Track]
    validate: Sequence[Track]
    axes: tuple[str, ...]
    acc_channels: tuple[str, ...]
    radius: float
    U_ref: float
    velocity: bool
    """The translational channels come from a recorded velocity."""
    no_horizontal: str | None = None
    """Why the horizontal acceleration is not predicted, when it is not."""


@dataclass(frozen=True, slots=True)
class Event:
    """A cause that is an event of a flight (a payload picked up): keys per log.

    ``keys(tracks)`` its per-log keys; ``window(tr)`` where the event may lie in a log [s]
    (the upper end: no event in this log, the keys' start); ``adapt(view, P, tracks)`` the
    event's keys on logs it was not fitted on (the event's time is not a vehicle property);
    ``fd_step(h)`` [s]. The validation gain of an event is judged per log against a free
    offset per log (both residuals lose their mean per log).
    """

    prefix: str
    keys: Callable[[Sequence[Track]], tuple[str, ...]]
    window: Callable[[Track], tuple[float, float]]
    adapt: Callable[[FitView, Params, Sequence[Track]], dict[str, float]]
    fd_step: Callable[[float], float]


@dataclass(frozen=True, slots=True)
class Hidden:
    """A hidden effect: the truth's modification at magnitude ``s`` and the parameter the
    analysis must recover (``expected(s)``: name in the finding, deviation from its null);
    ``expected_from_truth``, when the expected value is a property of the flights (the wind
    along the path), from the training flights' ground truth."""

    effect: str
    apply: Callable[[EmulatorConfig, float], EmulatorConfig]
    s_range: tuple[float, float]
    increasing: bool
    param: Callable[[float], dict[str, float]]
    wind: Callable[[float], WindField | None] = lambda s: None
    payload: Callable[[float, int], tuple[tuple[float, float], ...]] = lambda s, i: ()
    info: dict[str, Any] = field(default_factory=dict)
    expected_from_truth: Callable[[Sequence[Mapping[str, FloatArray]]], dict[str, float]] | None = (
        None
    )


def sign(rng: np.random.Generator) -> float:
    """+1 or -1 with equal odds."""
    return 1.0 if rng.random() < 0.5 else -1.0


def from_null(view: FitView, P: Params) -> list[dict[str, float]]:
    """The starts of a cause whose fit from the simulation as given finds it (the residual is
    smooth and nearly linear in its parameters): none besides that point."""
    return []


def _no_values(_: EffectsConfig) -> dict[str, float]:
    return {}


@dataclass(frozen=True, slots=True)
class Cause:
    """A candidate cause: its parameters, sub-model, channel, signature variable and meaning;
    ``also_free`` model parameters fitted with it (not tested against a null: the time
    constants a second-order response reinterprets); ``separated_by``: for a rival the data
    may not tell it from, the flight that would; ``alt_params``: the parameters of another
    form the simulation may use (the power-law voltage map); ``order``: its place in reports
    and in the bench's rotation; the hooks of the module docstring."""

    name: str
    kind: Kind
    group: Group
    params: tuple[ParamSpec, ...]
    channel: str
    signature: str
    explains: str
    order: int
    null: Callable[[VehicleParams], dict[str, float]]
    generator: Callable[[VehicleParams, np.random.Generator, float], Hidden]
    size_channel: SizeChannel
    also_free: tuple[str, ...] = ()
    separated_by: tuple[tuple[str, str], ...] = ()
    alt_params: tuple[ParamSpec, ...] = ()
    refit: bool = True
    """A parameter cause freed in the base refit of the screening (:mod:`..selection`)."""
    emulator: Callable[[EffectsConfig], dict[str, float]] = _no_values
    context: Callable[[Context, EffectsConfig], Context] | None = None
    acc_term: AccTerm | None = None
    thrust_shape: Callable[[FloatArray, FloatArray, Params, Context], FloatArray | None] | None = (
        None
    )
    """``(T_d, T_c, P, ctx) -> T_d``: reshapes the thrust map's output before the clip at 0."""
    thrust_filter: Callable[[FloatArray, Params, float], FloatArray | None] | None = None
    """``(T_d, P, h) -> T_d``: dynamics of the thrust per interval (``h`` [s] the grid step)."""
    thrust_gain: Callable[[FloatArray, Params], FloatArray | None] | None = None
    """``(z, P) -> gain``: a state-dependent factor of the thrust at altitude ``z`` [m]."""
    signature_of: SignatureFn | None = None
    """Its own signature variable (acceleration causes), when ``signature`` is none of those
    the selection computes (:meth:`..selection.Selector.signature_samples`)."""
    untestable: Callable[[DataView], str | None] | None = None
    keys: Callable[[FitView], tuple[str, ...]] | None = None
    bounds: Callable[[Problem], dict[str, tuple[float, float]]] | None = None
    fd_step: Callable[[str, float], float | None] | None = None
    starts: Callable[[FitView, Params], list[dict[str, float]]] | None = None
    """None only for a cause with ``solve``; :func:`from_null` when the nominal point is the
    only start."""
    solve: Callable[[FitView, Params], dict[str, float]] | None = None
    event: Event | None = None
    vehicle_file: Callable[[Params, float], dict[str, float]] | None = None
    emulator_table: Callable[[Params, Context], tuple[str, dict[str, float]] | None] | None = None
    note: Callable[[Mapping[str, float]], list[str]] | None = None
    emulator_off: Mapping[str, float] = field(default_factory=dict)
    """The fields of its emulator table when the effect is off and the table cannot be made
    from the null (a rate limit: ``max_rate`` infinite)."""

    def separating_flight(self, rival: str) -> str | None:
        """The flight that tells this cause from ``rival``, if known (the catalog adds the
        rivals' entries to ``separated_by``)."""
        for name, flight in self.separated_by:
            if name == rival:
                return flight
        return None

    @property
    def n_params(self) -> int:
        """Number of free parameters (per-log parameters of payload_change counted once per log
        by the fitter, not here)."""
        return len(self.params)

    @property
    def all_params(self) -> tuple[ParamSpec, ...]:
        """Its parameters of every form."""
        return self.params + self.alt_params
