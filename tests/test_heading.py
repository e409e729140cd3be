"""The heading setpoint sent in SET_ATTITUDE_TARGET: the integral of the commanded yaw rate."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.control.base import wrap_angle
from companion.flight.heading import HeadingSetpoint


def test_the_first_setpoint_is_the_measured_yaw() -> None:
    assert HeadingSetpoint().advance(0.4, 0.2, 10.0) == pytest.approx(0.4)


def test_the_setpoint_integrates_the_previous_command_and_ignores_drift() -> None:
    h = HeadingSetpoint()
    h.advance(0.0, 0.2, 0.0)
    # 0.5 s at 0.2 rad/s; the vehicle drifted to -0.1 rad meanwhile: the setpoint holds 0.1
    assert h.advance(-0.1, 0.0, 0.5) == pytest.approx(0.1)
    assert h.advance(-0.05, 0.0, 1.0) == pytest.approx(0.1)


def test_the_lead_over_the_measured_yaw_is_bounded() -> None:
    h = HeadingSetpoint(max_lead=0.3)
    h.advance(0.0, 1.0, 0.0)
    assert h.advance(0.0, 1.0, 1.0) == pytest.approx(0.3)  # not 1.0: the vehicle did not turn
    assert h.advance(0.0, -1.0, 2.0) == pytest.approx(0.3)  # the previous command is applied


def test_the_setpoint_wraps_at_pi() -> None:
    h = HeadingSetpoint()
    h.advance(math.pi - 0.05, 0.2, 0.0)
    assert h.advance(math.pi - 0.05, 0.0, 0.5) == pytest.approx(-math.pi + 0.05)


def test_anchor_restarts_and_time_going_back_re_anchors() -> None:
    h = HeadingSetpoint()
    h.advance(0.0, 0.5, 0.0)
    assert h.anchor(1.2, 1.0) == pytest.approx(1.2)
    assert h.advance(1.0, 0.0, 2.0) == pytest.approx(1.2)  # the anchor's rate is 0
    assert h.advance(0.7, 0.0, 1.5) == pytest.approx(0.7)  # a clock that went back: re-anchor


def test_bad_lead_is_refused_with_its_range() -> None:
    with pytest.raises(ValueError, match=r"max_lead = 0.*allowed \(0, pi\]"):
        HeadingSetpoint(max_lead=0.0)


angles = st.floats(-10.0, 10.0, allow_nan=False)


@given(st.lists(st.tuples(angles, st.floats(-3.0, 3.0), st.floats(0.0, 0.2)), min_size=1))
def test_the_setpoint_stays_within_its_lead_of_the_measured_yaw(
    steps: list[tuple[float, float, float]],
) -> None:
    h, t = HeadingSetpoint(max_lead=0.5), 0.0
    for yaw, rate, dt in steps:
        t += dt
        out = h.advance(yaw, rate, t)
        assert -math.pi <= out < math.pi
        assert abs(wrap_angle(out - yaw)) <= 0.5 + 1e-9
