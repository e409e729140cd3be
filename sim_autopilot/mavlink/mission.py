"""The MAVLink mission micro-service for mission, fence and rally lists, as PX4 answers it.

- Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT (MISSION_REQUEST) ->
  MISSION_ITEM_INT (MISSION_ITEM); a request beyond the list -> MISSION_ACK
  MAV_MISSION_INVALID_SEQUENCE.
- Upload: MISSION_COUNT -> MISSION_REQUEST_INT (MISSION_REQUEST until the client has used the
  int protocol, as PX4) for each item in turn -> MISSION_ACK; count 0
  clears the list. Items out of turn are ignored (the client re-sends on its timeout, as with
  PX4). Rejected items end the upload with PX4's MISSION_ACK codes: MAV_MISSION_UNSUPPORTED_FRAME
  (2), MAV_MISSION_UNSUPPORTED (3, a command the emulator cannot fly), MAV_MISSION_INVALID_PARAM5_X
  .. PARAM7 (11-13, non-finite coordinates), MAV_MISSION_NO_SPACE (4, more than MAX_ITEMS).
- MISSION_CLEAR_ALL -> cleared, MISSION_ACK ACCEPTED; MISSION_SET_CURRENT -> MISSION_CURRENT.
- :meth:`MissionService.legs` turns the mission into navigator legs: NAV_WAYPOINT, NAV_TAKEOFF,
  NAV_LAND, NAV_RETURN_TO_LAUNCH and DO_CHANGE_SPEED, in global frames (AMSL or relative to
  home, degE7 or degrees) or, for DO_ items, the mission frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.autopilot.navigator import Leg, Vec
from sim_autopilot.mavlink import wire

M = mavlink
MAX_ITEMS = 500
MISSION, FENCE, RALLY = 0, 1, 2
GLOBAL_FRAMES_AMSL = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)
GLOBAL_FRAMES_RELATIVE = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
INT_FRAMES = (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
NAV_COMMANDS = (
    M.MAV_CMD_NAV_WAYPOINT,
    M.MAV_CMD_NAV_TAKEOFF,
    M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
)
COMMANDS: dict[int, tuple[int, ...]] = {  # what each list may hold
    MISSION: (*NAV_COMMANDS, M.MAV_CMD_DO_CHANGE_SPEED),
    FENCE: (
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
        M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
    ),
    RALLY: (M.MAV_CMD_NAV_RALLY_POINT,),
}
Send = Callable[[mavlink.MAVLink_message], None]


@dataclass(frozen=True, slots=True)
class Peer:
    """The client a reply goes to: its UDP address, its (system, component) for the target
    fields, and how to send to it."""

    address: tuple[str, int]
    to: tuple[int, int]
    send: Send


@dataclass(frozen=True, slots=True)
class Item:
    """One stored item, as MISSION_ITEM_INT carries it (x, y: degE7 in global frames)."""

    frame: int
    command: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float


@dataclass
class Upload:
    """An upload in progress: who sends it, of which list, what has come."""

    address: tuple[str, int]
    mission_type: int
    count: int
    items: list[Item]


def _check(msg: mavlink.MAVLink_message, mission_type: int) -> int | None:
    """The MAV_MISSION_RESULT error for an item, or None when it is accepted."""
    frame, command = int(msg.frame), int(msg.command)
    if command not in COMMANDS[mission_type]:
        return int(M.MAV_MISSION_UNSUPPORTED)
    if command == M.MAV_CMD_DO_CHANGE_SPEED:
        return None
    if frame not in (*GLOBAL_FRAMES_AMSL, *GLOBAL_FRAMES_RELATIVE):
        return int(M.MAV_MISSION_UNSUPPORTED_FRAME)
    for value, code in ((msg.x, 11), (msg.y, 12), (msg.z, 13)):
        if not math.isfinite(float(value)):
            return code  # MAV_MISSION_INVALID_PARAM5_X .. PARAM7
    return None


def _item(msg: mavlink.MAVLink_message) -> Item:
    """Store MISSION_ITEM (degrees) and MISSION_ITEM_INT (degE7) alike as degE7."""
    frame = int(msg.frame)
    if msg.get_type() == "MISSION_ITEM" and frame not in INT_FRAMES:
        x, y = round(float(msg.x) * 1e7), round(float(msg.y) * 1e7)
    else:
        x, y = int(msg.x), int(msg.y)
    params = (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4))
    return Item(frame, int(msg.command), int(msg.autocontinue), params, x, y, float(msg.z))


class MissionService:
    """The three lists, the current mission item, and one upload at a time."""

    def __init__(self) -> None:
        self.lists: dict[int, list[Item]] = {MISSION: [], FENCE: [], RALLY: []}
        self.current = 0
        self.done = False  # the mission has been flown to its end
        self.upload: Upload | None = None
        # PX4 requests upload items with MISSION_REQUEST until the client has used the int
        # protocol (MISSION_REQUEST_INT or MISSION_ITEM_INT), MISSION_REQUEST_INT afterwards
        self.int_mode = False

    # --- download --------------------------------------------------------------------------

    def on_request_list(self, mission_type: int, peer: Peer) -> None:
        to, send = peer.to, peer.send
        if mission_type in self.lists:
            send(M.MAVLink_mission_count_message(*to, len(self.lists[mission_type]), mission_type))

    def on_request(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        to, send = peer.to, peer.send
        self.int_mode = msg.get_type() == "MISSION_REQUEST_INT"
        mission_type, seq = int(msg.mission_type), int(msg.seq)
        items = self.lists.get(mission_type)
        if items is None or not 0 <= seq < len(items):
            send(M.MAVLink_mission_ack_message(*to, M.MAV_MISSION_INVALID_SEQUENCE, mission_type))
            return
        it = items[seq]
        args = (
            *to,
            seq,
            it.frame,
            it.command,
            int(seq == self.current),
            it.autocontinue,
            *it.params,
        )
        if msg.get_type() == "MISSION_REQUEST_INT" or it.frame not in (0, 3):
            send(M.MAVLink_mission_item_int_message(*args, it.x, it.y, it.z, mission_type))
        else:
            send(M.MAVLink_mission_item_message(*args, it.x / 1e7, it.y / 1e7, it.z, mission_type))

    # --- upload ----------------------------------------------------------------------------

    def on_count(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        to, send = peer.to, peer.send
        mission_type, count = int(msg.mission_type), int(msg.count)
        if mission_type not in self.lists:
            send(M.MAVLink_mission_ack_message(*to, M.MAV_MISSION_UNSUPPORTED, mission_type))
            return
        if count > MAX_ITEMS:
            send(M.MAVLink_mission_ack_message(*to, M.MAV_MISSION_NO_SPACE, mission_type))
            return
        if count == 0:
            self._store(mission_type, [])
            send(M.MAVLink_mission_ack_message(*to, M.MAV_MISSION_ACCEPTED, mission_type))
            return
        self.upload = Upload(peer.address, mission_type, count, [])
        send(self._request(to, 0, mission_type))

    def on_item(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        to, send = peer.to, peer.send
        up = self.upload
        if up is None or up.address != peer.address or int(msg.mission_type) != up.mission_type:
            return
        if int(msg.seq) != len(up.items):
            return  # out of turn: ignored, as PX4 does
        error = _check(msg, up.mission_type)
        if error is not None:
            self.upload = None
            send(M.MAVLink_mission_ack_message(*to, error, up.mission_type))
            return
        up.items.append(_item(msg))
        self.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        if len(up.items) < up.count:
            send(self._request(to, len(up.items), up.mission_type))
            return
        self.upload = None
        self._store(up.mission_type, up.items)
        send(M.MAVLink_mission_ack_message(*to, M.MAV_MISSION_ACCEPTED, up.mission_type))

    def _request(self, to: tuple[int, int], seq: int, mission_type: int) -> mavlink.MAVLink_message:
        if self.int_mode:
            return M.MAVLink_mission_request_int_message(*to, seq, mission_type)
        return M.MAVLink_mission_request_message(*to, seq, mission_type)

    def on_clear(self, mission_type: int, peer: Peer) -> None:
        to, send = peer.to, peer.send
        if mission_type == M.MAV_MISSION_TYPE_ALL:
            for kind in self.lists:
                self._store(kind, [])
        elif mission_type in self.lists:
            self._store(mission_type, [])
        else:
            send(M.MAVLink_mission_ack_message(*to, M.MAV_MISSION_UNSUPPORTED, mission_type))
            return
        send(M.MAVLink_mission_ack_message(*to, M.MAV_MISSION_ACCEPTED, mission_type))

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: False when out of range."""
        if not 0 <= seq < len(self.lists[MISSION]):
            return False
        self.current, self.done = seq, False
        return True

    def _store(self, mission_type: int, items: list[Item]) -> None:
        self.lists[mission_type] = items
        if mission_type == MISSION:
            self.current, self.done = 0, False

    # --- status and flight -----------------------------------------------------------------

    def current_message(self, active: bool) -> mavlink.MAVLink_message:
        """MISSION_CURRENT with the mission state (1 none, 2 not started, 3 active, 5 done)."""
        count = len(self.lists[MISSION])
        state = 1 if count == 0 else 5 if self.done else 3 if active else 2
        return M.MAVLink_mission_current_message(self.current, count, state, int(active))

    def legs(self, home: Vec) -> list[Leg]:
        """Navigator legs from the current item on; ``home`` (ENU) for relative altitudes."""
        nan = math.nan
        legs: list[Leg] = []
        for seq, it in enumerate(self.lists[MISSION]):
            if seq < self.current:
                continue
            if it.command == M.MAV_CMD_DO_CHANGE_SPEED:
                speed = it.params[1]
                legs.append(Leg(speed=speed if speed > 0 else None, seq=seq))
                continue
            if it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                legs.append(Leg((home[0], home[1], nan), land=True, seq=seq))
                continue
            z = home[2] + it.z if it.frame in GLOBAL_FRAMES_RELATIVE else wire.amsl_to_up(it.z)
            x, y = wire.global_to_local(it.x / 1e7, it.y / 1e7) if (it.x or it.y) else (nan, nan)
            if it.command == M.MAV_CMD_NAV_TAKEOFF:
                legs.append(Leg((nan, nan, z), seq=seq))
            elif it.command == M.MAV_CMD_NAV_LAND:
                legs.append(Leg((x, y, nan), land=True, seq=seq))
            else:
                legs.append(Leg((x, y, z), seq=seq))
        return legs
