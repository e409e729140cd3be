"""The catalog of candidate causes of a sim-to-real discrepancy, and the selection gates.

Every cause is a parameterised extension of the replay simulation (:mod:`.model`) with a null
value (at which it changes nothing: the simulation as given), physical bounds, the channels it
acts on and the residual signature it explains. Names are fixed (they appear in report.json):

parameter mismatches (a value of the vehicle file is wrong)
    ``delay``                  attitude transport delay beta [s] (both axes);
    ``attitude_gain``          k_roll, k_pitch [-];
    ``attitude_time_constant`` tau_roll, tau_pitch [s];
    ``thrust_scale``           a_T of eq. 1-11 [1/(m/s^2)] (thrust per command);
    ``thrust_offset``          T_h [-] (command at zero thrust acceleration, U = U_ref);
    ``thrust_voltage``         b_T [1/V] (or the exponent of a power-law voltage map);
    ``mass``                   total mass in flight [kg] (a constant payload; thrust is
                               normalised by the vehicle file's mass, as in the emulator);
    ``linear_drag``            k_D [kg/s];

structural effects (something the simulation does not have; null = effect off)
    ``thrust_lag``             first-order motor lag tau [s];
    ``quadratic_drag``         -c |v| v [N], c [kg/m];
    ``ground_effect``          Cheeseman-Bennett gain 1 / (1 - (R / 4z)^2), rotor radius R [m];
    ``attitude_bias``          constant offset of the attained roll and pitch [rad];
    ``rate_limit``             largest roll/pitch rate [rad/s] (fitted as its inverse, null 0);
    ``thrust_curve``           T_d (1 + curvature (T_c - T_c_ref)), T_c_ref the nominal hover
                               command (so that the curve does not move the hover point);
    ``payload_change``         a mass step delta_mass [kg] at an unknown time in each log;
    ``wind``                   a horizontal force that depends on the position: fitted here as
                               a smooth map (Gaussian radial basis) only to show it; model it
                               with the GP disturbance map (companion.gp);
    ``attitude_response``      the attitude loop is second order: ``c y'' + tau y' + y = k u``
                               with ``c = 1 / omega_n^2`` [s^2] (null 0: first order), fitted
                               with the time constants ``tau = 2 zeta / omega_n`` (plus the
                               delay, a parameter of its own); reported as natural frequency
                               omega_n [rad/s] and damping zeta.

The definitions of the structural effects are those of the emulator
(:mod:`sim_autopilot.physics.effects`), so that a finding can be written into an emulator file.

:data:`GATES` holds the thresholds of the selection (:mod:`.selection`); tests must not import
them (they would test the thresholds against themselves).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Kind = Literal["parameter", "structural"]
Transform = Literal["identity", "sqrt", "inverse", "rsqrt"]
Group = Literal["attitude", "acc"]
"""Which sub-model a cause belongs to: the attitude loop (roll and pitch channels, free-run
replay) or the translational dynamics (acceleration channels, one-step prediction)."""

PARAMETER_CAUSES: tuple[str, ...] = (
    "delay",
    "attitude_gain",
    "attitude_time_constant",
    "thrust_scale",
    "thrust_offset",
    "thrust_voltage",
    "mass",
    "linear_drag",
)
STRUCTURAL_CAUSES: tuple[str, ...] = (
    "thrust_lag",
    "quadratic_drag",
    "ground_effect",
    "attitude_bias",
    "rate_limit",
    "thrust_curve",
    "payload_change",
    "wind",
    "attitude_response",
)
CAUSE_NAMES: tuple[str, ...] = PARAMETER_CAUSES + STRUCTURAL_CAUSES


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter of a cause.

    ``key`` the model parameter (:mod:`.model`); ``name`` as reported; ``unit``; ``lower``,
    ``upper`` physical bounds of the *model* parameter; ``transform`` how the reported value
    is made from the model value ("identity", "sqrt": the ground effect is fitted as R^2,
    "inverse": the rate limit is fitted as 1 / max_rate); ``axis`` roll/pitch for per-axis
    parameters; ``relative`` bounds are multiples of the nominal value rather than absolute;
    ``timing``: a timing quantity (a delay, a lag, a time constant), which must differ from the
    null by more than the commands' timing resolution (:mod:`.timing`): a constant timing
    offset of the log up to one sample looks like a delay, and command instants known only to
    one sample smear the response like a slower time constant.
    """

    key: str
    name: str
    unit: str
    lower: float
    upper: float
    transform: Transform = "identity"
    axis: str | None = None
    relative: bool = False
    timing: bool = False


