"""Does the simulation explain the data? Residual checks per channel, and what is left.

A channel passes when, on the validation logs,

- its residual is **white**: every autocorrelation at lags 1..:data:`MAX_LAG` lies within its
  band (the acceleration channels difference the velocity, so lag 1 of white velocity noise is
  -0.5: it may lie anywhere in ``[-0.5 - band, band]``, and lags from 2 are tested);
- it is **uncorrelated with its input** (the command driving it) at lags 1..MAX_LAG, the
  residual after the input. The flights are closed loop: the controller's command at a sample
  responds to the measurement noise of that sample and the ones before, which the residual also
  carries (an acceleration window starts at the sample the command was computed from). So
  lags <= 0 correlate through the feedback whatever the model (Ljung, *System Identification*,
  sec. 16.6; MATLAB resid: with feedback, ignore the negative lags), and only the lags at which
  the input leads are a test of the model. They are enough: a model error is a response to
  the input, so it shows at the lags after it (the attitude after its delay; the acceleration
  after the attitude);
- its RMS is **at the noise floor**: at most :data:`~.floor.FLOOR_RATIO` times the floor
  estimated from the data (:mod:`.floor`).

The band is the larger of the statistical one (the 99 % band of a white residual,
Bonferroni-corrected over the lags) and a practical one: with thousands of samples every
correlation is statistically significant, but a correlation ``r`` of a residual of RMS ``e``
explains a part of RMS ``|r| e`` only; it counts when that part reaches the practical gate's
``practical_floor`` noise floors (:class:`~.catalog.Gates`), the same size below which no
finding is reported. The floor check lets the model error (the RMS in excess of the floor) be
as large as the noise at most (:data:`~.floor.FLOOR_RATIO`).

When a channel fails, :func:`signature` says what is left (bias, lag, oscillation at a
frequency, amplitude dependence, regime dependence) and :func:`extension_hint` what kind of
model extension would address it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import signal, stats

from sysid.discrepancy.data import FloatArray
from sysid.discrepancy.floor import FLOOR_RATIO
from sysid.discrepancy.stats import autocorr, crosscorr

MAX_LAG = 25
"""Lags [samples] of the correlation checks."""
FIRST_INPUT_LAG = 1
"""The first lag [samples] of the input correlation test (module docstring: feedback)."""
UNITS = {"roll": "rad", "pitch": "rad", "acc_x": "m/s^2", "acc_y": "m/s^2", "acc_z": "m/s^2"}


@dataclass(frozen=True, slots=True)
class ChannelCheck:
    """The checks of one channel (report.json ``checks[channel]``).

    ``rms`` of the residual and ``floor`` [channel unit]; ``fit`` and ``fit_floor`` [%]: the fit
    and the fit a model at the noise floor would reach; ``auto_max``, ``cross_max``: the largest
    correlation magnitude tested, against ``band``; ``signature``: what is left when it fails.
    """

    channel: str
    n: int
    rms: float
    floor: float
    fit: float
    fit_floor: float
    auto_max: float
    cross_max: float
    band: float
    white: bool
    uncorrelated: bool
    at_floor: bool
    signature: tuple[str, ...] = field(default_factory=tuple)

    @property
    def passed(self) -> bool:
        return self.white and self.uncorrelated and self.at_floor


def band(n: int, lags: int, practical: float) -> float:
    """The band of the correlation checks for ``n`` samples and ``lags`` lags tested, at least
    ``practical`` (module docstring)."""
    z = float(stats.norm.isf(0.005 / max(lags, 1)))
    return max(z / math.sqrt(max(n, 1)), practical)


def check_channel(
    channel: str,
    y: FloatArray,
    e: FloatArray,
    u: FloatArray,
    floor: float,
    h: float,
    regimes: Mapping[str, FloatArray],
    practical_floor: float,
) -> ChannelCheck:
    """Check one channel: measurement ``y``, residual ``e``, input ``u`` (aligned samples of
    step ``h`` [s]), noise ``floor``, regime variables at the same samples, the practical
    gate's size in noise floors."""
    n = len(e)
    acc = channel.startswith("acc")
    r = autocorr(e, MAX_LAG)
    lags, xc = crosscorr(u, e, MAX_LAG)
    rms = float(np.sqrt(np.mean(e * e))) if n else math.nan
    practical = practical_floor * floor / rms if math.isfinite(floor) and rms > 0 else 0.0
    b = band(n, MAX_LAG, practical)
    first = 2 if acc else 1
    auto_max = float(np.max(np.abs(r[first:]))) if n > MAX_LAG + 2 else 0.0
    white = auto_max <= b and (not acc or -0.5 - b <= r[1] <= b)
    tested = lags >= FIRST_INPUT_LAG
    cross_max = float(np.max(np.abs(xc[tested]))) if n > MAX_LAG + 2 else 0.0
    uncorrelated = cross_max <= b
    sd_y = float(np.std(y)) if n else math.nan
    fit = 100.0 * (1.0 - rms / sd_y) if sd_y > 0 else math.nan
    fit_floor = 100.0 * (1.0 - floor / sd_y) if sd_y > 0 else math.nan
    # an unknown floor (no data to estimate it from) leaves the correlation checks to decide
    at_floor = bool(not math.isfinite(floor) or rms <= FLOOR_RATIO * floor)
    chk = ChannelCheck(
        channel, n, rms, floor, fit, fit_floor, auto_max, cross_max, b, bool(white),
        bool(uncorrelated), at_floor,
    )  # fmt: skip
    if chk.passed:
        return chk
    sig = signature(channel, e, u, lags[tested], xc[tested], b, h, regimes)
    return dataclasses.replace(chk, signature=sig)


