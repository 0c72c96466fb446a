"""Zenoh key expressions of the Ring-Rotor interface (``ringrotor/<vehicle_id>/...``)."""
from __future__ import annotations

import re

from onboard.errors import ConfigError

PREFIX = "ringrotor"
GLOBAL_ESTOP = f"{PREFIX}/estop"  # every vehicle obeys it
ALL_ALIVE = f"{PREFIX}/*/alive"
GS = "gs"  # ground-station liveliness tokens live under ringrotor/gs/<name>: not a vehicle id
ALL_GS = f"{PREFIX}/{GS}/*"

_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def _check_chunk(what: str, value: str) -> str:
    if not isinstance(value, str) or not _ID.match(value):
        raise ConfigError(f"{what} {value!r}: use 1-64 letters, digits, '_' or '-'")
    return value


def check_vehicle_id(vehicle_id: str) -> str:
    """A vehicle id is one key chunk: letters, digits, '_' or '-', at most 64 characters
    (and not ``gs``, the ground stations' chunk)."""
    if vehicle_id == GS:
        raise ConfigError(f"vehicle_id {GS!r} is reserved for ground-station keys")
    return _check_chunk("vehicle_id", vehicle_id)


def check_gs_name(name: str) -> str:
    """A ground-station name (its certificate's common name or its user name): one key chunk."""
    return _check_chunk("ground-station name", name)


def gs_alive(name: str) -> str:
    """The liveliness token a ground station holds while it is connected."""
    return f"{PREFIX}/{GS}/{check_gs_name(name)}"


def gs_of(key: str) -> str | None:
    """The ground-station name in a ``ringrotor/gs/<name>`` key, None for other keys."""
    parts = str(key).split("/")
    if len(parts) == 3 and parts[:2] == [PREFIX, GS] and _ID.match(parts[2]):
        return parts[2]
    return None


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
    if len(parts) >= 3 and parts[0] == PREFIX and parts[1] != GS and _ID.match(parts[1]):
        return parts[1]
    return None
