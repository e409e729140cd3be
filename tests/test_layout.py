"""The import contracts in pyproject.toml stay complete and exempt nothing.

``lint-imports`` (run by ``make test``) checks the contracts; these tests check the contracts
themselves: no contract ignores an import, and every top-level module of ``companion`` and
``sim_autopilot`` is classified for sysid (forbidden by its contract, or allowed below as
DESIGN.md says), so a new module cannot slip past the rule by being unlisted.
"""

from __future__ import annotations

import re
import tomllib
from typing import Any

import pytest

from tests.paths import ROOT

CONTRACTS: list[dict[str, Any]] = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"][
    "importlinter"
]["contracts"]
# What sysid may import (DESIGN.md: companion core link/model/control and what they stand on;
# sim_autopilot.physics with its config and wind, the simulation whose errors it reports).
SYSID_MAY_IMPORT = {
    "companion.config",
    "companion.control",
    "companion.errors",
    "companion.flight",
    "companion.link",
    "companion.model",
    "companion.state",
    "companion.telemetry",
    "sim_autopilot.config",
    "sim_autopilot.errors",
    "sim_autopilot.physics",
    "sim_autopilot.wind",
}


def _top_level(package: str) -> set[str]:
    folder = ROOT / package
    names = {p.stem for p in folder.glob("*.py")} | {
        p.parent.name for p in folder.glob("*/__init__.py")
    }
    return {f"{package}.{n}" for n in names if n not in ("__init__", "__main__")}


@pytest.mark.parametrize("contract", CONTRACTS, ids=lambda c: c["name"])
def test_no_contract_ignores_an_import(contract: dict[str, Any]) -> None:
    assert "ignore_imports" not in contract


def test_every_module_is_classified_for_sysid() -> None:
    (sysid,) = [c for c in CONTRACTS if c["source_modules"] == ["sysid"]]
    forbidden = set(sysid["forbidden_modules"])
    modules = _top_level("companion") | _top_level("sim_autopilot")
    assert not forbidden & SYSID_MAY_IMPORT
    assert forbidden | SYSID_MAY_IMPORT == modules


def test_no_machine_paths_in_the_repository() -> None:
    """Config comments, docstrings and docs name folders relative to the repository
    (``../shared/data/real``), never with one machine's absolute path."""
    machine = re.compile("/" + "work/|/" + r"home/\w+/")
    files = [ROOT / "README.md"] + [
        p
        for folder in ("companion", "sim_autopilot", "sysid", "config", "tests", "docs")
        for p in (ROOT / folder).rglob("*")
        if p.suffix in (".py", ".toml", ".md")
    ]
    found = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in files
        for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
        if machine.search(line)
    ]
    assert found == []
