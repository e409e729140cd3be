"""Discrepancy analysis: what the simulation gets wrong against measured flights, why, and the
gain of fixing it.

- :func:`diagnose` replays measured logs through the simulation (:mod:`.model`, the emulator's
  physics), compares per channel, selects causes from the :mod:`.catalog` with significance
  gates (:mod:`.selection`), checks what is left (:mod:`.checks`) and returns a
  :class:`Diagnosis` with one of the verdicts none, discrepancy, ambiguous, unexplained,
  untested;
- :func:`write_report` (report.json, report.md, plots) and :func:`write_extended` (extended
  emulator file, updated vehicle file) write it;
- :mod:`.cli`: ``sysid diagnose``; :mod:`.synth`: synthetic flights with hidden effects;
  :mod:`.bank`: the confusion matrix over seeds and sources (:mod:`.logtiming`: a real
  logger's timing); :mod:`.timing`: the commands' timeline; :mod:`.real`: the real Crazyflie
  logs.
"""

from sysid.discrepancy.catalog import CATALOG, CAUSE_NAMES, PARAMETER_CAUSES, STRUCTURAL_CAUSES
from sysid.discrepancy.data import LogInput, PrepOptions
from sysid.discrepancy.diagnose import DiagnoseOptions, Diagnosis, Finding, diagnose
from sysid.discrepancy.extend import write_extended
from sysid.discrepancy.reporting import summary_line, write_report

__all__ = [
    "CATALOG",
    "CAUSE_NAMES",
    "PARAMETER_CAUSES",
    "STRUCTURAL_CAUSES",
    "DiagnoseOptions",
    "Diagnosis",
    "Finding",
    "LogInput",
    "PrepOptions",
    "diagnose",
    "summary_line",
    "write_extended",
    "write_report",
]
