"""The noise floor of each channel: how well any model could fit, estimated from the data.

A measured signal is a smooth response plus sensor noise. Second differences of a smooth
signal sampled at 50 Hz are small except at its rare kinks, those of white noise of standard
deviation ``s`` have standard deviation ``s sqrt(6)``; a median absolute deviation ignores the
kinks. So, per log and column on its airborne samples::

    s = 1.4826 MAD(y[i+1] - 2 y[i] + y[i-1]) / sqrt(6)

For the attitude channels that is the floor of the replay residual. The acceleration channels
are window means of velocity differences: their floor is ``sqrt(2) s_v / (w h)`` (``s_v`` the
velocity noise, ``w h`` the window) or, from an acceleration column, ``s_a / sqrt(w)``. The
floor is an estimate (a filtered velocity, as an estimator logs it, has less high-frequency
noise and a lower floor): it is shown in the report, and a fit within :data:`FLOOR_RATIO`
of it counts as "at the noise floor".
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sysid.discrepancy.data import FloatArray, Track
from sysid.discrepancy.model import Params, simulate_attitude

FLOOR_RATIO = math.sqrt(2.0)
"""Residual RMS up to this multiple of the floor is at the floor: a model error (the RMS in
excess of the floor) at most as large as the noise, the size the bank calibrates its hidden
effects to; the floor estimate itself is uncertain by some 20 % (a log resampled by linear
interpolation has less high-frequency noise than its sensor)."""

_ACC_COLUMN = {"acc_x": ("vx", "ax"), "acc_y": ("vy", "ay"), "acc_z": ("vz", "az")}


def _mad_sigma(pieces: Sequence[FloatArray]) -> float:
    d2 = [p[2:] - 2.0 * p[1:-1] + p[:-2] for p in pieces if len(p) > 4]
    if not d2:
        return math.nan
    x = np.concatenate(d2)
    return float(1.4826 * np.median(np.abs(x - np.median(x))) / math.sqrt(6.0))


def _airborne(tr: Track, col: str) -> list[FloatArray]:
    return [tr.cols[col][a:b] for a, b in tr.segments]


def noise_floor(tracks: Sequence[Track], channel: str) -> float:
    """The noise floor [channel unit] of ``channel`` on ``tracks`` (module docstring); NaN when
    the channel has no data."""
    if not tracks:
        return math.nan
    if channel in ("roll", "pitch"):
        return _mad_sigma([p for tr in tracks for p in _airborne(tr, channel)])
    vel, acc = _ACC_COLUMN[channel]
    tr0 = tracks[0]
    width = tr0.window * tr0.h
    if tr0.acc_source == "velocity":
        s = _mad_sigma([p for tr in tracks for p in _airborne(tr, vel)])
        return math.sqrt(2.0) * s / width
    if tr0.acc_source == "acceleration" and acc in tr0.cols:
        s = _mad_sigma([p for tr in tracks for p in _airborne(tr, acc)])
        return s / math.sqrt(tr0.window)
    return math.nan


def timing_floor(
    tracks: Sequence[Track], channel: str, P: Params, floor: float, resolution: float
) -> float:
    """The attitude floor with the uncertainty [s] of each command's instant included (module
    docstring); other channels and known instants keep ``floor``."""
    if resolution <= 0.0 or channel not in ("roll", "pitch") or not math.isfinite(floor):
        return floor
    rates = []
    for tr in tracks:
        sim = simulate_attitude(tr, P)[channel]
        rate = np.gradient(np.nan_to_num(sim), tr.h)
        rates.append(rate[tr.att_mask])
    r = np.concatenate(rates) if rates else np.zeros(0)
    if not len(r):
        return floor
    return math.sqrt(floor * floor + resolution * resolution / 12.0 * float(np.mean(r * r)))
