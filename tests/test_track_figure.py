"""The track figure: drawn from arrays and from a recorded flight log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.modes.track_figure import FlownTrack, read_track, track_figure
from companion.mpcc.constraints import THESIS_OBSTACLE
from companion.mpcc.sim import state_of
from companion.path.paths import named_path
from companion.telemetry.mcap_recorder import McapRecorder


def _plan(x0: float) -> tuple[np.ndarray, np.ndarray]:
    pos = np.column_stack([x0 + 0.1 * np.arange(21), np.full(21, 0.8), np.ones(21)])
    cov = np.tile(np.diag([0.01, 0.004]), (21, 1, 1)) * np.arange(21)[:, None, None]
    return pos, cov


def test_figure_is_written_and_checks_its_arguments(tmp_path: Path) -> None:
    ref = named_path("lemniscate", 1.0).points(400)
    track = FlownTrack("lap", ref[:, :2] + 0.1, (_plan(-1.0), _plan(5.0)))
    out = track_figure(tmp_path / "t.png", ref, [track], [THESIS_OBSTACLE], r_quad=0.325)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="obstacle"):
        track_figure(tmp_path / "u.png", ref, [track], [], r_quad=0.325)


def test_read_track_takes_the_controller_lap_only(tmp_path: Path) -> None:
    log = tmp_path / "f.mcap"
    with McapRecorder(log) as rec:
        for k in range(30):
            t = 0.05 * k
            x = np.zeros(9)
            x[0] = float(k)
            rec.state(state_of(t, x))
            if 10 <= k < 20:
                pos, cov = _plan(float(k))
                rec.plan(t, pos, cov)
    track = read_track("lap", log)
    assert track.positions[:, 0].tolist() == [float(k) for k in range(10, 20)]
    assert len(track.plans) == 10 and track.plans[0][1] is not None
    assert track.plans[0][1].shape == (21, 2, 2)
