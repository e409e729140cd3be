"""The package installs as a user installs it: the default config ships as package data.

A plain (non-editable) install must fly from any folder: the defaults are read through
``importlib.resources`` from the data package ``windnav_config`` (``config/`` in the
repository), and ``--config-dir`` / ``WINDNAV_CONFIG_DIR`` point at another folder.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

import windnav_config
from tests.paths import CONFIG, ROOT

SOURCES = ("companion", "sim_autopilot", "sysid")


def _source_packages() -> set[str]:
    """Every package folder of the source tree, with config/ under its installed name."""
    found = {
        ".".join(init.parent.relative_to(ROOT).parts)
        for src in SOURCES
        for init in (ROOT / src).rglob("__init__.py")
    }
    found.add(windnav_config.__name__)
    found |= {f"windnav_config.{d.name}" for d in CONFIG.iterdir() if any(d.glob("*.toml"))}
    return found


def test_pyproject_lists_every_package() -> None:
    """The package list is explicit (because of the config mapping): none may be forgotten."""
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert set(setuptools["packages"]) == _source_packages()
    assert setuptools["package-dir"] == {"windnav_config": "config"}
    data = {k for k, globs in setuptools["package-data"].items() if globs == ["*.toml"]}
    assert data == {p for p in _source_packages() if p.startswith("windnav_config.")}


def test_default_config_is_the_repository_folder_in_a_dev_install(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(windnav_config.ENV, raising=False)
    assert windnav_config.config_dir().resolve() == CONFIG.resolve()
    assert windnav_config.config_path("vehicle", "hovergames_sim.toml").is_file()


def test_environment_variable_overrides_the_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(windnav_config.ENV, str(tmp_path))
    assert windnav_config.config_path("emulator", "default.toml") == (
        tmp_path / "emulator" / "default.toml"
    )


def _bad_copy(tmp_path: Path) -> Path:
    """A copy of config/ whose vehicle and emulator files carry a bad value each."""
    copy = tmp_path / "myconfig"
    shutil.copytree(CONFIG, copy, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    veh = copy / "vehicle" / "hovergames_sim.toml"
    veh.write_text(veh.read_text().replace("k_roll = 0.954", "k_roll = 7.0"))
    emu = copy / "emulator" / "default.toml"
    emu.write_text(emu.read_text().replace("[battery]", "[battery]\nbogus = 1"))
    return copy


@pytest.mark.slow
def test_config_dir_flag_is_where_the_defaults_come_from(tmp_path: Path) -> None:
    copy = _bad_copy(tmp_path)
    comp = subprocess.run(
        [sys.executable, "-m", "companion", "--config-dir", str(copy), "fly", "--no-zenoh"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert comp.returncode == 2, comp.stderr
    assert str(copy / "vehicle" / "hovergames_sim.toml") in comp.stderr
    assert "attitude.k_roll" in comp.stderr
    emu = subprocess.run(
        [sys.executable, "-m", "sim_autopilot", "--config-dir", str(copy), "--duration", "0"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert emu.returncode == 2, emu.stderr
    assert str(copy / "emulator" / "default.toml") in emu.stderr and "bogus" in emu.stderr
    missing = subprocess.run(
        [sys.executable, "-m", "companion", "--config-dir", str(tmp_path / "nope"), "fly"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert missing.returncode == 2 and "nope: not a folder" in missing.stderr


def _build_wheel(tmp_path: Path) -> Path:
    """Build the wheel from a copy of the tracked layout (no stale build/ of the checkout)."""
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in (*SOURCES, "config"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    dist = tmp_path / "dist"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(dist),
            str(src),
        ],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    (wheel,) = dist.glob("windnav-*.whl")
    return wheel


@pytest.mark.slow
def test_wheel_installed_elsewhere_flies_a_pid_square(tmp_path: Path) -> None:
    """Wheel into a fresh venv (dependencies from this one, so nothing is downloaded), then
    ``companion fly`` from a folder that is not the repository."""
    wheel = _build_wheel(tmp_path)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    purelib = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # The dependencies (numpy, casadi, pymavlink, ...) are this venv's; a .pth line adds the
    # folder without running its .pth files, so the editable windnav of this venv stays out.
    (Path(purelib) / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(py),
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            str(wheel),
        ],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run(
        [
            py,
            "-c",
            "import companion, windnav_config; print(companion.__file__); "
            "print(windnav_config.config_dir())",
        ],
        cwd=elsewhere,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()
    assert all(p.startswith(purelib) for p in where), where
    out = elsewhere / "out.json"
    fly = subprocess.run(
        [
            venv / "bin" / "companion",
            "fly",
            "--controller",
            "pid",
            "--path",
            "square",
            "--no-zenoh",
            "--no-progress",
            "--record",
            "square.mcap",
            "--json",
            str(out),
        ],
        cwd=elsewhere,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert fly.returncode == 0, fly.stderr
    result = json.loads(out.read_text())
    assert result["path"] == "square" and result["lockstep"] is True
    assert result["contour_rmse_m"] < 0.3
    assert (elsewhere / "square.mcap").stat().st_size > 10_000
