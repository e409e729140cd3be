"""JSON schemas and message builders of the companion's telemetry (docs/telemetry.md).

Two families, both JSON-encoded with JSON schemas so that the MCAP file opens in Foxglove:

- windnav messages, the same on zenoh and in MCAP: ``windnav.State``, ``windnav.Setpoint``,
  ``windnav.Plan``, ``windnav.Gp``, ``windnav.Event``, ``windnav.Truth``. Every one carries
  ``t``, the autopilot time [s]. Units SI, ENU world, FLU body, radians.
- Foxglove well-known messages for the 3-D panel and the log panel (MCAP only):
  ``foxglove.FrameTransform``, ``foxglove.PosesInFrame``, ``foxglove.SceneUpdate``,
  ``foxglove.Log``. Foxglove recognises them by schema name; the schemas here are written from
  the published Foxglove JSON schemas, restricted to the fields we emit.

Non-finite floats (a voltage not yet measured) are encoded as ``null``: JSON has no NaN.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.state import VehicleState

JsonObject = dict[str, Any]
FloatArray = NDArray[np.float64]

WORLD_FRAME: Final = "world"  # ENU, z up
BODY_FRAME: Final = "base_link"  # FLU
NS_PER_S: Final = 1_000_000_000
EVENT_LEVELS: Final = ("debug", "info", "warning", "error")
_FOXGLOVE_LOG_LEVEL: Final = {"debug": 1, "info": 2, "warning": 3, "error": 4}


@dataclass(frozen=True, slots=True)
class MessageSchema:
    """A named JSON schema (``name`` is what Foxglove and subscribers dispatch on)."""

    name: str
    schema: Mapping[str, Any]

    def data(self) -> bytes:
        """The schema as UTF-8 JSON bytes (deterministic)."""
        return json.dumps(self.schema, separators=(",", ":")).encode()


# -- schema building blocks -----------------------------------------------------------------------


def _num(description: str, *, nullable: bool = False) -> JsonObject:
    return {"type": ["number", "null"] if nullable else "number", "description": description}


def _vec(n: int, description: str, *, nullable: bool = False) -> JsonObject:
    arr: JsonObject = {
        "type": ["array", "null"] if nullable else "array",
        "items": {"type": "number"},
        "minItems": n,
        "maxItems": n,
        "description": description,
    }
    return arr


def _obj(
    title: str, description: str, props: Mapping[str, Any], required: Sequence[str]
) -> JsonObject:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": dict(props),
        "required": list(required),
    }


def _xyz(title: str, keys: str = "xyz") -> JsonObject:
    return _obj(title, title, {k: {"type": "number"} for k in keys}, list(keys))


_TIME: Final[JsonObject] = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_DURATION: Final[JsonObject] = {
    "type": "object",
    "title": "duration",
    "properties": {
        "sec": {"type": "integer"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}
_VECTOR3: Final = _xyz("foxglove.Vector3")
_POINT3: Final = _xyz("foxglove.Point3")
_QUATERNION: Final = _xyz("foxglove.Quaternion", "xyzw")
_COLOR: Final = _xyz("foxglove.Color", "rgba")
_POSE: Final = _obj(
    "foxglove.Pose",
    "A position and orientation in 3D space",
    {"position": _VECTOR3, "orientation": _QUATERNION},
    ["position", "orientation"],
)
_LINE_PRIMITIVE: Final = _obj(
    "foxglove.LinePrimitive",
    "A primitive representing a series of points connected by lines",
    {
        "type": {
            "title": "foxglove.LineType",
            "oneOf": [
                {"title": "LINE_STRIP", "const": 0},
                {"title": "LINE_LOOP", "const": 1},
                {"title": "LINE_LIST", "const": 2},
            ],
        },
        "pose": _POSE,
        "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _POINT3},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer", "minimum": 0}},
    },
    ["type", "pose", "thickness", "scale_invariant", "points", "color", "colors", "indices"],
)
_PRIMITIVE_LISTS: Final = (
    "arrows",
    "cubes",
    "spheres",
    "cylinders",
    "triangles",
    "texts",
    "models",
)

# -- windnav schemas ------------------------------------------------------------------------------

STATE = MessageSchema(
    "windnav.State",
    _obj(
        "windnav.State",
        "Vehicle state estimate reported by the autopilot (ENU world, FLU body, SI, radians)",
        {
            "t": _num("autopilot time since boot [s]"),
            "p_enu": _vec(3, "position ENU [m]"),
            "v_enu": _vec(3, "velocity ENU [m/s]"),
            "euler": _vec(3, "roll, pitch, yaw [rad], Z-X-Y: R = Rz(yaw) Rx(roll) Ry(pitch)"),
            "voltage": _num("battery voltage [V]; null if not measured yet", nullable=True),
            "armed": {"type": "boolean"},
            "mode": {"type": "string", "description": "autopilot flight mode"},
            "landed": {"type": "boolean"},
        },
        ["t", "p_enu", "v_enu", "euler", "voltage", "armed", "mode", "landed"],
    ),
)

SETPOINT = MessageSchema(
    "windnav.Setpoint",
    _obj(
        "windnav.Setpoint",
        "Attitude-thrust setpoint sent to the autopilot (SET_ATTITUDE_TARGET)",
        {
            "t": _num("autopilot time [s]"),
            "u": _vec(
                4,
                "u = [phi_d rad, theta_d rad, psidot_d rad/s, T_d m/s^2 (mass-normalised thrust)]",
            ),
            "thrust_cmd": _num("normalised thrust command as on the wire [0..1]"),
        },
        ["t", "u", "thrust_cmd"],
    ),
)

PLAN = MessageSchema(
    "windnav.Plan",
    _obj(
        "windnav.Plan",
        "Predicted positions over the controller horizon, optionally with covariances",
        {
            "t": _num("autopilot time of the plan [s]"),
            "positions": {
                "type": "array",
                "items": _vec(3, "position ENU [m]"),
                "description": "N predicted positions ENU [m]",
            },
            "covariances": {
                "type": ["array", "null"],
                "items": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
                "description": "N position covariances, d x d (d = 2: x, y; d = 3) [m^2]",
            },
        },
        ["t", "positions", "covariances"],
    ),
)

GP = MessageSchema(
    "windnav.Gp",
    _obj(
        "windnav.Gp",
        "Disturbance-map prediction at query points (provisional)",
        {
            "t": _num("autopilot time [s]"),
            "points": {"type": "array", "items": _vec(2, "query point x, y ENU [m]")},
            "mean": {"type": "array", "items": _vec(2, "mean d_vx, d_vy [m/s^2]")},
            "variance": {"type": "array", "items": _vec(2, "variance [(m/s^2)^2]")},
        },
        ["t", "points", "mean", "variance"],
    ),
)

EVENT = MessageSchema(
    "windnav.Event",
    _obj(
        "windnav.Event",
        "A text event: mode change, failsafe, fallback, ...",
        {
            "t": _num("autopilot time [s]"),
            "level": {"type": "string", "enum": list(EVENT_LEVELS)},
            "kind": {"type": "string", "description": "category, e.g. mode, failsafe, fallback"},
            "text": {"type": "string"},
        },
        ["t", "level", "kind", "text"],
    ),
)

TRUTH = MessageSchema(
    "windnav.Truth",
    _obj(
        "windnav.Truth",
        "Simulation ground truth (absent on a real flight)",
        {
            "t": _num("autopilot time [s]"),
            "a_enu": _vec(3, "true acceleration ENU [m/s^2]", nullable=True),
            "mass_added": _num("payload added to the nominal mass [kg]", nullable=True),
            "wind_xy": _vec(2, "wind disturbance acceleration on v_x, v_y [m/s^2]", nullable=True),
        },
        ["t", "a_enu", "mass_added", "wind_xy"],
    ),
)

# -- Foxglove schemas -----------------------------------------------------------------------------

FRAME_TRANSFORM = MessageSchema(
    "foxglove.FrameTransform",
    _obj(
        "foxglove.FrameTransform",
        "A transform between two reference frames in 3D space",
        {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VECTOR3,
            "rotation": _QUATERNION,
        },
        ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
    ),
)

POSES_IN_FRAME = MessageSchema(
    "foxglove.PosesInFrame",
    _obj(
        "foxglove.PosesInFrame",
        "An array of timestamped poses for an object or reference frame in 3D space",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "poses": {"type": "array", "items": _POSE},
        },
        ["timestamp", "frame_id", "poses"],
    ),
)

SCENE_UPDATE = MessageSchema(
    "foxglove.SceneUpdate",
    _obj(
        "foxglove.SceneUpdate",
        "An update to the entities displayed in a 3D scene",
        {
            "deletions": {
                "type": "array",
                "items": _obj(
                    "foxglove.SceneEntityDeletion",
                    "Command to remove previously published entities",
                    {
                        "timestamp": _TIME,
                        "type": {
                            "oneOf": [
                                {"title": "MATCHING_ID", "const": 0},
                                {"title": "ALL", "const": 1},
                            ]
                        },
                        "id": {"type": "string"},
                    },
                    ["timestamp", "type", "id"],
                ),
            },
            "entities": {
                "type": "array",
                "items": _obj(
                    "foxglove.SceneEntity",
                    "A visual element in a 3D scene",
                    {
                        "timestamp": _TIME,
                        "frame_id": {"type": "string"},
                        "id": {"type": "string"},
                        "lifetime": _DURATION,
                        "frame_locked": {"type": "boolean"},
                        "metadata": {
                            "type": "array",
                            "items": _obj(
                                "foxglove.KeyValuePair",
                                "A key with its associated value",
                                {"key": {"type": "string"}, "value": {"type": "string"}},
                                ["key", "value"],
                            ),
                        },
                        "lines": {"type": "array", "items": _LINE_PRIMITIVE},
                        **{
                            k: {"type": "array", "items": {"type": "object"}}
                            for k in _PRIMITIVE_LISTS
                        },
                    },
                    [
                        "timestamp",
                        "frame_id",
                        "id",
                        "lifetime",
                        "frame_locked",
                        "metadata",
                        "lines",
                    ],
                ),
            },
        },
        ["deletions", "entities"],
    ),
)

FOXGLOVE_LOG = MessageSchema(
    "foxglove.Log",
    _obj(
        "foxglove.Log",
        "A log message",
        {
            "timestamp": _TIME,
            "level": {
                "title": "foxglove.LogLevel",
                "oneOf": [
                    {"title": n, "const": i}
                    for i, n in enumerate(["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"])
                ],
            },
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
        ["timestamp", "level", "message", "name", "file", "line"],
    ),
)

MCAP_TOPICS: Final[Mapping[str, MessageSchema]] = {
    "/state": STATE,
    "/setpoint": SETPOINT,
    "/plan": PLAN,
    "/gp": GP,
    "/events": EVENT,
    "/truth": TRUTH,
    "/tf": FRAME_TRANSFORM,
    "/path": SCENE_UPDATE,
    "/track": SCENE_UPDATE,
    "/plan/poses": POSES_IN_FRAME,
    "/log": FOXGLOVE_LOG,
}
"""MCAP topic -> schema of its messages."""

BUS_CHANNELS: Final[Mapping[str, MessageSchema]] = {
    "state": STATE,
    "setpoint": SETPOINT,
    "plan": PLAN,
    "gp": GP,
    "events": EVENT,
}
"""zenoh channel (last key segment of ``windnav/<vehicle>/<channel>``) -> schema."""

# -- encoding -------------------------------------------------------------------------------------


def finite_or_null(x: Any) -> Any:
    """``x`` as strict JSON can hold it: every non-finite float ``None`` (``json.dumps`` would
    write the invalid tokens ``NaN`` and ``Infinity``), mappings with string keys, tuples and
    arrays lists, numpy scalars Python numbers."""
    if isinstance(x, Mapping):
        return {str(k): finite_or_null(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite_or_null(v) for v in x]
    if isinstance(x, np.ndarray):
        return [finite_or_null(v) for v in x.tolist()]
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        f = float(x)
        return f if math.isfinite(f) else None
    return x


def encode(message: Mapping[str, Any]) -> bytes:
    """Compact UTF-8 JSON of a message; non-finite floats become ``null``."""
    text = json.dumps(finite_or_null(dict(message)), separators=(",", ":"), allow_nan=False)
    return text.encode()


def decode(data: bytes | bytearray | memoryview) -> JsonObject:
    """Parse a JSON message (inverse of :func:`encode`; ``null`` numbers stay ``None``)."""
    obj = json.loads(bytes(data))
    if not isinstance(obj, dict):
        raise ValueError(f"expected a JSON object, got {type(obj).__name__}")
    return obj


def _floats(name: str, values: ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    """``values`` as float64 of exactly ``shape`` (-1 = any length), or a ValueError naming it."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != len(shape) or any(
        s not in (-1, a) for s, a in zip(shape, arr.shape, strict=True)
    ):
        want = "x".join("N" if s == -1 else str(s) for s in shape)
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def _f(x: float) -> float:
    return float(x)


