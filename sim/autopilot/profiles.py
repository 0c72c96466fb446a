"""Firmware profiles of the simulated autopilot (``ringrotor-sim vehicle --autopilot NAME``).

A profile is what a companion computer can learn from, and must respect in, one real firmware:
its identity (HEARTBEAT autopilot type, AUTOPILOT_VERSION version and capabilities), its
parameters (names, MAVLink types and defaults as in that release's source) and the offboard
messages it acts on.

| profile        | HEARTBEAT autopilot | SET_ACTUATOR_CONTROL_TARGET          | SET_ATTITUDE_TARGET thrust   | offboard modes        |
|----------------|---------------------|--------------------------------------|------------------------------|-----------------------|
| px4-1.13       | PX4 (12)            | group 0 = roll, pitch, yaw, thrust into the mixer (``--mixer passthrough``: motor i = control i) | normalised thrust | OFFBOARD |
| px4-1.15       | PX4 (12)            | ignored (removed in 1.14, PX4 PR #20837) | normalised thrust        | OFFBOARD              |
| ardupilot-4.5  | ArduPilot (3)       | ignored (Copter has no handler)      | climb rate unless GUID_OPTIONS bit 3 | GUIDED, GUIDED_NOGPS |

Parameter defaults (sources: PX4 src/modules/commander/commander_params.c, ekf2_params.c (1.13),
ekf2 module.yaml (1.15); ArduPilot ArduCopter/Parameters.cpp, libraries/AP_NavEKF/AP_NavEKFSource.cpp,
libraries/AP_VisualOdom/AP_VisualOdom.cpp, libraries/AC_WPNav/AC_WPNav.cpp).
"""
from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
INT32 = mavlink2.MAV_PARAM_TYPE_INT32
INT16 = mavlink2.MAV_PARAM_TYPE_INT16
INT8 = mavlink2.MAV_PARAM_TYPE_INT8

PROFILE_NAMES = ("px4-1.13", "px4-1.15", "ardupilot-4.5")
MIXERS = ("airframe", "passthrough")


@dataclass(frozen=True)
class ParamDef:
    name: str
    type: int            # MAV_PARAM_TYPE
    default: float
    lo: float
    hi: float
    doc: str


@dataclass(frozen=True)
class Profile:
    name: str
    firmware: str                    # "px4" | "ardupilot"
    version: tuple[int, int, int]
    params: tuple[ParamDef, ...]
    actuator_control_target: bool    # acts on SET_ACTUATOR_CONTROL_TARGET at all
    loss_param: str                  # the parameter holding the offboard-loss timeout (s)

    @property
    def mav_autopilot(self) -> int:
        return mavlink2.MAV_AUTOPILOT_PX4 if self.firmware == "px4" else mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA

    @property
    def flight_sw_version(self) -> int:
        """major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL."""
        major, minor, patch = self.version
        return major << 24 | minor << 16 | patch << 8 | mavlink2.FIRMWARE_VERSION_TYPE_OFFICIAL

    @property
    def capabilities(self) -> int:
        c = mavlink2
        caps = (c.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | c.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | c.MAV_PROTOCOL_CAPABILITY_MISSION_INT | c.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | c.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | c.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
        if self.firmware == "px4":
            return caps | c.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE   # integers travel bytewise
        return (caps | c.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | c.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | c.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION)

    @property
    def bytewise_params(self) -> bool:
        return self.firmware == "px4"

    def param(self, name: str) -> ParamDef:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)


_PX4_COMMON = (
    ParamDef("COM_OF_LOSS_T", REAL32, 1.0, 0.0, 60.0,
             "offboard loss timeout (s): no setpoint this long runs the offboard-loss failsafe"),
    ParamDef("COM_OBL_RC_ACT", INT32, 0, 0, 7,
             "offboard-loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm"),
    ParamDef("COM_RC_IN_MODE", INT32, 3, 0, 4,
             "manual control input: 0 RC only, 1 joystick only, 2 RC and joystick with fallback, "
             "3 RC or joystick keep first, 4 stick input disabled (no RC: set 4)"),
    ParamDef("EKF2_EV_DELAY", REAL32, 0.0, 0.0, 300.0, "vision measurement delay relative to the IMU (ms)"),
)

