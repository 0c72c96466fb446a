"""Wire schemas shared by the vehicle and the ground station (msgspec, msgpack on Zenoh).

Every top-level message carries ``schema_version``; a message of another version is rejected
with a reason before its fields are looked at. Commands are strict (unknown fields rejected).
Units and frames are in the field names (ENU world, FLU body, quaternions [w, x, y, z]).
"""
from __future__ import annotations

import enum
import time
from typing import Any, TypeVar

import msgspec

from onboard.errors import ProtocolError

SCHEMA_VERSION = 1
MAX_MISSION_BYTES = 64 * 1024  # a larger mission payload is rejected before it is decoded

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Vec4 = tuple[float, float, float, float]


class _Strict(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Base of every schema: immutable, unknown fields rejected."""


# ----------------------------------------------------------------------------- telemetry
class Pose(_Strict):
    pos_enu_m: Vec3 = (0.0, 0.0, 0.0)
    quat_wxyz: Quat = (1.0, 0.0, 0.0, 0.0)


class PayloadState(_Strict):
    attached: bool = False
    mass_kg: float = 0.0  # mass the controller uses (known, or the estimate once adopted)
    mass_estimate_kg: float | None = None  # online estimate, None when not estimating
    # what the 3D view draws of a held object (added; defaults keep older messages valid)
    shape: str = ""                        # box | cylinder | ellipsoid
    dimensions_m: Vec3 | None = None       # full extents, object axes
    offset_body_m: Vec3 | None = None      # its COG in the body frame (FLU)


class BatteryState(_Strict):
    voltage_v: float = float("nan")
    remaining_frac: float = float("nan")


class MissionState(str, enum.Enum):
    IDLE = "idle"
    RUNNING = "running"
    COMPLETED = "completed"
    FAILED = "failed"
    ABORTED = "aborted"


class MissionStatus(_Strict):
    mission_id: str | None = None
    state: MissionState = MissionState.IDLE
    step_index: int = -1  # index into Mission.steps, -1 before the first step
    step_name: str = ""
    progress_frac: float = 0.0  # whole mission, 0..1


class LinkStatus(_Strict):
    state: str = "disconnected"  # the link's connection-state enum value, as a string
    rx: int = 0
    tx: int = 0
    errors: int = 0
    reconnects: int = 0


class SolverStats(_Strict):
    controller: str = ""  # "nmpc" | "pid" | "lqr"
    status: str = ""
    solve_ms: float = 0.0


class Telemetry(_Strict):
    vehicle_id: str
    t_s: float  # vehicle monotonic clock
    schema_version: int = SCHEMA_VERSION
    pose: Pose = Pose()
    vel_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
    size_m: float = 0.414
    size_target_m: float = 0.414
    payload: PayloadState = PayloadState()
    thrusts_n: Vec4 = (0.0, 0.0, 0.0, 0.0)
    battery: BatteryState = BatteryState()
    mission: MissionStatus = MissionStatus()
    mavlink: LinkStatus = LinkStatus()
    servo: LinkStatus = LinkStatus()
    solver: SolverStats = SolverStats()
    # the reference path ahead (world ENU, now first; a few points of the controller's horizon)
    path_ahead_enu_m: list[Vec3] = []
    # motion capture: state = health (off/waiting/ok/lost/frozen), rx = good frames, tx = ODOMETRY
    # forwarded, errors = dropouts + frozen frames + jumps, reconnects = to the mocap system
    mocap: LinkStatus = LinkStatus(state="off")


# ----------------------------------------------------------------------------- events
class EventKind(str, enum.Enum):
    MISSION_ACCEPTED = "mission_accepted"
    MISSION_REJECTED = "mission_rejected"
    MISSION_STARTED = "mission_started"
    STEP_DONE = "step_done"
    MISSION_COMPLETED = "mission_completed"
    MISSION_FAILED = "mission_failed"
    MISSION_ABORTED = "mission_aborted"
    FAULT = "fault"
    ESTOP = "estop"  # the vehicle obeyed an e-stop (its acknowledgement)


#: Event kinds that end a mission.
TERMINAL_EVENTS = frozenset(
    {EventKind.MISSION_COMPLETED, EventKind.MISSION_FAILED, EventKind.MISSION_ABORTED,
     EventKind.MISSION_REJECTED}
)


Scalar = str | int | float | bool | None
#: A value in Event.data: a scalar or a flat list of scalars (bounded nesting: decoding a
#: message never recurses deeper than its schema).
EventValue = Scalar | list[Scalar]


class Event(_Strict):
    vehicle_id: str
    kind: EventKind
    t_s: float
    message: str = ""
    mission_id: str | None = None
    data: dict[str, EventValue] = {}
    schema_version: int = SCHEMA_VERSION


def event_data(data: dict[str, Any] | None) -> dict[str, EventValue]:
    """``data`` made fit for an Event: anything but scalars and flat lists becomes its str()."""
    def fit(v):
        if v is None or isinstance(v, (str, int, float, bool)):
            return v
        if isinstance(v, (list, tuple)) and all(x is None or isinstance(x, (str, int, float, bool))
                                                for x in v):
            return list(v)
        return str(v)

    return {str(k): fit(v) for k, v in (data or {}).items()}


# ----------------------------------------------------------------------------- missions
class _Step(_Strict, tag_field="type"):
    """A mission primitive; the TOML/msgpack field ``type`` selects it."""


class Takeoff(_Step, tag="takeoff"):
    altitude_m: float  # ENU z of the hover point (the ground is z = 0)


class Land(_Step, tag="land"):
    pass


class Hold(_Step, tag="hold"):
    duration_s: float


class Goto(_Step, tag="goto"):
    pos_enu_m: Vec3
    speed_m_s: float = 0.5


class Abort(_Step, tag="abort"):
    """Abort the running mission at once (hover in place). Only valid as a mission's only step."""


class Morph(_Step, tag="morph"):
    size_m: float


class Trajectory(_Step, tag="trajectory"):
    waypoints_enu_m: list[Vec3]
    v_max_m_s: float


class Figure8(_Step, tag="figure8"):
    """x = cx + L/2 sin(th), y = cy + W/2 sin(2 th), z = cz; ``size_m`` None = morph continuously."""

    v_max_m_s: float
    size_m: float | None = None
    loops: int = 1
    centre_enu_m: Vec3 | None = None  # None: the position at the start of the step
    length_m: float = 3.0
    width_m: float = 1.5


class CrossGap(_Step, tag="cross_gap"):
    """Fly through a rectangular opening; shrink to ``pass_size_m`` before it, restore after.

    ``normal_enu`` is the crossing direction. For a horizontal crossing (a slot in a wall)
    ``width_m`` is the horizontal and ``height_m`` the vertical extent of the opening; for a
    vertical crossing (a frame lying flat) both are horizontal extents.
    """

    centre_enu_m: Vec3
    normal_enu: Vec3
    width_m: float
    height_m: float
    speed_m_s: float
    pass_size_m: float | None = None  # None: the largest size that clears the opening
    approach_m: float = 1.0  # distance before and after the opening's plane
    # the wall's (or frame's) extent along the normal; the ring stays at the pass size until it
    # has cleared the far face (onboard/interface/gaps.py gap_clear_m). Omitted: 0.10 m.
    wall_thickness_m: float = 0.10


class Grasp(_Step, tag="grasp"):
    """Fly below the object, rise so it sits in the ring, contract until it is held.

    Give the object as a catalogue ``object_id``; OR ``dimensions_m`` + ``mass_kg`` +
    ``inertia_kg_m2`` (principal, about its own COG); OR ``dimensions_m`` alone (unknown mass:
    estimated in flight). ``dimensions_m`` is (x, y, z) with z vertical.
    """

    object_pos_enu_m: Vec3  # the object's COG
    object_id: str | None = None
    dimensions_m: Vec3 | None = None
    mass_kg: float | None = None
    inertia_kg_m2: Vec3 | None = None


class Release(_Step, tag="release"):
    pos_enu_m: Vec3  # fly there, expand to L size: the object drops


Step = Takeoff | Land | Hold | Goto | Abort | Morph | Trajectory | Figure8 | CrossGap | Grasp | Release


def step_name(step: Step) -> str:
    return type(step).__struct_config__.tag


class Mission(_Strict):
    mission_id: str
    steps: list[Step]
    description: str = ""
    schema_version: int = SCHEMA_VERSION


class MissionReply(_Strict):
    accepted: bool
    mission_id: str
    reasons: list[str] = []
    vehicle_id: str = ""
    schema_version: int = SCHEMA_VERSION


class EStop(_Strict):
    reason: str = "operator e-stop"
    sender: str = ""
    t_unix_s: float = msgspec.field(default_factory=time.time)
    schema_version: int = SCHEMA_VERSION


# ----------------------------------------------------------------------------- codec
T = TypeVar("T")


def _bounded(depth: int):
    """Any msgpack value nested at most ``depth`` levels (a deeper one fails validation at
    once, whatever the interpreter's stack depth: msgspec would otherwise recurse into it)."""
    t: Any = Scalar
    for _ in range(depth):
        t = Scalar | list[t] | dict[str, t]
    return t


_ENCODER = msgspec.msgpack.Encoder()
_PROBE = msgspec.msgpack.Decoder(dict[str, _bounded(8)])
_DECODERS: dict[type, msgspec.msgpack.Decoder] = {}


def encode(msg: msgspec.Struct) -> bytes:
    """Encode a schema message to msgpack."""
    return _ENCODER.encode(msg)


def _check_version(version: Any) -> None:
    if version != SCHEMA_VERSION:
        raise ProtocolError(one_line(
            f"unsupported schema_version {version!r} (this build speaks {SCHEMA_VERSION})"))


MAX_REASON_CHARS = 300


def one_line(text: str, max_chars: int = MAX_REASON_CHARS) -> str:
    """``text`` safe to show as one line: control characters escaped, clipped to max_chars."""
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))
    return text if len(text) <= max_chars else text[:max_chars - 1] + "…"


