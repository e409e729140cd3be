"""One error root per package; the CLIs print those as one line and let anything else through.

Every exception class a package defines derives from its root (``CompanionError``,
``SimAutopilotError``, ``SysidError``). ``main`` of each CLI turns a root error into exit code
2 (1 for a failed flight) and one line on stderr; any other exception is a bug and propagates
with its traceback. ``MpccConfig`` files go through the strict loader.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from pathlib import Path

import pytest

import companion
import sim_autopilot
import sysid
from companion import cli as companion_cli
from companion.config import ConfigError, load
from companion.errors import CompanionError
from companion.modes.fly import FlyOptions, run_fly
from companion.modes.session import SessionOptions
from companion.mpcc.config import MpccBounds, MpccConfig
from sim_autopilot import cli as emulator_cli
from sim_autopilot.errors import SimAutopilotError
from sysid import cli as sysid_cli
from sysid.errors import SysidError

ROOTS = {companion: CompanionError, sim_autopilot: SimAutopilotError, sysid: SysidError}
# GP training needs torch; the errors of those modules are checked all the same when present.
OPTIONAL = ("companion.gp.svgp", "companion.gp.export", "companion.modes.train")


def _error_classes(package: object) -> list[tuple[str, type[BaseException]]]:
    found = []
    path = package.__path__  # type: ignore[attr-defined]
    for info in pkgutil.walk_packages(path, prefix=f"{package.__name__}."):  # type: ignore[attr-defined]
        if info.name.endswith("__main__"):
            continue
        try:
            module = importlib.import_module(info.name)
        except ImportError:
            if info.name in OPTIONAL:
                continue
            raise
        for name, obj in inspect.getmembers(module, inspect.isclass):
            if issubclass(obj, BaseException) and obj.__module__ == info.name:
                found.append((f"{info.name}.{name}", obj))
    return found


@pytest.mark.parametrize("package", list(ROOTS), ids=lambda p: p.__name__)
def test_every_error_class_derives_from_its_package_root(package: object) -> None:
    classes = _error_classes(package)
    assert len(classes) >= 3
    stray = [name for name, cls in classes if not issubclass(cls, ROOTS[package])]  # type: ignore[index]
    assert stray == []


def test_a_bug_in_a_mode_shows_its_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    def bug(args: object) -> dict[str, object]:
        raise ValueError("a programming error")

    monkeypatch.setitem(companion_cli.MODES, "fly", bug)
    with pytest.raises(ValueError, match="a programming error"):
        companion_cli.main(["fly"])


def test_a_root_error_is_one_line_and_exit_2(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def refuse(args: object) -> dict[str, object]:
        raise SysidError("amplitude 40 deg: allowed 12..24 deg")

    monkeypatch.setitem(companion_cli.MODES, "fly", refuse)
    assert companion_cli.main(["fly"]) == 2
    assert capsys.readouterr().err == "companion fly: amplitude 40 deg: allowed 12..24 deg\n"


def test_a_flag_is_never_abbreviated(capsys: pytest.CaptureFixture[str]) -> None:
    """``--vehicle-nam`` is refused, not taken for ``--vehicle-name``; ``--vehicle`` is the
    vehicle file (as in ``companion campaign``), not an abbreviation of ``--vehicle-name``."""
    parser = companion_cli.build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "--data", "a.mcap", "--model", "m.npz", "--vehicle-nam", "x"])
    assert "unrecognized arguments: --vehicle-nam x" in capsys.readouterr().err
    args = parser.parse_args(["train", "--data", "a.mcap", "--model", "m.npz", "--vehicle", "v"])
    assert (args.config, args.vehicle_name) == (Path("v"), "sim")


def test_emulator_bug_shows_its_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    def bug(path: object) -> object:
        raise KeyError("a programming error")

    monkeypatch.setattr(emulator_cli, "load_emulator", bug)
    with pytest.raises(KeyError):
        emulator_cli.main(["--listen", "udpin://127.0.0.1:0"])


def test_emulator_bad_endpoint_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert emulator_cli.main(["--listen", "tcp://nowhere"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sim-autopilot: ") and err.count("\n") == 1


def test_sysid_bad_log_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    vehicle = Path(companion.__file__).parents[1] / "config" / "vehicle" / "hovergames_sim.toml"
    missing = tmp_path / "missing.mcap"
    args = ["fit", "--vehicle", str(vehicle), "--train", str(missing), "--out", str(tmp_path)]
    assert sysid_cli.main(args) == sysid_cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert str(missing) in err and err.count("\n") == 1


def _mpcc_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "mpcc.toml"
    path.write_text(text)
    return path


def test_mpcc_config_loads_strictly(tmp_path: Path) -> None:
    cfg = load(MpccConfig, _mpcc_file(tmp_path, "delta = 0.1\n[bounds]\nthrust_max = 14.0\n"))
    assert cfg.delta == 0.1 and cfg.bounds == MpccBounds(thrust_max=14.0)


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[bounds]\nthrust_min = 16.0\n", ("bounds", "thrust_min = 16.0", "thrust_max = 15.0")),
        ("[weights]\ncontuor = 1.0\n", ("weights", "unknown key(s) ['contuor']")),
        ("delta = 0.9\n", ("delta = 0.9", "allowed range is [1e-06, 0.5]")),
        ('kernel = "se"\n', ("kernel = 'se'", "allowed values are ['rbf', 'matern15']")),
    ],
)
def test_mpcc_config_errors_name_file_and_key(
    tmp_path: Path, text: str, words: tuple[str, ...]
) -> None:
    path = _mpcc_file(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load(MpccConfig, path)
    assert str(err.value).startswith(f"{path}: ")
    for w in words:
        assert w in str(err.value)


def test_mpcc_cross_key_rule_is_a_config_error_in_code_too() -> None:
    with pytest.raises(ConfigError, match="need thrust_min < thrust_max"):
        MpccBounds(thrust_min=16.0)


def test_fly_reads_the_mpcc_file_before_the_flight(tmp_path: Path) -> None:
    """A bad --mpcc file stops ``companion fly`` before any emulator starts."""
    from companion.config import load_vehicle
    from tests.paths import VEHICLE

    path = _mpcc_file(tmp_path, "[bounds]\nthrust_min = 16.0\n")
    session = SessionOptions(vehicle=load_vehicle(VEHICLE), record=tmp_path / "f.mcap")
    with pytest.raises(ConfigError, match=str(path)):
        run_fly(FlyOptions(session=session, controller="mpcc", mpcc=path, compile=False))
    assert not (tmp_path / "f.mcap").exists()
