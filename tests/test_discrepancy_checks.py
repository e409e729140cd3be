"""sysid.discrepancy.checks on closed-loop data with known answers: a controller that feeds the
measured noise back into its command correlates the input with the residual at lags <= 0
whatever the model; the input correlation test must pass an exact model and fail a wrong one."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sysid.discrepancy.catalog import GATES
from sysid.discrepancy.checks import check_channel
from sysid.discrepancy.selection import practically_significant

H = 0.1  # [s] acceleration window
NOISE = 0.01  # [m/s] velocity noise


def _closed_loop(
    seed: int, gain_error: float, feedback: float, amplitude: float = 0.03
) -> tuple[np.ndarray, ...]:
    """Acceleration windows of a hold loop: the command is an excitation of ``amplitude``
    [rad] minus ``feedback``
    times the velocity measured at the window's start (noise included); the acceleration
    is measured as the velocity difference over the window. The model predicts ``g u``, the
    vehicle does ``(1 + gain_error) g u``. Returns measurement, residual, input."""
    rng = np.random.default_rng(seed)
    n = 2000
    excitation = amplitude * (np.sin(np.arange(n) * 0.3) + 0.3 * rng.standard_normal(n))
    noise = NOISE * rng.standard_normal(n + 1)
    v = 0.0
    meas, pred, u = np.zeros(n), np.zeros(n), np.zeros(n)
    for j in range(n):
        u[j] = excitation[j] - feedback * (v + noise[j])
        acc = (1.0 + gain_error) * 9.81 * u[j]
        v_next = v + acc * H
        meas[j] = ((v_next + noise[j + 1]) - (v + noise[j])) / H
        pred[j] = 9.81 * u[j]
        v = v_next
    return meas, meas - pred, u


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), feedback=st.floats(0.05, 0.4))
def test_an_exact_model_in_closed_loop_passes_the_input_test(seed: int, feedback: float) -> None:
    y, e, u = _closed_loop(seed, 0.0, feedback)
    floor = float(np.std(e))
    chk = check_channel("acc_x", y, e, u, floor, H, {}, practical_floor=0.5)
    assert chk.uncorrelated, chk


def test_the_feedback_correlation_is_there_but_not_tested() -> None:
    # the same data: at lag 0 the residual and the input share the window-start noise
    _, e, u = _closed_loop(3, 0.0, 0.3, amplitude=0.002)
    a, b = u - u.mean(), e - e.mean()
    r0 = float(a @ b) / float(np.sqrt((a @ a) * (b @ b)))
    assert r0 > 0.3
    chk = check_channel("acc_x", e, e, u, float(np.std(e)), H, {}, practical_floor=0.5)
    assert chk.uncorrelated and chk.cross_max < 0.1, chk


def test_a_gain_error_in_closed_loop_fails_the_input_test() -> None:
    y, e, u = _closed_loop(5, 0.5, 0.1)
    chk = check_channel("acc_x", y, e, u, NOISE * np.sqrt(2.0) / H, H, {}, practical_floor=0.5)
    assert not chk.uncorrelated, chk
    assert any("input" in s for s in chk.signature), chk.signature


def _never() -> float:
    raise AssertionError("the effect size is not needed here")


def test_the_practical_gate_takes_a_gain_or_an_effect_and_a_timing_move() -> None:
    """Known answers of the practical gate: 1 %-point of gain, or the prediction moved by half
    a noise floor; a timing cause must in any case move by more than the timing resolution
    (3 ms here), and that move alone is not enough."""
    g = GATES
    assert not practically_significant(5.0, 0.002, 0.003, _never, g)  # inside the resolution
    assert not practically_significant(5.0, 0.003, 0.003, _never, g)
    assert practically_significant(1.0, 0.010, 0.003, _never, g)
    assert not practically_significant(0.99, 0.010, 0.003, lambda: 0.46, g)  # RotorPy seed 2
    assert practically_significant(0.3, 0.010, 0.003, lambda: 0.5, g)
    assert practically_significant(1.0, None, 0.003, _never, g)
    assert practically_significant(0.3, None, 0.003, lambda: 0.5, g)
    assert not practically_significant(0.99, None, 0.003, lambda: 0.49, g)
