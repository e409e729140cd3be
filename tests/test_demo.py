"""The main job end to end: ``companion demo`` against the bundled emulator (slow)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from companion.modes import demo
from companion.modes.fly import FlyOptions
from tests.paths import ROOT

pytestmark = pytest.mark.slow


@pytest.mark.timeout(1500)  # the subprocess has 1200 s; a busy machine slows the demo
def test_demo_writes_the_whole_report(tmp_path: Path) -> None:
    out = tmp_path / "results"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "companion",
            "demo",
            "--out",
            str(out),
            "--no-progress",
            "--json",
            str(tmp_path / "demo.json"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = (out / "report.md").read_text()
    for heading in ("Table 1-3", "Wind map", "Chapter 3", "Discrepancy analysis"):
        assert heading in report, heading
    assert "hidden effect found" in report
    assert "a calibrated map would show (95 % interval)" in report
    assert (out / "vehicle_identified.toml").exists()
    assert len(list(out.rglob("*.mcap"))) >= 10
    assert list((out / "2-wind-map").glob("*.png"))
    summary = json.loads((tmp_path / "demo.json").read_text())
    assert set(summary["stages_s"]) == {
        "system identification",
        "wind map",
        "GP-MPCC flights",
        "discrepancy analysis",
    }
    again = subprocess.run(
        [sys.executable, "-m", "companion", "demo", "--out", str(out), "--no-progress"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert again.returncode == 2 and "never overwrites" in again.stderr


def test_a_bad_mpcc_settings_file_stops_the_demo_before_it_flies(tmp_path: Path) -> None:
    bad = tmp_path / "mpcc.toml"
    bad.write_text("delta = 0.9\n")
    out = tmp_path / "results"
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "demo", "--out", str(out), "--mpcc", str(bad)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert str(bad) in proc.stderr and "delta" in proc.stderr
    assert not out.exists()  # nothing flown, no results folder


def test_the_mpcc_settings_reach_every_mpcc_flight(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    flown: list[FlyOptions] = []
    monkeypatch.setattr(demo, "run_fly", lambda o: flown.append(o) or {})
    monkeypatch.setattr(demo, "lemniscate_track_figure", lambda path, logs: path)
    seen: list[str] = []
    monkeypatch.setattr(demo, "ch3_markdown", lambda rows, _, seed, on: seen.append(on) or "")
    settings = ROOT / "config" / "mpcc" / "px4.toml"
    opts = demo.DemoOptions(out=tmp_path, mpcc=settings, progress=False)
    target = demo.Target("emulator", "windnav sim_autopilot (bundled, lockstep)")
    vehicle = ROOT / "config" / "vehicle" / "hovergames_sim.toml"
    demo.stage_mpcc(tmp_path, opts, vehicle, tmp_path / "gp.npz", target)
    assert len(flown) == 3 and all(o.mpcc == settings for o in flown)
    assert f"MPCC settings `{settings}`" in seen[0]
