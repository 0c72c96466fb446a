"""Typed configuration of the onboard MAVLink link (a ``[mavlink]`` TOML table)."""
from __future__ import annotations

from typing import Annotated, Any

import msgspec

from onboard.errors import ConfigError

Pos = Annotated[float, msgspec.Meta(gt=0)]
Id = Annotated[int, msgspec.Meta(ge=1, le=255)]


class MavlinkLinkConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """``url``: ``udpin:HOST:PORT`` (listen; the sim/PX4 SITL sends to 127.0.0.1:14540),
    ``udpout:HOST:PORT``, ``udp:HOST:PORT`` (= udpin) or ``serial:/dev/ttyX[:BAUD]`` / ``/dev/ttyX``."""

    url: str = "udpin:127.0.0.1:14540"
    baud: Annotated[int, msgspec.Meta(gt=0)] = 921600
    source_system: Id = 1              # same system as the autopilot: the companion computer
    source_component: Id = 191         # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: Id = 1
    target_component: Id = 1
    heartbeat_period_s: Pos = 1.0
    link_timeout_s: Pos = 1.5          # no autopilot HEARTBEAT this long: state LOST
    command_timeout_s: Pos = 0.5       # per attempt
    command_retries: Annotated[int, msgspec.Meta(ge=0, le=10)] = 3
    signing_key_hex: str | None = None  # 64 hex digits; never logged
    accept_unsigned: bool = False      # with a key: also accept unsigned messages (migration only)
    timesync_period_s: Pos = 1.0       # TIMESYNC requests to the autopilot (clock offset for ODOMETRY stamps)

    def __post_init__(self):
        if not (self.url.startswith(("udpin:", "udpout:", "udp:", "serial:", "/dev/"))):
            raise ValueError(f"url {self.url!r}: expected udpin:, udpout:, udp:, serial: or /dev/...")
        if self.signing_key_hex is not None:
            try:
                key = bytes.fromhex(self.signing_key_hex)
            except ValueError:
                raise ValueError("signing_key_hex must be hexadecimal") from None
            if len(key) != 32:
                raise ValueError("signing_key_hex must be 32 bytes (64 hex digits)")

    def signing_key(self) -> bytes | None:
        return bytes.fromhex(self.signing_key_hex) if self.signing_key_hex else None


def link_config_from_table(table: dict[str, Any] | None, where: str = "mavlink") -> MavlinkLinkConfig:
    try:
        return msgspec.convert(dict(table or {}), MavlinkLinkConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{where}: {exc}") from None
