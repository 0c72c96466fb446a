"""Zenoh key expressions of the Ring-Rotor interface (``ringrotor/<vehicle_id>/...``)."""
from __future__ import annotations

import re

from onboard.errors import ConfigError

PREFIX = "ringrotor"
GLOBAL_ESTOP = f"{PREFIX}/estop"  # every vehicle obeys it
ALL_ALIVE = f"{PREFIX}/*/alive"

_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_vehicle_id(vehicle_id: str) -> str:
    """A vehicle id is one key chunk: letters, digits, '_' or '-', at most 64 characters."""
    if not isinstance(vehicle_id, str) or not _ID.match(vehicle_id):
        raise ConfigError(f"vehicle_id {vehicle_id!r}: use 1-64 letters, digits, '_' or '-'")
    return vehicle_id


def _key(vehicle_id: str, leaf: str) -> str:
    if vehicle_id != "*":
        check_vehicle_id(vehicle_id)
    return f"{PREFIX}/{vehicle_id}/{leaf}"


def telemetry(vehicle_id: str) -> str:
    return _key(vehicle_id, "telemetry")


def events(vehicle_id: str) -> str:
    return _key(vehicle_id, "events")


def mission(vehicle_id: str) -> str:
    """The vehicle's mission queryable."""
    return _key(vehicle_id, "mission")


def alive(vehicle_id: str) -> str:
    """The vehicle's liveliness token."""
    return _key(vehicle_id, "alive")


def estop(vehicle_id: str | None = None) -> str:
    """Per-vehicle e-stop key, or the global one when ``vehicle_id`` is None."""
    return GLOBAL_ESTOP if vehicle_id is None else _key(vehicle_id, "estop")


def vehicle_of(key: str) -> str | None:
    """The vehicle id in a ``ringrotor/<id>/...`` key, None for other keys."""
    parts = str(key).split("/")
    if len(parts) >= 3 and parts[0] == PREFIX and _ID.match(parts[1]):
        return parts[1]
    return None
