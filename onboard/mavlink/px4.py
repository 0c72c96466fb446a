"""PX4 flight-mode encoding and MAVLink constants shared by the onboard link and the sim autopilot.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main << 16 | sub << 24``; base_mode must
carry MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1), and MAV_MODE_FLAG_SAFETY_ARMED (128) when armed.
"""
from __future__ import annotations

import enum
import math

# PX4 main modes (px4_custom_mode.h)
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
# PX4 AUTO sub modes
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER, SUB_AUTO_MISSION, SUB_AUTO_RTL, SUB_AUTO_LAND = 1, 2, 3, 4, 5, 6

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
KILL_MAGIC = 21196          # ARM_DISARM param2: force (disarm in flight = kill)
MAVSDK_SYSID = 245          # MAVSDK's default ground-station system id
MAVSDK_COMPID = 190
ONBOARD_COMPID = 191        # MAV_COMP_ID_ONBOARD_COMPUTER


class FlightMode(enum.Enum):
    """The PX4 modes the simulated autopilot implements (value = (main, sub))."""

    MANUAL = (MAIN_MANUAL, 0)
    STABILIZED = (MAIN_STABILIZED, 0)
    ALTCTL = (MAIN_ALTCTL, 0)
    POSCTL = (MAIN_POSCTL, 0)
    OFFBOARD = (MAIN_OFFBOARD, 0)
    AUTO_TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    AUTO_LOITER = (MAIN_AUTO, SUB_AUTO_LOITER)
    AUTO_LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    UNKNOWN = (0, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return main << 16 | sub << 24

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> "FlightMode":
        main = (int(custom_mode) >> 16) & 0xFF
        sub = (int(custom_mode) >> 24) & 0xFF
        return cls.from_main_sub(main, sub)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> "FlightMode":
        for mode in cls:
            if mode.value == (main, sub if main == MAIN_AUTO else 0):
                return mode
        return cls.UNKNOWN


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


def param_or(value: float, default: float) -> float:
    """COMMAND_LONG params: unused ones arrive as NaN; never int() them blindly."""
    return default if value is None or not math.isfinite(value) else float(value)
