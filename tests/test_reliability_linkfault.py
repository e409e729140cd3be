"""The companion flies the square and the lemniscate with the PID over a faulty link.

The bundled emulator (lockstep) drops 20 % of the datagrams in each direction, duplicates and
reorders 5 % and delays them by 30 ms (``--link-loss 0.2 --link-dup 0.05 --link-reorder 0.05
--link-delay-ms 30``): the lockstep handshake survives (re-sent requests and answers), the
flight lands, the contouring error stays bounded and close to the fault-free one, nothing
touches the ground; and the same seeds give the same flight. The full table over the loss
rate: ``python -m tests.linkfault_bench``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.telemetry.mcap_reader import read_recording
from tests.linkfault_bench import fly_with_faults, table

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("path", ["square", "lemniscate"])
def test_pid_flies_over_a_lossy_link(tmp_path: Path, path: str) -> None:
    clean = fly_with_faults(tmp_path, path, 0.0, 0.0, 0.0, 0.0)
    faulty = fly_with_faults(tmp_path, path, 0.2, 0.05, 0.05, 30.0, link_seed=1)
    print("\n" + table([clean, faulty]))
    assert clean.ok and faulty.ok, faulty.error
    assert faulty.dropped > 500, "the faults were not applied"
    assert faulty.contour_rmse_m < 0.3 and faulty.contour_max_m < 0.8
    assert faulty.contour_rmse_m < clean.contour_rmse_m + 0.05  # 5 cm worse at most
    assert faulty.min_offboard_z_m > 0.5, "too close to the ground"


def test_same_seeds_same_faulty_flight(tmp_path: Path) -> None:
    """Sample by sample from the first time both recordings hold. Before the lockstep run
    starts, the emulator repeats its streams on the wall clock (``RESEND_S``), so whether the
    companion also hears the t = 0 sample depends on the machine (a CI rehearsal on
    2026-12-24: one recording began at t = 0, the other at t = 0.02 s)."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for record in (a, b):
        flight = fly_with_faults(tmp_path, "square", 0.2, 0.05, 0.05, 30.0, 5, record=record)
        assert flight.ok, flight.error
    ra, rb = read_recording(a), read_recording(b)
    for topic in ("/state", "/setpoint"):
        da = {m.log_time_ns: m.data for m in ra.topic(topic)}
        db = {m.log_time_ns: m.data for m in rb.topic(topic)}
        start = max(min(da), min(db))
        assert start <= 20_000_000, f"{topic}: the recordings start {start} ns apart"
        da = {t: d for t, d in da.items() if t >= start}
        db = {t: d for t, d in db.items() if t >= start}
        assert len(da) > 500
        assert da == db, topic
