"""Flight-mode spans of our MCAP recordings: identification and replay use the OFFBOARD part.

During AUTO_TAKEOFF, AUTO_LOITER and AUTO_LAND the autopilot flies its own controller: the
setpoints the companion logs are not what the vehicle received, so fitting or replaying them
would show a discrepancy that is not in the vehicle. The mode changes are in the recording's
``/events`` channel, in the flight log's time base: the HEARTBEAT's mode as the companion saw
it change (``{"kind": "heartbeat", "text": "Mode: OFFBOARD"}``, every autopilot) and the
windnav emulator's STATUSTEXT (``{"kind": "autopilot", "text": "Mode: OFFBOARD"}``; PX4 sends
none). A HEARTBEAT comes once a second, so an OFFBOARD span also ends at the companion's own
request to land (``{"kind": "companion", "text": "landing"}``), which PX4 acts on at once, and
at every ``Disarmed`` (kind ``heartbeat``): a disarmed PX4 on the ground shows the mode last
chosen, OFFBOARD after an offboard flight.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from mcap.reader import make_reader

EVENTS_TOPIC = "/events"
MODE_EVENT_KINDS = ("autopilot", "heartbeat")
LANDING_EVENT = "landing"


def mode_spans(path: Path) -> list[tuple[str, float, float]]:
    """(mode, t_start, t_end) [s] of each autopilot mode in an MCAP recording; empty when the
    file has no mode events (e.g. an emulator truth recording or a foreign file). While the
    HEARTBEAT says disarmed the mode is ``DISARMED``, whatever mode the autopilot shows."""
    changes: list[tuple[float, str]] = []
    mode, armed = "", True

    def effective(t: float) -> None:
        now = mode if armed else "DISARMED"
        if now and (not changes or changes[-1][1] != now):  # the same change seen twice
            changes.append((t, now))

    with path.open("rb") as fh:
        reader = make_reader(fh)
        for _schema, _channel, msg in reader.iter_messages(topics=[EVENTS_TOPIC]):
            try:
                ev = json.loads(msg.data)
            except (ValueError, UnicodeDecodeError):
                continue
            t = float(ev.get("t", msg.log_time * 1e-9))
            text = str(ev.get("text", ""))
            kind = ev.get("kind")
            if kind in MODE_EVENT_KINDS and text.startswith("Mode: "):
                mode = text[len("Mode: ") :].strip()
            elif kind == "companion" and text == LANDING_EVENT:
                mode = "LANDING (requested)"
            elif kind == "heartbeat" and text in ("Armed", "Disarmed"):
                armed = text == "Armed"
            else:
                continue
            effective(t)
    spans = []
    for i, (t, name) in enumerate(changes):
        t1 = changes[i + 1][0] if i + 1 < len(changes) else float("inf")
        spans.append((name, t, t1))
    return spans


def offboard_window(path: Path, settle_s: float = 0.5) -> tuple[float, float] | None:
    """The longest OFFBOARD span [s] of a recording, without its first ``settle_s`` (the switch
    transient); None when the recording names no modes."""
    spans = [(a, b) for m, a, b in mode_spans(path) if m == "OFFBOARD"]
    if not spans:
        return None
    ended = [s for s in spans if math.isfinite(s[1])]  # an open last span has no known length
    a, b = max(ended or spans, key=lambda s: s[1] - s[0])
    return a + settle_s, b
