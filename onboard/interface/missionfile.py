"""Mission files (TOML, docs/missions.md) and the site/limits sections of a config file."""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from onboard.errors import ConfigError, MissionRejected, ProtocolError
from onboard.interface.limits import Geofence, VehicleLimits, from_table
from onboard.interface.schemas import Mission, from_builtins


MAX_TOML_BYTES = 1024 * 1024  # a mission or config file is a few kB; refuse absurd ones unread


def read_toml(path: Path | str, max_bytes: int = MAX_TOML_BYTES) -> dict[str, Any]:
    """Parse a TOML file; :class:`ConfigError` (one line) when unreadable, larger than
    ``max_bytes``, or not TOML."""
    try:
        with open(path, "rb") as f:
            raw = f.read(max_bytes + 1)
        if len(raw) > max_bytes:
            raise ConfigError(f"{path}: larger than {max_bytes} bytes: not a mission or config file")
        return tomllib.loads(raw.decode())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: nested too deeply") from None


def load_mission_file(path: Path | str) -> Mission:
    """A mission from a TOML file. :class:`ConfigError` if the file is unreadable or not TOML,
    :class:`MissionRejected` if it is TOML but not a well-formed mission."""
    try:
        return from_builtins(read_toml(path), Mission)
    except ProtocolError as exc:
        raise MissionRejected([str(exc)]) from None


def load_limits(doc: dict[str, Any], where: str = "config") -> tuple[VehicleLimits, Geofence]:
    """``[limits]`` (VehicleLimits overrides) and ``[geofence]`` sections of a parsed config."""
    return (from_table(VehicleLimits, doc.get("limits"), f"{where}: limits"),
            from_table(Geofence, doc.get("geofence"), f"{where}: geofence"))
