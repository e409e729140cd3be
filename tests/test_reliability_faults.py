"""Link-fault injection (sim_autopilot.mavlink.faults): rates, order, determinism, ranges."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.mavlink.faults import (
    RX,
    TX,
    FaultConfigError,
    FaultInjector,
    LinkFaults,
    instance,
    is_setpoint,
    message_id,
)

ADDR = ("127.0.0.1", 5000)
ENC = mavlink.MAVLink(None, 1, 1)


def frame(msg: mavlink.MAVLink_message) -> bytes:
    data: bytes = msg.pack(ENC)
    return data


HEARTBEAT = frame(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
SETPOINT = frame(
    mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 3, [1.0, 0, 0, 0], 0, 0, 0, 0.5)
)
TIMESYNC = frame(mavlink.MAVLink_timesync_message(0, 50_000_000))


def injector(seed: int = 0, **kw: float) -> FaultInjector:
    return FaultInjector(LinkFaults(**kw), np.random.default_rng(seed))


def numbered(i: int) -> bytes:
    """Distinct datagrams of one message id (a TIMESYNC with ts1 = i)."""
    return frame(mavlink.MAVLink_timesync_message(0, i))


def test_message_id_peeks_v1_and_v2_headers() -> None:
    assert message_id(HEARTBEAT) == 0
    assert message_id(SETPOINT) == 82 and is_setpoint(SETPOINT)
    assert message_id(TIMESYNC) == 111
    v1 = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3).pack(ENC, force_mavlink1=True)
    assert v1[0] == 0xFE and message_id(v1) == 0
    assert message_id(b"") == -1 and message_id(b"\x00garbage") == -1 and message_id(b"\xfd") == -1


def test_no_faults_passes_everything_in_order() -> None:
    f = injector()
    out = [f.process(RX, numbered(i), ADDR, 0.0) for i in range(100)]
    assert [d for batch in out for d, _ in batch] == [numbered(i) for i in range(100)]
    assert f.stats.passed["rx"] == 100


@pytest.mark.parametrize("loss", [0.1, 0.3])
def test_loss_rate_matches_the_probability(loss: float) -> None:
    f = injector(loss=loss)
    n = 20_000
    delivered = sum(len(f.process(TX, numbered(i), ADDR, 0.0)) for i in range(n))
    assert delivered / n == pytest.approx(1.0 - loss, abs=0.015)
    assert f.stats.dropped["tx"] == n - delivered


def test_duplicates_come_right_after_the_original() -> None:
    f = injector(duplicate=0.5)
    out = [d for i in range(2000) for d, _ in f.process(RX, numbered(i), ADDR, 0.0)]
    dups = sum(1 for a, b in itertools.pairwise(out) if a == b)
    assert dups == f.stats.duplicated["rx"]
    assert 900 < dups < 1100
    assert list(dict.fromkeys(out)) == [numbered(i) for i in range(2000)]  # order kept


def test_a_reordered_datagram_comes_after_its_successor() -> None:
    f = injector(reorder=0.3)
    out = [d for i in range(1000) for d, _ in f.process(RX, numbered(i), ADDR, 0.0)]
    last_held = f.pending(RX)  # the last one may still be held: it has no successor
    out += [d for d, _ in f.due(RX, 10.0)]
    assert sorted(out) == sorted(numbered(i) for i in range(1000))  # nothing lost
    swaps = sum(1 for i in range(999) if out[i] == numbered(i + 1) and out[i + 1] == numbered(i))
    assert swaps + last_held == f.stats.reordered["rx"] > 200


def test_a_held_datagram_is_released_after_hold_time() -> None:
    f = injector(reorder=0.9, hold_s=0.1)
    held_at = next(i for i in range(100) if not f.process(RX, numbered(i), ADDR, 0.0))
    assert f.pending(RX) == 1
    assert f.due(RX, 0.05) == []
    assert [d for d, _ in f.due(RX, 0.1)] == [numbered(held_at)]
    assert f.pending(RX) == 0


def test_delay_is_a_constant_latency_in_emulator_time() -> None:
    f = injector(delay_s=0.03)
    for i in range(5):
        assert f.process(TX, numbered(i), ADDR, i * 0.01) == []
    assert f.due(TX, 0.029) == []
    assert [d for d, _ in f.due(TX, 0.045)] == [numbered(0), numbered(1)]
    assert [d for d, _ in f.due(TX, 1.0)] == [numbered(i) for i in (2, 3, 4)]


def test_not_deferrable_is_never_held_or_delayed_but_may_be_lost() -> None:
    f = injector(loss=0.2, reorder=0.9, delay_s=0.5)
    out = [f.process(RX, numbered(i), ADDR, 0.0, deferrable=False) for i in range(500)]
    assert f.pending(RX) == 0
    delivered = [d for batch in out for d, _ in batch]
    assert 350 < len(delivered) < 450  # lost, but what passes passes at once
    assert delivered == sorted(delivered, key=lambda d: [numbered(i) for i in range(500)].index(d))


def test_not_deferrable_releases_a_held_one_behind_it() -> None:
    f = injector(reorder=0.9)
    held = next(i for i in range(100) if not f.process(RX, numbered(i), ADDR, 0.0))
    out = f.process(RX, TIMESYNC, ADDR, 0.0, deferrable=False)
    assert [d for d, _ in out] == [TIMESYNC, numbered(held)]


def test_same_seed_same_faults_other_seed_other_faults() -> None:
    def pattern(seed: int) -> list[int]:
        f = injector(seed, loss=0.3, duplicate=0.1)
        return [len(f.process(TX, numbered(i), ADDR, 0.0)) for i in range(500)]

    assert pattern(3) == pattern(3)
    assert pattern(3) != pattern(4)


def test_resends_and_other_messages_do_not_shift_the_pattern() -> None:
    """Counter-based draws: extra datagrams of another message id, or re-sends (wall-clock
    driven), leave the fate of every setpoint unchanged."""

    def setpoint_fates(extra: int) -> list[int]:
        f = injector(7, loss=0.3)
        fates = []
        for i in range(300):
            for _ in range(extra if i % 10 == 0 else 0):
                f.process(RX, HEARTBEAT, ADDR, 0.0)
                f.process(RX, SETPOINT, ADDR, 0.0, resend=True)
            fates.append(len(f.process(RX, SETPOINT, ADDR, 0.0)))
        return fates

    assert setpoint_fates(0) == setpoint_fates(3)


def answer(step_ns: int) -> bytes:
    """A client's lockstep answer to the step requested with ts1 = ``step_ns``."""
    return frame(mavlink.MAVLink_timesync_message(123_456_789 + step_ns, step_ns))


