"""windnav's default configuration: vehicle, emulator truth, wind fields, log column maps.

This folder is the source (``config/`` at the top of the repository); the build installs it as
the data package ``windnav_config`` (pyproject ``[tool.setuptools.package-dir]``), so an
editable install, ``pip install .`` and a wheel all read the same files through
:mod:`importlib.resources`, from any working directory.

The environment variable ``WINDNAV_CONFIG_DIR``, or the CLIs' ``--config-dir DIR`` (which sets
it for the process and the processes it starts, such as the bundled emulator), names another
folder with the same layout, e.g. ``DIR/vehicle/hovergames_sim.toml``.
"""

from __future__ import annotations

import argparse
import os
from importlib.resources import files
from pathlib import Path

ENV = "WINDNAV_CONFIG_DIR"


def config_dir() -> Path:
    """The folder the defaults are read from: ``$WINDNAV_CONFIG_DIR``, else this package."""
    override = os.environ.get(ENV)
    if override:
        return Path(override)
    return Path(str(files(__name__)))


def config_path(*parts: str) -> Path:
    """A default file, e.g. ``config_path("emulator", "default.toml")``."""
    return config_dir().joinpath(*parts)


def _existing_dir(text: str) -> Path:
    path = Path(text)
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: not a folder")
    return path.resolve()


def add_config_dir_flag(parser: argparse.ArgumentParser) -> None:
    """Add ``--config-dir DIR``; pass the parsed value to :func:`use_config_dir`."""
    parser.add_argument(
        "--config-dir",
        type=_existing_dir,
        default=None,
        metavar="DIR",
        help=f"folder of the default config files (default: ${ENV}, else the bundled ones)",
    )


def use_config_dir(path: Path | None) -> None:
    """Read the defaults from ``path`` (here and in child processes); None changes nothing."""
    if path is not None:
        os.environ[ENV] = str(path)