@dataclass(frozen=True, slots=True)
class Cause:
    """A candidate cause: its parameters, sub-model, channel, signature variable and meaning;
    ``also_free`` model parameters fitted with it (not tested against a null: the time
    constants a second-order response reinterprets); ``separated_by``: for a rival the data
    may not tell it from, the flight that would."""

    name: str
    kind: Kind
    group: Group
    params: tuple[ParamSpec, ...]
    channel: str
    signature: str
    explains: str
    also_free: tuple[str, ...] = ()
    separated_by: tuple[tuple[str, str], ...] = ()

    def separating_flight(self, rival: str) -> str | None:
        """The flight that tells this cause from ``rival`` (either side's entry), if known."""
        for name, flight in self.separated_by:
            if name == rival:
                return flight
        other = CATALOG.get(rival)
        if other is not None:
            for name, flight in other.separated_by:
                if name == self.name:
                    return flight
        return None

    @property
    def n_params(self) -> int:
        """Number of free parameters (per-log parameters of payload_change counted once per log
        by the fitter, not here)."""
        return len(self.params)


def _att(
    name: str,
    key: str,
    unit: str,
    lo: float,
    hi: float,
    tr: Transform = "identity",
    timing: bool = False,
) -> tuple[ParamSpec, ...]:
    return tuple(
        ParamSpec(f"{key}_{ax}", f"{name}_{ax}", unit, lo, hi, transform=tr, axis=ax, timing=timing)
        for ax in ("roll", "pitch")
    )