def command(confirmation: int) -> bytes:
    return frame(mavlink.MAVLink_command_long_message(1, 1, 400, confirmation, 1, 0, 0, 0, 0, 0, 0))


def test_instance_is_the_step_of_a_timesync_and_the_retry_of_a_command() -> None:
    assert instance(answer(50_000_000), 111) == 50_000_000
    assert instance(numbered(7), 111) == 7
    assert [instance(command(c), 76) for c in (0, 1, 2)] == [0, 1, 2]
    assert instance(HEARTBEAT, 0) == 0 and instance(b"", 111) == 0


def test_a_second_answer_to_a_step_does_not_shift_later_steps() -> None:
    """A slow client answers a re-sent request it crossed: an extra answer to that step. The
    fate of every later step's first answer stays what it was."""

    def first_answer_fates(extra_every: int) -> list[int]:
        f = injector(3, loss=0.3)
        fates = []
        for step in range(1, 400):
            fates.append(len(f.process(RX, answer(step * 10_000_000), ADDR, 0.0)))
            if extra_every and step % extra_every == 0:
                f.process(RX, answer(step * 10_000_000), ADDR, 0.0)
        return fates

    assert first_answer_fates(0) == first_answer_fates(3)
    assert 0 in first_answer_fates(0)  # some answers were lost


def test_a_command_retry_does_not_shift_the_next_command() -> None:
    def first_transmissions(retries: int) -> list[int]:
        f = injector(5, loss=0.4)
        fates = []
        for _ in range(200):
            fates.append(len(f.process(RX, command(0), ADDR, 0.0)))
            for c in range(1, retries + 1):
                f.process(RX, command(c), ADDR, 0.0)
        return fates

    assert first_transmissions(0) == first_transmissions(2)


def test_step_counters_are_bounded() -> None:
    f = injector(1, loss=0.1)
    for step in range(10_000):
        f.process(RX, answer(step), ADDR, 0.0)
    assert len(f._counts) <= 4096 + 1


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"loss": -0.1}, "loss"),
        ({"loss": 0.95}, r"loss = 0\.95.*\[0, 0\.9\]"),
        ({"duplicate": float("nan")}, "duplicate"),
        ({"reorder": 2.0}, "reorder"),
        ({"delay_s": -0.01}, "delay"),
        ({"delay_s": float("inf")}, "delay"),
        ({"hold_s": 0.0}, "hold"),
    ],
)
def test_out_of_range_parameters_are_errors(kw: dict[str, float], message: str) -> None:
    with pytest.raises(FaultConfigError, match=message):
        LinkFaults(**kw)


def test_active_only_with_a_fault() -> None:
    assert not LinkFaults().active
    assert LinkFaults(delay_s=0.01).active and LinkFaults(loss=0.01).active