def t_to_ns(t: float) -> int:
    """Autopilot time [s] -> integer nanoseconds (rounded); negative or non-finite is an error."""
    if not math.isfinite(t) or t < 0.0:
        raise ValueError(f"time must be a finite, non-negative number of seconds: {t!r}")
    return round(t * NS_PER_S)


def foxglove_time(t_ns: int) -> JsonObject:
    """Foxglove ``time`` {sec, nsec} from nanoseconds."""
    return {"sec": t_ns // NS_PER_S, "nsec": t_ns % NS_PER_S}


# -- windnav message builders ---------------------------------------------------------------------


def state_message(s: VehicleState) -> JsonObject:
    """``windnav.State`` from a :class:`VehicleState`."""
    return {
        "t": _f(s.t),
        "p_enu": _floats("p_enu", s.p_enu, (3,)).tolist(),
        "v_enu": _floats("v_enu", s.v_enu, (3,)).tolist(),
        "euler": _floats("euler", s.euler, (3,)).tolist(),
        "voltage": _f(s.voltage),
        "armed": bool(s.armed),
        "mode": str(s.mode),
        "landed": bool(s.landed),
    }


def state_from_message(m: Mapping[str, Any]) -> VehicleState:
    """Inverse of :func:`state_message` (``null`` voltage -> NaN)."""
    v = m["voltage"]
    return VehicleState(
        t=float(m["t"]),
        p_enu=np.asarray(m["p_enu"], dtype=np.float64),
        v_enu=np.asarray(m["v_enu"], dtype=np.float64),
        euler=np.asarray(m["euler"], dtype=np.float64),
        voltage=math.nan if v is None else float(v),
        armed=bool(m["armed"]),
        mode=str(m["mode"]),
        landed=bool(m["landed"]),
    )


def setpoint_message(t: float, u: ArrayLike, thrust_cmd: float) -> JsonObject:
    """``windnav.Setpoint``: ``u = [phi_d, theta_d, psidot_d, T_d]``, thrust_cmd 0..1 (wire)."""
    return {"t": _f(t), "u": _floats("u", u, (4,)).tolist(), "thrust_cmd": _f(thrust_cmd)}


def plan_message(
    t: float, positions: ArrayLike, covariances: ArrayLike | None = None
) -> JsonObject:
    """``windnav.Plan``: positions N x 3 ENU [m]; covariances N x d x d [m^2] or None."""
    p = _floats("positions", positions, (-1, 3))
    cov = None
    if covariances is not None:
        c = _floats("covariances", covariances, (-1, -1, -1))
        if c.shape[0] != p.shape[0] or c.shape[1] != c.shape[2] or c.shape[1] not in (2, 3):
            raise ValueError(
                f"covariances: expected shape {p.shape[0]}x2x2 or {p.shape[0]}x3x3, got {c.shape}"
            )
        cov = c.tolist()
    return {"t": _f(t), "positions": p.tolist(), "covariances": cov}


def gp_message(t: float, points: ArrayLike, mean: ArrayLike, variance: ArrayLike) -> JsonObject:
    """``windnav.Gp``: N query points x, y [m], mean and variance of (d_vx, d_vy)."""
    p = _floats("points", points, (-1, 2))
    m = _floats("mean", mean, (p.shape[0], 2))
    v = _floats("variance", variance, (p.shape[0], 2))
    return {"t": _f(t), "points": p.tolist(), "mean": m.tolist(), "variance": v.tolist()}


def event_message(t: float, text: str, *, level: str = "info", kind: str = "") -> JsonObject:
    """``windnav.Event``; ``level`` one of :data:`EVENT_LEVELS`."""
    if level not in EVENT_LEVELS:
        raise ValueError(f"event level {level!r} unknown; use one of {EVENT_LEVELS}")
    return {"t": _f(t), "level": level, "kind": str(kind), "text": str(text)}


def truth_message(
    t: float,
    *,
    a_enu: ArrayLike | None = None,
    mass_added: float | None = None,
    wind_xy: ArrayLike | None = None,
) -> JsonObject:
    """``windnav.Truth``: simulation ground truth; absent fields are ``null``."""
    return {
        "t": _f(t),
        "a_enu": None if a_enu is None else _floats("a_enu", a_enu, (3,)).tolist(),
        "mass_added": None if mass_added is None else _f(mass_added),
        "wind_xy": None if wind_xy is None else _floats("wind_xy", wind_xy, (2,)).tolist(),
    }


# -- Foxglove message builders --------------------------------------------------------------------


def _qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product of quaternions given as (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quaternion_from_euler_zxy(
    roll: float, pitch: float, yaw: float
) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of ``R = Rz(yaw) Rx(roll) Ry(pitch)`` (FLU -> ENU) [rad]."""
    qz = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    qx = (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0)
    qy = (math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0)
    w, x, y, z = _qmul(_qmul(qz, qx), qy)
    return (x, y, z, w)


def _quat(q: Sequence[float]) -> JsonObject:
    return {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}


def _point(p: Sequence[float] | FloatArray) -> JsonObject:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


_IDENTITY_POSE: Final[JsonObject] = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
}


def frame_transform_message(t_ns: int, s: VehicleState) -> JsonObject:
    """``foxglove.FrameTransform`` world (ENU) -> base_link (FLU) from a state."""
    roll, pitch, yaw = (float(a) for a in s.euler)
    return {
        "timestamp": foxglove_time(t_ns),
        "parent_frame_id": WORLD_FRAME,
        "child_frame_id": BODY_FRAME,
        "translation": _point(s.p_enu),
        "rotation": _quat(quaternion_from_euler_zxy(roll, pitch, yaw)),
    }


def poses_in_frame_message(t_ns: int, positions: ArrayLike) -> JsonObject:
    """``foxglove.PosesInFrame`` in the world frame, identity orientation, positions N x 3 [m]."""
    p = _floats("positions", positions, (-1, 3))
    return {
        "timestamp": foxglove_time(t_ns),
        "frame_id": WORLD_FRAME,
        "poses": [
            {"position": _point(q), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
            for q in p
        ],
    }


def line_strip_update(
    t_ns: int,
    entity_id: str,
    points: ArrayLike,
    *,
    color: tuple[float, float, float, float] = (0.1, 0.6, 1.0, 1.0),
    thickness: float = 0.05,
) -> JsonObject:
    """``foxglove.SceneUpdate`` with one entity holding one line strip (world frame, [m])."""
    p = _floats("points", points, (-1, 3))
    line = {
        "type": 0,  # LINE_STRIP
        "pose": _IDENTITY_POSE,
        "thickness": float(thickness),
        "scale_invariant": False,
        "points": [_point(q) for q in p],
        "color": dict(zip("rgba", (float(c) for c in color), strict=True)),
        "colors": [],
        "indices": [],
    }
    entity: JsonObject = {
        "timestamp": foxglove_time(t_ns),
        "frame_id": WORLD_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
        "lines": [line],
        **{k: [] for k in _PRIMITIVE_LISTS},
    }
    return {"deletions": [], "entities": [entity]}


def foxglove_log_message(t_ns: int, event: Mapping[str, Any]) -> JsonObject:
    """``foxglove.Log`` mirror of a ``windnav.Event`` (for Foxglove's Log panel)."""
    return {
        "timestamp": foxglove_time(t_ns),
        "level": _FOXGLOVE_LOG_LEVEL[str(event["level"])],
        "message": str(event["text"]),
        "name": str(event["kind"]) or "windnav",
        "file": "",
        "line": 0,
    }
