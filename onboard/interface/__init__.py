"""The vehicle's public interface to the ground station: msgspec schemas, Zenoh key
expressions, mission validation and the payload catalogue. Light: never imports casadi,
numpy or zenoh."""
from onboard.interface import keys
from onboard.interface.catalogue import PayloadObject, default_catalogue, load_catalogue
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.missionfile import load_limits, load_mission_file
from onboard.interface.schemas import (
    MAX_MISSION_BYTES, SCHEMA_VERSION, TERMINAL_EVENTS, Abort, BatteryState, CrossGap, EStop,
    Event, EventKind, EventValue, Figure8, Goto, Grasp, Hold, Land, LinkStatus, Mission,
    MissionReply, MissionState, MissionStatus, Morph, PayloadState, Pose, Release, SolverStats,
    Step, Takeoff, Telemetry, Trajectory, decode, encode, event_data, from_builtins, one_line,
    step_name, to_builtins,
)
from onboard.interface.validation import (
    MissionContext, MissionEstimate, check_mission, input_errors, validate_mission,
)

__all__ = [
    "keys", "PayloadObject", "default_catalogue", "load_catalogue", "Geofence", "VehicleLimits",
    "load_limits", "load_mission_file", "MAX_MISSION_BYTES", "SCHEMA_VERSION", "TERMINAL_EVENTS",
    "Abort", "BatteryState", "CrossGap", "EStop", "Event", "EventKind", "EventValue", "Figure8",
    "Goto", "Grasp", "Hold", "Land", "LinkStatus", "Mission", "MissionReply", "MissionState",
    "MissionStatus", "Morph", "PayloadState", "Pose", "Release", "SolverStats", "Step", "Takeoff",
    "Telemetry", "Trajectory", "decode", "encode", "event_data", "from_builtins", "one_line",
    "step_name", "to_builtins", "MissionContext", "MissionEstimate", "check_mission",
    "input_errors", "validate_mission",
]
