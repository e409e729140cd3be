"""The attitude model fitted on the command timeline: gain, time constant per axis, one delay.

:mod:`sysid.identify` fits first order plus delay on the log grid, with the commands taken at
their logged instants and the delay in whole samples. On logs whose commands come from a
controller clock held on the grid (:mod:`.timing`) the commands really began up to two
samples earlier, at a lead that depends on the clock's phase: the grid fit then puts that lead
into its time constant and delay (RotorPy's clean flights: tau 0.072 s, delay 0, where the
timeline gives a delay of about 15 ms, its motors' lag). :func:`fit_attitude_on_timeline`
refits ``k``, ``tau`` per excited axis and the common delay by least squares on the replay of
:mod:`.model` with the reconstructed instants, the rest of the vehicle file kept.

Each log's clock is known to its phase window only, and off by its own amount: fitted as they
are, the logs' responses, each a few ms early or late, average into a slower and later one
(RotorPy: tau 4 % and the delay 4.5 ms above what the analysis then finds on every set of
clean flights, its own included). So the fit alternates with the analysis' clock alignment
(:func:`.clocks.align_clocks`: each log's clock moved to its attitude response, less the logs'
mean shift) until the delay settles: the file is then the optimum of the replay the analysis
runs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from companion.config import VehicleParams
from sysid.discrepancy.clocks import align_clocks
from sysid.discrepancy.data import LogInput, PrepOptions, Track, prepare_all
from sysid.discrepancy.model import AXES, attitude_residuals, nominal_params

MAX_DELAY_S = 0.3
"""Upper bound [s] of the delay fitted."""
ALIGN_ROUNDS = 5
"""At most this many rounds of clock alignment and fit."""
SETTLED_S = 1e-4
"""The delay [s] has settled when a round moves it by less."""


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

    # the vehicle file's ranges (k 0.3-2, tau 0.005-1 s)
    lo = np.array([0.3, 0.005] * len(axes) + [0.0])
    hi = np.array([2.0, 1.0] * len(axes) + [MAX_DELAY_S])
    x = np.clip([P0[k] for k in keys], lo, hi)
    for _ in range(ALIGN_ROUNDS):
        P = {**P0, **dict(zip(keys, x.tolist(), strict=True))}
        aligned = align_clocks([tracks], P, axes, reference=1, null_first=False)[0][0]

        def residuals(x: np.ndarray, aligned: list[Track] = aligned) -> np.ndarray:
            P = {**P0, **dict(zip(keys, x.tolist(), strict=True))}
            return np.concatenate([attitude_residuals(tr, P, axes) for tr in aligned])

        res = least_squares(residuals, x, bounds=(lo, hi), x_scale=[1.0, 0.01] * len(axes) + [0.01])
        settled = abs(res.x[-1] - x[-1]) < SETTLED_S
        x = res.x
        if settled:
            break
    return dataclasses.replace(
        vehicle, attitude=dataclasses.replace(att, **dict(zip(keys, x.tolist(), strict=True)))
    )
