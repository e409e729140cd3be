"""Command-line flags shared by several ``companion`` commands."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_vehicle_file_argument(p: argparse.ArgumentParser, help_text: str) -> None:
    """``--config`` / ``--vehicle FILE`` (stored as ``config``, default None): a vehicle TOML."""
    p.add_argument("--config", "--vehicle", dest="config", type=Path, default=None, help=help_text)
