"""What the identification campaign can change on the autopilot it flies, by kind of autopilot.

- the windnav emulator (answers ``SIM_LOCKSTEP``): the added mass is ``SIM_PAYLOAD_KG``, a
  fresh battery is ``SIM_BAT_SOC = 1``; its own critical-battery failsafe ends a hover;
- PX4 SITL with SIH (answers ``SIH_MASS``): the added mass is a change of ``SIH_MASS`` (SIH
  reads its parameters again on every change, also in flight); the battery is PX4's battery
  simulator, which is full whenever the vehicle is disarmed and drains linearly over
  ``SIM_BAT_DRAIN`` seconds while armed down to ``SIM_BAT_MIN_PCT``: the campaign sets both so
  that one hover takes ``drain_s`` and ends at a low battery, where the routine lands (PX4's
  default COM_LOW_BAT_ACT only warns); the parameters are restored afterwards;
- anything else (a real vehicle): the operator is asked to change the weight and the battery.

Both simulators also allow the thrust block wave, which a real vehicle is never flown.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.errors import CompanionError
from companion.link.mavlink_link import MavlinkLink

log = logging.getLogger(__name__)

SIH_LOW_BATTERY_PCT = 10.0  # SIM_BAT_MIN_PCT in a campaign: below PX4's BAT_LOW_THR (15 %)
THESIS_PATH_ALTITUDE_M = 1.0
SIH_PATH_ALTITUDE_M = 2.5
"""Height [m] of the paths flown on PX4 SIH: its EKF2 height wanders from SIH's truth by up to
about 1 m in flight (``python -m tests.px4_truth_bench``), and at the thesis' 1 m the vehicle
touched the ground mid-flight."""


def path_altitude(kind: str) -> float:
    """Height [m] above the arming point to fly the paths at on a testbed of ``kind``."""
    return SIH_PATH_ALTITUDE_M if kind == "px4_sih" else THESIS_PATH_ALTITUDE_M


class TestbedError(CompanionError, RuntimeError):
    """The autopilot did not take a parameter the campaign needs."""


def _set(link: MavlinkLink, name: str, value: float) -> None:
    held = link.set_param(name, value)
    if held is None or abs(held - value) > 1e-4 * max(1.0, abs(value)):
        raise TestbedError(f"the autopilot did not take {name} = {value:g} (holds {held})")


@dataclass
class Testbed:
    """How to change mass and battery on one kind of autopilot (see the module docstring)."""

    kind: str  # "emulator" | "px4_sih" | "vehicle"
    ask_operator: Callable[[str], str] = input
    drain_s: float = 40.0
    base_mass_kg: float | None = None
    _saved: dict[str, float] = field(default_factory=dict)

    @property
    def simulated(self) -> bool:
        """A simulator: thrust steps may be flown."""
        return self.kind != "vehicle"

    @property
    def stop_at_battery_pct(self) -> float | None:
        """The state of charge [%] at which a hover ends (None: the autopilot's failsafe)."""
        return SIH_LOW_BATTERY_PCT + 2.0 if self.kind == "px4_sih" else None

    def prepare_hover(self, link: MavlinkLink, added_mass_kg: float) -> None:
        """Before a hover: the added mass on, a full battery."""
        if self.kind == "emulator":
            _set(link, "SIM_PAYLOAD_KG", added_mass_kg)
            _set(link, "SIM_BAT_SOC", 1.0)  # as the operator would fit a full battery
        elif self.kind == "px4_sih":
            base = self._base_mass(link)
            battery = (("SIM_BAT_DRAIN", self.drain_s), ("SIM_BAT_MIN_PCT", SIH_LOW_BATTERY_PCT))
            for name, value in battery:
                self._save(link, name)
                _set(link, name, value)
            _set(link, "SIH_MASS", base + added_mass_kg)
        else:
            self.ask_operator(
                f"Set the added mass to {added_mass_kg:+.2f} kg and fit a full battery, then "
                "press Enter (Ctrl-C aborts)"
            )

    def restore(self, link: MavlinkLink) -> None:
        """Put back what the campaign changed (PX4 SIH: mass and battery parameters)."""
        if self.kind == "px4_sih" and self.base_mass_kg is not None:
            _set(link, "SIH_MASS", self.base_mass_kg)
        for name, value in self._saved.items():
            _set(link, name, value)

    def _base_mass(self, link: MavlinkLink) -> float:
        if self.base_mass_kg is None:
            mass = link.get_param("SIH_MASS")
            if mass is None:
                raise TestbedError("PX4 SIH: SIH_MASS could not be read")
            self.base_mass_kg = mass
        return self.base_mass_kg

    def _save(self, link: MavlinkLink, name: str) -> None:
        if name not in self._saved:
            value = link.get_param(name)
            if value is None:
                raise TestbedError(f"PX4 SIH: {name} could not be read")
            self._saved[name] = value


def detect(link: MavlinkLink, ask_operator: Callable[[str], str] = input) -> Testbed:
    """The testbed behind ``link``: the emulator, PX4 SIH, or a real vehicle."""
    if link.get_param("SIM_LOCKSTEP") is not None:
        return Testbed("emulator", ask_operator)
    if link.get_param("SIH_MASS") is not None:
        return Testbed("px4_sih", ask_operator)
    return Testbed("vehicle", ask_operator)