PROFILES: dict[str, Profile] = {
    "px4-1.13": Profile("px4-1.13", "px4", (1, 13, 3), _PX4_COMMON + (
        ParamDef("EKF2_AID_MASK", INT32, 1, 0, 511,
                 "aiding bitmask: 1 GPS, 8 vision position, 16 vision yaw, 256 vision velocity"),
        ParamDef("EKF2_HGT_MODE", INT32, 0, 0, 3, "height source: 0 baro, 1 GPS, 2 range, 3 vision"),
    ), actuator_control_target=True, loss_param="COM_OF_LOSS_T"),
    "px4-1.15": Profile("px4-1.15", "px4", (1, 15, 4), _PX4_COMMON + (
        ParamDef("EKF2_EV_CTRL", INT32, 15, 0, 15,
                 "vision aiding bitmask: 1 horizontal position, 2 vertical position, 4 velocity, 8 yaw"),
        ParamDef("EKF2_HGT_REF", INT32, 1, 0, 3, "height reference: 0 baro, 1 GPS, 2 range, 3 vision"),
    ), actuator_control_target=False, loss_param="COM_OF_LOSS_T"),
    "ardupilot-4.5": Profile("ardupilot-4.5", "ardupilot", (4, 5, 7), (
        ParamDef("GUID_OPTIONS", INT32, 0, 0, 4095,
                 "guided options bitmask: bit 3 (8) = SET_ATTITUDE_TARGET thrust is thrust, not climb rate"),
        ParamDef("GUID_TIMEOUT", REAL32, 3.0, 0.1, 5.0,
                 "guided attitude/rate target timeout (s): then level with zero climb rate"),
        ParamDef("EK3_SRC1_POSXY", INT8, 3, 0, 6, "EKF3 horizontal position source: 0 none, 3 GPS, 6 ExternalNav"),
        ParamDef("EK3_SRC1_VELXY", INT8, 3, 0, 6, "EKF3 horizontal velocity source: 0 none, 3 GPS, 5 optical flow, 6 ExternalNav"),
        ParamDef("EK3_SRC1_POSZ", INT8, 1, 0, 6, "EKF3 vertical position source: 1 baro, 2 range, 3 GPS, 6 ExternalNav"),
        ParamDef("EK3_SRC1_VELZ", INT8, 3, 0, 6, "EKF3 vertical velocity source: 0 none, 3 GPS, 6 ExternalNav"),
        ParamDef("EK3_SRC1_YAW", INT8, 1, 0, 8, "EKF3 yaw source: 1 compass, 6 ExternalNav"),
        ParamDef("VISO_TYPE", INT8, 0, 0, 3, "visual odometry: 0 none, 1 MAVLink, 2 IntelT265, 3 VOXL"),
        ParamDef("VISO_DELAY_MS", INT16, 10, 0, 250, "visual odometry delay relative to the IMU (ms)"),
        ParamDef("WPNAV_SPEED_UP", REAL32, 250.0, 10.0, 1000.0, "climb speed at thrust 1.0 as a climb rate (cm/s)"),
        ParamDef("WPNAV_SPEED_DN", REAL32, 150.0, 10.0, 500.0, "descent speed at thrust 0.0 as a climb rate (cm/s)"),
    ), actuator_control_target=False, loss_param="GUID_TIMEOUT"),
}

DEFAULT_PROFILE = "px4-1.13"
GUID_OPTIONS_THRUST_AS_THRUST = 8


def profile(name: str) -> Profile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown autopilot profile {name!r} (known: {', '.join(PROFILE_NAMES)})") from None