def signature(
    channel: str,
    e: FloatArray,
    u: FloatArray,
    lags: FloatArray,
    xc: FloatArray,
    b: float,
    h: float,
    regimes: Mapping[str, FloatArray],
) -> tuple[str, ...]:
    """What a failing residual shows (module docstring); each item a short phrase."""
    out: list[str] = []
    n = len(e)
    if n < 10:
        return ()
    unit = UNITS.get(channel, "")
    rms = float(np.sqrt(np.mean(e * e)))
    mean = float(np.mean(e))
    r1 = autocorr(e, 1)[1]
    n_eff = n * (1 - r1) / (1 + r1) if -1 < r1 < 1 else n
    if abs(mean) > 3.0 * float(np.std(e)) / math.sqrt(max(n_eff, 1.0)) and abs(mean) > 0.25 * rms:
        out.append(f"bias {mean:+.3g} {unit}")
    k = int(np.argmax(np.abs(xc)))
    if abs(xc[k]) > b:
        lag_s = float(lags[k]) * h
        if lags[k] <= FIRST_INPUT_LAG:
            out.append(f"proportional to its input ({xc[k]:+.2f}): a gain or scale error")
        else:
            out.append(
                f"lag: correlated with its input ({xc[k]:+.2f}) at {1000 * lag_s:+.0f} ms"
                + (" (the response comes later than simulated)" if lag_s > 0 else "")
            )
    if n >= 128:
        f, p = signal.welch(e - mean, fs=1.0 / h, nperseg=min(256, n))
        f, p = f[1:], p[1:]
        i = int(np.argmax(p))
        if p[i] > 8.0 * float(np.median(p)):
            out.append(f"oscillation at {f[i]:.2g} Hz")
    amp = np.abs(u - float(np.mean(u)))
    if float(np.ptp(amp)) > 0:
        lo, hi = np.quantile(amp, [0.25, 0.75])
        r_lo = float(np.sqrt(np.mean(e[amp <= lo] ** 2))) if (amp <= lo).any() else 0.0
        r_hi = float(np.sqrt(np.mean(e[amp >= hi] ** 2))) if (amp >= hi).any() else 0.0
        if r_lo > 0 and r_hi > 1.5 * r_lo:
            out.append(f"amplitude dependence: {r_hi / r_lo:.1f}x larger at large inputs")
    worst = ("", 0.0)
    for name, x in regimes.items():
        if len(x) != n or float(np.ptp(x)) == 0.0:
            continue
        edges = np.unique(np.quantile(x, [0.0, 0.25, 0.5, 0.75, 1.0]))
        idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        means = [float(np.mean(e[idx == j])) for j in range(len(edges) - 1) if (idx == j).any()]
        spread = (max(means) - min(means)) / rms if len(means) > 1 else 0.0
        if spread > worst[1]:
            worst = (name, spread)
    if worst[1] > 0.5:
        out.append(f"regime dependence on {worst[0]} (bin means differ by {worst[1]:.1f} RMS)")
    return tuple(out)