def _version_gate(doc: Any, cls: type) -> None:
    """``schema_version`` is required, and checked before any other field is looked at."""
    if not isinstance(doc, dict):
        return  # not a plain map: the typed decoder says why
    if "schema_version" not in doc:
        raise ProtocolError(f"malformed {cls.__name__}: Object missing required field "
                            f"`schema_version`")
    _check_version(doc["schema_version"])


def _malformed(cls: type, exc: Exception) -> ProtocolError:
    return ProtocolError(one_line(f"malformed {cls.__name__}: {exc}"))


def decode(data: bytes | memoryview, cls: type[T], max_bytes: int | None = None) -> T:
    """Decode and validate msgpack bytes; :class:`ProtocolError` with the reason otherwise.

    ``max_bytes``: a longer payload is rejected before any decoding. The version is checked
    first, and the result never depends on the caller's stack depth: nesting deeper than any
    schema fails validation at once (msgspec would otherwise recurse into it).
    """
    if max_bytes is not None and len(data) > max_bytes:
        raise ProtocolError(f"{cls.__name__} payload of {len(data)} bytes exceeds the "
                            f"{max_bytes}-byte limit")
    dec = _DECODERS.get(cls)
    if dec is None:
        dec = _DECODERS[cls] = msgspec.msgpack.Decoder(cls)
    try:
        try:
            doc = _PROBE.decode(data)
        except msgspec.DecodeError:
            doc = None
        _version_gate(doc, cls)
        msg = dec.decode(data)
    except msgspec.DecodeError as exc:  # ValidationError is a DecodeError
        raise _malformed(cls, exc) from None
    _check_version(msg.schema_version)
    return msg


def from_builtins(obj: Any, cls: type[T]) -> T:
    """Convert parsed TOML/JSON (dicts and lists) into a schema message, same rules as decode."""
    if not isinstance(obj, dict):
        raise ProtocolError(f"malformed {cls.__name__}: expected a table, got {type(obj).__name__}")
    _version_gate(obj, cls)
    try:
        return msgspec.convert(obj, cls)
    except msgspec.ValidationError as exc:
        raise _malformed(cls, exc) from None


def to_builtins(msg: msgspec.Struct) -> Any:
    """Dicts/lists/str/float for JSON logs and display."""
    return msgspec.to_builtins(msg)
