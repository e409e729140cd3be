"""The attitude model fitted on the command timeline: gain, time constant per axis, one delay.

:mod:`sysid.identify` fits first order plus delay on the log grid, with the commands taken at
their logged instants and the delay in whole samples. On logs whose commands come from a
controller clock held on the grid (:mod:`.timing`) the commands really began up to two
samples earlier, at a lead that depends on the clock's phase: the grid fit then puts that lead
into its time constant and delay (RotorPy's clean flights: tau 0.072 s, delay 0, where the
timeline gives a delay of about 15 ms, its motors' lag). :func:`fit_attitude_on_timeline`
refits ``k``, ``tau`` per excited axis and the common delay by least squares on the replay of
:mod:`.model` with the reconstructed instants, the rest of the vehicle file kept.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from companion.config import VehicleParams
from sysid.discrepancy.data import LogInput, PrepOptions, prepare_all
from sysid.discrepancy.model import AXES, attitude_residuals, nominal_params

MAX_DELAY_S = 0.3
"""Upper bound [s] of the delay fitted."""


def fit_attitude_on_timeline(vehicle: VehicleParams, logs: Sequence[LogInput]) -> VehicleParams:
    """``vehicle`` with ``k``, ``tau`` per excited axis and the delay refitted on ``logs`` (module
    docstring); the vehicle unchanged when the logs hold no airborne attitude samples."""
    att = vehicle.attitude
    prep = PrepOptions(attitude_tau=0.5 * (att.tau_roll + att.tau_pitch))
    tracks, _ = prepare_all(logs, prep, 0)
    tracks = [tr for tr in tracks if tr.att_mask.any()]
    if not tracks:
        return vehicle
    axes = [a for a in AXES if any(np.ptp(tr.cols[f"{a}_cmd"][tr.att_mask]) > 0 for tr in tracks)]
    if not axes:
        return vehicle
    P0 = nominal_params(vehicle)
    keys = [f"{p}_{a}" for a in axes for p in ("k", "tau")] + ["delay"]

    def residuals(x: np.ndarray) -> np.ndarray:
        P = {**P0, **dict(zip(keys, x.tolist(), strict=True))}
        return np.concatenate([attitude_residuals(tr, P, axes) for tr in tracks])

    # the vehicle file's ranges (k 0.3-2, tau 0.005-1 s)
    lo = np.array([0.3, 0.005] * len(axes) + [0.0])
    hi = np.array([2.0, 1.0] * len(axes) + [MAX_DELAY_S])
    x0 = np.clip([P0[k] for k in keys], lo, hi)
    res = least_squares(residuals, x0, bounds=(lo, hi), x_scale=[1.0, 0.01] * len(axes) + [0.01])
    return dataclasses.replace(
        vehicle, attitude=dataclasses.replace(att, **dict(zip(keys, res.x.tolist(), strict=True)))
    )
