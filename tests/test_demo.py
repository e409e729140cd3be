"""The main job end to end: ``companion demo`` against the bundled emulator (slow)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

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
