"""Ask the autopilot for the telemetry rates the control loop needs (MAV_CMD_SET_MESSAGE_INTERVAL).

A real PX4 on a companion link (MAV_MODE onboard) streams ODOMETRY at 30 Hz, LOCAL_POSITION_NED
at 30 Hz and ATTITUDE_QUATERNION at 50 Hz; ArduPilot streams what its SRn_ parameters say. The
100 Hz loop steps on each new state, so the service asks for ODOMETRY at its rate at start-up
(``[mavlink] request_rates_hz``). A refusal or no answer is reported, never fatal: the loop then
runs at the rate the autopilot sends (and ``check`` and the log say so).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from onboard.errors import LinkError

log = logging.getLogger(__name__)

_RESULT_NAMES = {code: entry.name for code, entry in mavlink2.enums["MAV_RESULT"].items()}


def message_id(name: str) -> int:
    """MAVLink message id of ``name`` (e.g. "ODOMETRY"); ValueError for an unknown name."""
    msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}", None)
    if not isinstance(msg_id, int):
        raise ValueError(f"unknown MAVLink message {name!r}")
    return msg_id


def check_rates(rates_hz: dict[str, float], where: str = "mavlink.request_rates_hz") -> None:
    for name, hz in rates_hz.items():
        message_id(name)
        if not 0 < hz <= 1000:
            raise ValueError(f"{where}.{name}: rate must be in (0, 1000] Hz, got {hz!r}")


@dataclass(frozen=True)
class RateRequest:
    message: str
    rate_hz: float
    result: str            # "accepted", "denied", "unsupported", ..., or "no answer"

    @property
    def accepted(self) -> bool:
        return self.result == "accepted"

    def __str__(self) -> str:
        return f"{self.message} at {self.rate_hz:g} Hz: {self.result}"


def request_rates(link, rates_hz: dict[str, float], timeout_s: float = 1.0) -> list[RateRequest]:
    """SET_MESSAGE_INTERVAL for each message (COMMAND_LONG with retries, ``timeout_s`` each)."""
    out = []
    for name, hz in rates_hz.items():
        try:
            code = link.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (message_id(name), 1e6 / hz, 0, 0, 0, 0, 0),
                                     timeout_s)
            result = _RESULT_NAMES.get(code, f"result {code}").removeprefix("MAV_RESULT_").lower()
        except LinkError as exc:         # LinkTimeout included
            result = f"no answer ({exc})"
        req = RateRequest(name, hz, result)
        (log.info if req.accepted else log.warning)("autopilot stream %s", req)
        out.append(req)
    return out
