"""The offset-free correction's filter (companion.mpcc.disturbance): known answers, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mpcc.disturbance import DisturbanceEstimator, low_pass_step


def test_low_pass_step_is_backward_euler_of_a_first_order_lag() -> None:
    d = np.zeros(2)
    for _ in range(10):
        d = low_pass_step(d, [1.0, -2.0], h=0.05, tau=0.45, limit=10.0)
    # alpha = 0.05 / 0.5 = 0.1: after n steps 1 - 0.9^n of the step
    np.testing.assert_allclose(d, np.array([1.0, -2.0]) * (1.0 - 0.9**10), rtol=1e-12)


def test_low_pass_step_without_lag_takes_the_raw_value_and_clips_its_norm() -> None:
    np.testing.assert_allclose(low_pass_step([0.0, 0.0], [0.3, 0.4], 0.05, 0.0, 1.0), [0.3, 0.4])
    np.testing.assert_allclose(low_pass_step([0.0, 0.0], [3.0, 4.0], 0.05, 0.0, 1.0), [0.6, 0.8])


@pytest.mark.parametrize(
    ("h", "tau", "limit", "name"),
    [(0.0, 0.5, 1.0, "h"), (0.05, -1.0, 1.0, "tau"), (0.05, 0.5, -1.0, "limit")],
)
def test_low_pass_step_names_a_bad_argument(h: float, tau: float, limit: float, name: str) -> None:
    with pytest.raises(ValueError, match=f"^{name} ="):
        low_pass_step([0.0, 0.0], [1.0, 1.0], h, tau, limit)


@settings(max_examples=50, deadline=None)
@given(
    ax=st.floats(-4.0, 4.0),
    ay=st.floats(-3.0, 3.0),
    tau=st.floats(0.05, 2.0),
    h=st.floats(0.01, 0.2),
)
def test_estimator_converges_to_the_acceleration_the_prediction_misses(
    ax: float, ay: float, tau: float, h: float
) -> None:
    """A vehicle whose velocity gains ``a h`` per step more than a model predicts, with the
    estimate fed back into the prediction: the estimate goes to ``a``."""
    a = np.array([ax, ay])
    est = DisturbanceEstimator(tau_s=tau, limit=5.0)
    v = np.zeros(2)
    steps = math.ceil(12.0 * (tau + h) / h)  # 12 time constants: e^-12 of the step left
    for _ in range(steps):
        v_pred = v + est.estimate * h
        v = v + a * h
        est.update(h, v, v_pred)
    np.testing.assert_allclose(est.estimate, a, atol=1e-4)
    assert est.updates == steps


def test_estimator_skips_a_gap_and_a_non_finite_measurement_and_resets() -> None:
    est = DisturbanceEstimator(tau_s=0.5, limit=5.0, max_gap_s=0.5)
    est.update(0.05, [1.0, 0.0], [0.0, 0.0])
    before = est.estimate.copy()
    assert before[0] > 0
    est.update(0.6, [9.0, 9.0], [0.0, 0.0])  # a pause: longer than max_gap_s
    est.update(0.05, [math.nan, 0.0], [0.0, 0.0])
    np.testing.assert_array_equal(est.estimate, before)
    assert est.updates == 1
    est.reset()
    np.testing.assert_array_equal(est.estimate, [0.0, 0.0])


def test_estimator_rejects_a_non_positive_time_constant() -> None:
    with pytest.raises(ValueError, match="tau_s"):
        DisturbanceEstimator(tau_s=0.0, limit=5.0)
