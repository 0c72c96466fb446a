"""ArduCopter flight-mode numbers, shared by the onboard link and the sim autopilot.

ArduPilot puts the Copter mode number itself into HEARTBEAT.custom_mode (ArduCopter/mode.h,
``enum class Mode::Number``) and takes DO_SET_MODE with param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
param2 = that number. The project's logic speaks :class:`onboard.mavlink.px4.FlightMode`; this
module maps the Copter modes onto it by what they do: GUIDED and GUIDED_NOGPS are the offboard
modes (the companion computer commands), LAND lands, LOITER/BRAKE hold.
"""
from __future__ import annotations

import enum

from onboard.mavlink.px4 import FlightMode


class CopterMode(enum.IntEnum):
    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    POSHOLD = 16
    BRAKE = 17
    GUIDED_NOGPS = 20


_TO_FLIGHT_MODE = {
    CopterMode.STABILIZE: FlightMode.STABILIZED, CopterMode.ACRO: FlightMode.MANUAL,
    CopterMode.ALT_HOLD: FlightMode.ALTCTL, CopterMode.POSHOLD: FlightMode.POSCTL,
    CopterMode.LOITER: FlightMode.AUTO_LOITER, CopterMode.BRAKE: FlightMode.AUTO_LOITER,
    CopterMode.LAND: FlightMode.AUTO_LAND, CopterMode.GUIDED: FlightMode.OFFBOARD,
    CopterMode.GUIDED_NOGPS: FlightMode.OFFBOARD,
}
# The Copter mode that stands for a FlightMode when the project asks for one. OFFBOARD is
# GUIDED_NOGPS: it takes SET_ATTITUDE_TARGET without needing a position estimate.
_FROM_FLIGHT_MODE = {
    FlightMode.STABILIZED: CopterMode.STABILIZE, FlightMode.MANUAL: CopterMode.ACRO,
    FlightMode.ALTCTL: CopterMode.ALT_HOLD, FlightMode.POSCTL: CopterMode.POSHOLD,
    FlightMode.AUTO_LOITER: CopterMode.LOITER, FlightMode.AUTO_LAND: CopterMode.LAND,
    FlightMode.OFFBOARD: CopterMode.GUIDED_NOGPS, FlightMode.AUTO_TAKEOFF: CopterMode.GUIDED,
}


def flight_mode_of(custom_mode: int) -> FlightMode:
    """FlightMode of an ArduCopter HEARTBEAT.custom_mode (UNKNOWN for modes not mapped)."""
    try:
        return _TO_FLIGHT_MODE.get(CopterMode(int(custom_mode)), FlightMode.UNKNOWN)
    except ValueError:
        return FlightMode.UNKNOWN


def copter_mode_for(mode: FlightMode) -> CopterMode | None:
    return _FROM_FLIGHT_MODE.get(mode)