def extension_hint(channel: str, sig: Sequence[str]) -> str:
    """The kind of model extension a channel's leftover signature points to."""
    text = " ".join(sig)
    if channel in ("roll", "pitch"):
        if "oscillation" in text or "lag" in text:
            return (
                "the attitude response is not first order plus delay: try a second-order loop "
                "(natural frequency and damping) or a different delay"
            )
        if "amplitude" in text:
            return "the attitude loop saturates: try a rate or tilt limit"
        if "proportional" in text:
            return "the attitude gain"
        if "bias" in text:
            return "an attitude offset (IMU or CG)"
        return "the attitude loop's structure (the residual is coloured)"
    if channel == "acc_z":
        if "voltage" in text:
            return "the thrust's voltage dependence"
        if "altitude" in text:
            return "ground effect or an altitude-dependent thrust"
        if "lag" in text:
            return "motor dynamics: a thrust lag, or a thrust-timing offset"
        if "proportional" in text:
            return "the thrust map's slope or the mass"
        if "amplitude" in text or "thrust" in text:
            return "a nonlinear thrust curve"
        if "bias" in text:
            return "the thrust map's offset or the mass"
        return "the thrust model's structure (motor dynamics, thrust curve)"
    if "position" in text:
        return "a wind field (hand it to the GP disturbance map)"
    if "speed" in text:
        return "drag (linear or quadratic)"
    if "bias" in text:
        return "a constant wind or an attitude offset"
    return "the horizontal dynamics (drag, wind, rotor effects)"


POWER = 0.8
"""Power at which a test must resolve an effect before its silence counts as "none"."""


def power_need(alpha: float, q: int = 1) -> float:
    """Noncentrality ``lambda`` at which the likelihood-ratio gate (level ``alpha``, ``q``
    parameters) detects an effect with probability :data:`POWER`: an effect of RMS ``d`` on a
    channel of noise ``s`` with ``n_eff`` samples has ``lambda = n_eff (d / s)^2``."""
    crit = float(stats.chi2.isf(alpha, q))
    lo, hi = 0.0, 10.0 * crit + 50.0
    for _ in range(60):  # bisection on the noncentral chi-square's survival function
        mid = 0.5 * (lo + hi)
        if float(stats.ncx2.sf(crit, q, mid)) < POWER:
            lo = mid
        else:
            hi = mid
    return hi


def resolvable(n_eff: float, rms: float, floor: float, alpha: float) -> tuple[bool, float]:
    """Can the data resolve a cause on this channel? The effect to resolve is the one the data
    show (the residual's RMS in excess of the noise floor), at least one noise floor (so that
    "none" means: an effect as large as the noise would have been found). Returns (ok, the
    smallest RMS effect resolvable with ``n_eff`` samples)."""
    lam = power_need(alpha)
    d_min = floor * math.sqrt(lam / max(n_eff, 1e-9))
    excess = math.sqrt(max(rms * rms - floor * floor, 0.0))
    return bool(max(excess, floor) >= d_min), d_min