CATALOG: dict[str, Cause] = {
    c.name: c
    for c in (
        Cause(
            "delay",
            "parameter",
            "attitude",
            (ParamSpec("delay", "delay", "s", 0.0, 0.4, timing=True),),
            "attitude",
            "model attitude rate",
            "roll/pitch residual proportional to the response rate, cross-correlated with the "
            "command at small lags (response early or late)",
        ),
        Cause(
            "attitude_gain",
            "parameter",
            "attitude",
            _att("k", "k", "-", 0.3, 2.0),
            "attitude",
            "commanded angle",
            "roll/pitch residual proportional to the commanded angle (steady-state error)",
            separated_by=(
                ("rate_limit", "attitude steps of several amplitudes, small (2 deg) to large"),
            ),
        ),
        Cause(
            "attitude_time_constant",
            "parameter",
            "attitude",
            _att("tau", "tau", "s", 0.005, 1.0, timing=True),
            "attitude",
            "model attitude rate",
            "roll/pitch residual in the transients only (response too fast or too slow), none "
            "in steady state",
        ),
        Cause(
            "thrust_scale",
            "parameter",
            "acc",
            (ParamSpec("a_T", "a_T", "1/(m/s^2)", 0.25, 4.0, relative=True),),
            "acc_z",
            "thrust acceleration",
            "vertical acceleration residual proportional to the thrust acceleration",
        ),
        Cause(
            "thrust_offset",
            "parameter",
            "acc",
            (ParamSpec("T_h", "T_h", "-", 0.01, 0.99),),
            "acc_z",
            "constant",
            "constant vertical acceleration residual (hover command off)",
        ),
        Cause(
            "thrust_voltage",
            "parameter",
            "acc",
            (ParamSpec("b_T", "b_T", "1/V", -1.0, 1.0),),
            "acc_z",
            "battery voltage",
            "vertical acceleration residual that follows the battery voltage",
        ),
        Cause(
            "mass",
            "parameter",
            "acc",
            (ParamSpec("payload", "mass", "kg", -0.5, 3.0, relative=True),),
            "acc_z",
            "thrust acceleration",
            "acceleration residual proportional to the thrust (and a little to the drag): a "
            "heavier or lighter vehicle than the file",
            separated_by=(
                (
                    "thrust_scale",
                    "a hover with a known added mass (sysid's hover-with-weights routine): the "
                    "hover command then moves by the mass ratio",
                ),
            ),
        ),
        Cause(
            "linear_drag",
            "parameter",
            "acc",
            (ParamSpec("kD", "drag_kD", "kg/s", 0.0, 10.0),),
            "acc",
            "velocity",
            "acceleration residual proportional to the velocity, opposing it",
            separated_by=(("quadratic_drag", "steady legs at several speeds (1 to 5 m/s)"),),
        ),
        Cause(
            "thrust_lag",
            "structural",
            "acc",
            (ParamSpec("lag_tau", "tau", "s", 0.0, 1.0, timing=True),),
            "acc_z",
            "thrust command rate",
            "vertical acceleration residual opposite to the rate of the thrust command (the "
            "thrust arrives late)",
        ),
        Cause(
            "quadratic_drag",
            "structural",
            "acc",
            (ParamSpec("quad_c", "coefficient", "kg/m", 0.0, 5.0),),
            "acc",
            "speed times velocity",
            "acceleration residual growing with the square of the speed, opposing the velocity",
        ),
        Cause(
            "ground_effect",
            "structural",
            "acc",
            (ParamSpec("ge_R2", "rotor_radius", "m", 0.0, 1.0, transform="sqrt"),),
            "acc_z",
            "altitude",
            "upward vertical acceleration residual near the ground only (z of a few rotor radii)",
        ),
        Cause(
            "attitude_bias",
            "structural",
            "attitude",
            _att("bias", "bias", "rad", -0.3, 0.3),
            "attitude",
            "constant",
            "constant roll/pitch residual (IMU misalignment or CG offset)",
        ),
        Cause(
            "rate_limit",
            "structural",
            "attitude",
            (ParamSpec("inv_rate", "max_rate", "rad/s", 0.0, 20.0, transform="inverse"),),
            "attitude",
            "model attitude rate",
            "roll/pitch residual after large command steps only (the response ramps instead of "
            "following the exponential), none after small ones",
        ),
        Cause(
            "thrust_curve",
            "structural",
            "acc",
            (ParamSpec("curvature", "curvature", "-", -3.0, 3.0),),
            "acc_z",
            "thrust command",
            "vertical acceleration residual that grows with the distance of the command from "
            "hover (nonlinear thrust curve)",
        ),
        Cause(
            "payload_change",
            "structural",
            "acc",
            (ParamSpec("dm", "delta_mass", "kg", -0.5, 3.0, relative=True),),
            "acc_z",
            "time",
            "vertical acceleration residual that steps at one time in a log and stays "
            "(a payload picked up or dropped)",
        ),
        Cause(
            "wind",
            "structural",
            "acc",
            (ParamSpec("wind_rms", "rms_acc", "m/s^2", 0.0, 50.0),),
            "acc_xy",
            "position",
            "horizontal acceleration residual that depends on where the vehicle is, not on how "
            "it flies: a wind field (hand it over to the GP disturbance map)",
        ),
        Cause(
            "attitude_response",
            "structural",
            "attitude",
            _att("omega_n", "c2", "rad/s", 0.0, 0.05, "rsqrt"),
            "attitude",
            "model attitude rate",
            "roll/pitch residual that oscillates after command steps or starts late and "
            "catches up (an S-shaped step response): the attitude loop is not first order",
            also_free=("tau_roll", "tau_pitch"),
        ),
    )
}
"""The catalog, by name, in reporting order (parameter mismatches first)."""


@dataclass(frozen=True, slots=True)
class Gates:
    """Thresholds of the selection (see :mod:`.selection` for how each is used).

    ``alpha``: family-wise error rate of the likelihood-ratio test, Bonferroni-corrected by the
    number of candidates screened at each step; ``ci_level``: level of the reported intervals;
    ``boot_z``: the validation-fit gain must exceed ``boot_z`` bootstrap standard deviations
    (one-sided 5 %: the false alarms are held by the Bonferroni likelihood ratio before it);
    ``boot_samples``, ``boot_block_s``: the block bootstrap; ``signature_alpha``: a signature
    counts as gone when its bin test has p above this, or when its statistic fell to
    ``signature_drop`` of its value before; ``ambiguity_bic``: two causes are told apart when
    their information criteria differ by more than this (20:1 odds); ``max_effects``: forward
    selection stops after this many; ``neff_max_lag``: lags [samples] of the effective sample
    size; ``min_gain``: the least validation-fit gain [%-points] that counts.
    """

    alpha: float = 0.01
    ci_level: float = 0.95
    boot_z: float = 1.645
    boot_samples: int = 200
    boot_block_s: float = 1.0
    signature_alpha: float = 0.001
    signature_drop: float = 0.25
    ambiguity_bic: float = 6.0
    max_effects: int = 5
    neff_max_lag: int = 25
    min_gain: float = 0.05
    practical_gain: float = 1.0
    practical_floor: float = 0.5


GATES = Gates()
"""The gates diagnose uses unless told otherwise."""
