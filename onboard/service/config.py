"""Typed, validated configuration of the onboard service (TOML, versioned).

See config/onboard.example.toml for a documented example. Unknown keys and wrong types are
errors that name the file and the field.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from onboard.errors import ConfigError
from onboard.interface.missionfile import read_toml

SCHEMA_VERSION = 1
PosFloat = Annotated[float, msgspec.Meta(gt=0)]


class _S(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    pass


class MavlinkSection(_S):
    """The service's own MAVLink settings; every other key of ``[mavlink]`` is the link's
    (:class:`onboard.mavlink.config.MavlinkLinkConfig`: url, baud, ids, timeouts, retries)."""

    offboard_mode: Literal["motors", "rates"] = "motors"
    connect_timeout_s: PosFloat = 10.0           # wait this long for the autopilot at start
    state_timeout_s: PosFloat = 0.1              # no state estimate for this long = state dropout
    signing_key_file: str | None = None          # file holding 64 hex chars; never logged


class ServoSection(_S):
    enabled: bool = True
    url: str = "/dev/ringservo"                 # pyserial URL; a pty path in the HIL bench
    baud: int = 115200
    timeout_s: PosFloat = 0.5
    connect_timeout_s: PosFloat = 10.0          # wait this long for the board at start (then go on without)
    expected_firmware: str | None = None        # preflight: the version the board must report
    keepalive_hz: PosFloat = 20.0               # target frames also feed the board's 250 ms watchdog


class ControlSection(_S):
    controller: Literal["nmpc", "pid", "lqr"] = "nmpc"
    fallback: Literal["pid", "lqr"] = "lqr"
    rate_hz: PosFloat = 100.0
    stage_params: Literal["morph_aware", "frozen"] = "morph_aware"
    servo_sigma_s: PosFloat = 0.15              # first-order servo time constant for the prediction
    servo_max_rate_m_s: PosFloat | None = 0.08  # size rate limit of the servo (DS3230 full speed)
    solver_cache_dir: str | None = None         # default ~/.cache/ringrotor/nmpc


class MissionSection(_S):
    autostart: Literal["none", "builtin"] = "none"   # "builtin": fly the built-in sequence at start
    telemetry_rate_hz: PosFloat = 20.0
    gs_loss_timeout_s: PosFloat = 3.0           # no ground-station heartbeat: finish segment, hold
    low_battery_frac: float = 0.15              # land below this remaining fraction
    state_dropout_land_s: PosFloat = 1.0        # state estimate lost longer than this: land (shorter: hold)
    geofence_min_enu_m: tuple[float, float, float] = (-5.0, -5.0, 0.0)
    geofence_max_enu_m: tuple[float, float, float] = (5.0, 5.0, 3.0)


class LogSection(_S):
    dir: str = "logs"
    enabled: bool = True


class FaultSection(_S):
    """Fault injection for HIL tests (never set on a real vehicle)."""

    nmpc_failure_after_s: PosFloat | None = None  # seconds after take-off
    nmpc_failure_steps: int = 10                  # consecutive failed solves


class ServiceConfig(_S):
    schema_version: int
    vehicle_id: str = "rr1"
    vehicle_model: str | None = None            # vehicle TOML; default: the packaged one
    mavlink: dict[str, Any] = {}                # see MavlinkSection + MavlinkLinkConfig
    servo: ServoSection = ServoSection()
    control: ControlSection = ControlSection()
    mission: MissionSection = MissionSection()
    log: LogSection = LogSection()
    faults: FaultSection = FaultSection()
    zenoh: dict[str, Any] | None = None        # onboard.comms.config.ZenohConfig; None = no Zenoh


def load_service_config(path: str | Path) -> ServiceConfig:
    path = Path(path)
    raw = read_toml(path)  # ConfigError naming the file when unreadable or not TOML
    return service_config_from_dict(raw, str(path))


def service_config_from_dict(raw: dict, source: str = "<dict>") -> ServiceConfig:
    if raw.get("schema_version") != SCHEMA_VERSION:
        raise ConfigError(f"{source}: schema_version {raw.get('schema_version')!r} is not supported "
                          f"(expected {SCHEMA_VERSION})")
    try:
        cfg = msgspec.convert(raw, ServiceConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from exc
    mavlink_service(cfg, source)  # validates both halves of [mavlink]
    if cfg.zenoh is not None:
        from onboard.comms.config import zenoh_config_from_table

        zenoh_config_from_table(cfg.zenoh, f"{source}: zenoh")
    if not 0.0 <= cfg.mission.low_battery_frac < 1.0:
        raise ConfigError(f"{source}: mission.low_battery_frac must be in [0, 1)")
    return cfg


_SERVICE_KEYS = set(MavlinkSection.__struct_fields__)


def mavlink_service(cfg: ServiceConfig, source: str = "config"):
    """Split ``[mavlink]`` into the service's section and the link's typed config."""
    from onboard.mavlink.config import link_config_from_table

    table = dict(cfg.mavlink)
    own = {k: table.pop(k) for k in list(table) if k in _SERVICE_KEYS}
    try:
        section = msgspec.convert(own, MavlinkSection)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: mavlink: {exc}") from exc
    if section.signing_key_file is not None:
        if not Path(section.signing_key_file).is_file():
            raise ConfigError(f"{source}: mavlink.signing_key_file {section.signing_key_file!r} does not exist")
        table["signing_key_hex"] = read_signing_key(section.signing_key_file).hex()
    return section, link_config_from_table(table, f"{source}: mavlink")


def read_signing_key(path: str) -> bytes:
    """32-byte key from a file of 64 hex characters. The key itself never reaches a log."""
    text = Path(path).read_text().strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ConfigError(f"{path}: the signing key must be 64 hex characters") from None
    if len(key) != 32:
        raise ConfigError(f"{path}: the signing key must be 32 bytes (64 hex characters), got {len(key)}")
    return key
