"""The touchdown count of SIH's truth stream (``tests/px4_sih.py``), on heights with a known
answer: it needs no PX4."""

from __future__ import annotations

import pytest

from tests.px4_sih import TruthStream


def _stream(heights: list[float]) -> TruthStream:
    return TruthStream([(0.02 * k, h) for k, h in enumerate(heights)])


@pytest.mark.parametrize(
    ("heights", "touchdowns"),
    [
        ([0.0, 0.0, 0.0], 0),  # never took off
        ([0.0, 0.5, 2.5, 2.4, 0.5, 0.0], 1),  # one flight, one landing
        ([0.0, 1.0, 0.2, 1.0, 0.0], 1),  # down to 0.2 m: low, not on the ground
        ([0.0, 1.0, 0.01, 0.0, 0.8, 1.0, 0.02, 0.0], 2),  # touched down mid-flight, then landed
        ([0.0, 1.0, 0.04, 0.2, 0.04, 0.0], 1),  # a bounce below the airborne height
        ([0.0, 2.5, 2.5], 0),  # still in the air when the stream ends
    ],
)
def test_touchdowns_count_each_return_to_the_ground(heights: list[float], touchdowns: int) -> None:
    assert _stream(heights).touchdowns() == touchdowns
