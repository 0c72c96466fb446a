"""Configuration of the simulated vehicle (``ringrotor-sim vehicle --config FILE``).

A versioned TOML file loaded into frozen msgspec Structs; every field has a default, so an empty
file (``schema_version = 1`` only) is valid. Errors name the file and the field.
See config/sim_vehicle.toml for an annotated example and docs/sim.md.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from onboard.errors import ConfigError
from sim.battery import BatteryConfig
from sim.mocap.config import MocapServerCfg
from onboard.interface.missionfile import read_toml

SCHEMA_VERSION = 1

Pos = Annotated[float, msgspec.Meta(gt=0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0)]
Prob = Annotated[float, msgspec.Meta(ge=0, le=1)]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]
Port = Annotated[int, msgspec.Meta(ge=0, le=65535)]

STREAMABLE = frozenset({
    "ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "SYS_STATUS",
    "BATTERY_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "ACTUATOR_OUTPUT_STATUS",
    "GLOBAL_POSITION_INT", "NAMED_VALUE_INT",
})
UNSIGNED_ALLOWABLE = frozenset({"kill", "disarm", "land", "hold", "heartbeat"})


def key_from_hex(key_hex: str) -> bytes:
    try:
        key = bytes.fromhex(key_hex)
    except ValueError:
        raise ValueError("signing.key_hex must be 64 hexadecimal digits") from None
    if len(key) != 32:
        raise ValueError(f"signing.key_hex must be 32 bytes (64 hex digits), got {len(key)} bytes")
    return key


def parse_target(url: str) -> tuple[str, int]:
    """``[udp:|udpout:]HOST:PORT`` → (host, port)."""
    text = url
    for prefix in ("udpout:", "udp:", "udpout://", "udp://"):
        if text.startswith(prefix):
            text = text[len(prefix):].lstrip("/")
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"not a UDP target [udp:]HOST:PORT: {url!r}")
    return host, int(port)


class _S(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    pass


class SimCfg(_S):
    physics_rate_hz: Annotated[float, msgspec.Meta(ge=500, le=5000)] = 500.0
    initial_pos_enu_m: Vec3 | None = None   # None: the world's [start] pos_enu_m, else the origin
    initial_yaw_enu_rad: float | None = None  # None: the world's [start] yaw_enu_rad, else 0
    initial_size_m: float = 0.414
    servo_board: Literal["none", "auto", "simavr", "shared-lib"] = "auto"  # auto: simavr where installed
    profile: str = "realistic"     # plant profile: realistic | ideal | a profile TOML (sim/profile.py)
    status_period_s: Pos = 0.2
    seed: int = 1
    # Geodetic origin of the local frame (PX4 SITL's default home), for GLOBAL_POSITION_INT/HOME.
    origin_lat_deg: float = 47.397742
    origin_lon_deg: float = 8.545594
    origin_alt_m: float = 488.0


def _default_onboard_streams() -> dict[str, float]:
    # PX4's MAV_MODE onboard defaults (mavlink_main.cpp) for the state: a companion that needs
    # more asks with MAV_CMD_SET_MESSAGE_INTERVAL (the onboard service asks ODOMETRY at 100 Hz).
    return {"ODOMETRY": 30.0, "LOCAL_POSITION_NED": 30.0, "ATTITUDE_QUATERNION": 50.0,
            "HIGHRES_IMU": 50.0, "SYS_STATUS": 2.0, "BATTERY_STATUS": 2.0, "EXTENDED_SYS_STATE": 5.0,
            "ACTUATOR_OUTPUT_STATUS": 10.0, "HOME_POSITION": 0.5, "NAMED_VALUE_INT": 1.0}


def _default_gcs_streams() -> dict[str, float]:
    return {"LOCAL_POSITION_NED": 30.0, "ATTITUDE_QUATERNION": 30.0, "GLOBAL_POSITION_INT": 10.0,
            "SYS_STATUS": 2.0, "BATTERY_STATUS": 2.0, "EXTENDED_SYS_STATE": 5.0,
            "ACTUATOR_OUTPUT_STATUS": 10.0, "HOME_POSITION": 0.5, "NAMED_VALUE_INT": 1.0}


def _check_streams(streams: dict[str, float], where: str) -> None:
    for name, hz in streams.items():
        if name not in STREAMABLE:
            raise ValueError(f"{where}: unknown stream {name!r} (known: {', '.join(sorted(STREAMABLE))})")
        if not (math.isfinite(hz) and 0 <= hz <= 1000):
            raise ValueError(f"{where}.{name}: rate must be in [0, 1000] Hz, got {hz!r}")


class MavlinkCfg(_S):
    system_id: Annotated[int, msgspec.Meta(ge=1, le=255)] = 1
    component_id: Annotated[int, msgspec.Meta(ge=1, le=255)] = 1
    onboard_target: str = "127.0.0.1:14540"   # PX4 SITL: onboard/offboard API
    gcs_target: str = "127.0.0.1:14550"       # PX4 SITL: ground station
    bind_host: str = "127.0.0.1"
    onboard_bind_port: Port = 0               # 0: an ephemeral port (reported in the status file)
    gcs_bind_port: Port = 0
    # > 0: the onboard link is a pty shaped to this baud rate (sim/autopilot/uart.py), not UDP
    onboard_serial_baud: Annotated[int, msgspec.Meta(ge=0, le=12_000_000)] = 0
    onboard_serial_tx_buffer_bytes: Annotated[int, msgspec.Meta(ge=280, le=1_048_576)] = 4096
    onboard_serial_link: str = ""             # symlink to the pty (the service's serial URL path)
    onboard_streams: dict[str, float] = msgspec.field(default_factory=_default_onboard_streams)
    gcs_streams: dict[str, float] = msgspec.field(default_factory=_default_gcs_streams)

    def __post_init__(self):
        _check_streams(self.onboard_streams, "mavlink.onboard_streams")
        _check_streams(self.gcs_streams, "mavlink.gcs_streams")
        parse_target(self.onboard_target)
        parse_target(self.gcs_target)


class UnsignedRule(_S):
    """Unsigned messages accepted from ``sysid`` while signing is on (MAVSDK cannot sign)."""

    sysid: Annotated[int, msgspec.Meta(ge=1, le=255)]
    allow: list[str]

    def __post_init__(self):
        bad = sorted(set(self.allow) - UNSIGNED_ALLOWABLE)
        if bad:
            raise ValueError(f"signing.allow_unsigned.allow: unknown {bad} (known: {sorted(UNSIGNED_ALLOWABLE)})")


def _default_unsigned_rules() -> list[UnsignedRule]:
    return [UnsignedRule(sysid=245, allow=["kill", "land", "disarm", "heartbeat"])]


class SigningCfg(_S):
    enabled: bool = False
    key_hex: str = ""          # 32 bytes as 64 hex digits; never logged
    allow_unsigned: list[UnsignedRule] = msgspec.field(default_factory=_default_unsigned_rules)

    def __post_init__(self):
        if self.enabled:
            key_from_hex(self.key_hex)

    def key(self) -> bytes | None:
        return key_from_hex(self.key_hex) if self.enabled else None


class OffboardCfg(_S):
    # No setpoint for this long: failsafe. The boot value of the profile's parameter (PX4
    # COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT); None: the firmware default (1.0 s, 3.0 s).
    loss_timeout_s: Pos | None = None
    hold_time_s: NonNeg = 2.0   # failsafe holds position this long, then lands
    resume_when_streaming: bool = True   # setpoints back during the hold: OFFBOARD again


class ControlGains(_S):
    pos_kp_1_s2: Pos = 2.0
    vel_kd_1_s: Pos = 2.8
    pos_ki_1_s3: NonNeg = 0.5
    max_tilt_rad: Pos = 0.5
    max_speed_m_s: Pos = 1.5
    att_kp_1_s: Pos = 7.0
    max_rate_rad_s: Pos = 5.0
    rate_kp_1_s: Pos = 16.0
    rate_ki_1_s2: NonNeg = 8.0


class AutopilotCfg(_S):
    profile: Literal["px4-1.13", "px4-1.15", "ardupilot-4.5"] = "px4-1.13"   # sim/autopilot/profiles.py
    mixer: Literal["airframe", "passthrough"] = "airframe"   # PX4 1.13 group-0 mixer (sim/autopilot/mixer.py)
    takeoff_altitude_m: Pos = 1.0        # NAV_TAKEOFF without an altitude (PX4 MIS_TAKEOFF_ALT)
    climb_speed_m_s: Pos = 0.8
    land_speed_m_s: Pos = 0.5
    idle_thrust_n: NonNeg = 0.15         # per motor, armed on the ground
    land_detect_s: Pos = 0.3             # on the ground this long with low thrust: landed
    auto_disarm_land_s: NonNeg = 1.0     # disarm this long after landing (PX4 COM_DISARM_LAND)
    auto_disarm_preflight_s: NonNeg = 10.0  # armed but never took off (PX4 COM_DISARM_PRFLT)
    low_battery_land: bool = True        # land when the usable capacity is spent
    # collective thrust at normalised thrust 1 (SET_ATTITUDE_TARGET): the companion's convention
    # T / (4 x 6.5 N), the per-motor limit of the paper (docs/sim.md)
    thrust_norm_full_scale_n: Pos = 26.0
    gains: ControlGains = msgspec.field(default_factory=ControlGains)


class EvCfg(_S):
    """``[estimate.ev]``: the autopilot's IMU + external-vision fusion (sim/mocap/ev_fusion.py)."""

    # The vision delay; None: the profile's parameter (EKF2_EV_DELAY, ArduPilot VISO_DELAY_MS), as the firmware
    ev_delay_s: Annotated[float, msgspec.Meta(ge=0, le=0.3)] | None = None
    imu_rate_hz: Annotated[float, msgspec.Meta(ge=50, le=5000)] = 250.0   # filter prediction rate (≤ physics)
    ev_timeout_s: Pos = 0.2            # no vision sample this long: not aiding (dead reckoning)
    no_aid_timeout_s: Pos = 5.0        # dead reckoning this long: local position invalid (EKF2_NOAID_TOUT)
    pos_bandwidth_rad_s: Pos = 8.0     # observer bandwidth of the position/velocity correction
    att_bandwidth_rad_s: Pos = 4.0
    gyro_bias_gain: NonNeg = 0.5
    gyro_noise_rad_s_rt_hz: NonNeg = 0.0003     # ICM-42688-class IMU (Kakute H7)
    acc_noise_m_s2_rt_hz: NonNeg = 0.002
    gyro_bias_rad_s: NonNeg = 0.005             # per-axis turn-on bias, 1 sigma
    acc_bias_m_s2: NonNeg = 0.05
    baro_noise_m: NonNeg = 0.05
    baro_drift_m_rt_s: NonNeg = 0.01
    baro_gain_1_s: Pos = 1.0
    mag_yaw_error_rad: NonNeg = math.radians(3.0)   # heading at power-on, before vision sets it


class EstimateCfg(_S):
    """The autopilot's state estimate. ``source = "ev"``: its own fusion of the vision odometry
    it receives with its simulated IMU (no truth); ``"truth"``: truth delayed by ``latency_s`` plus
    mocap-like noise (a sim used on its own, e.g. by a ground station or a MAVSDK script)."""

    source: Literal["ev", "truth"] = "ev"
    ev: EvCfg = msgspec.field(default_factory=EvCfg)

    pos_noise_m: NonNeg = 0.001
    att_noise_rad: NonNeg = math.radians(0.5)
    vel_noise_m_s: NonNeg = 0.01
    rate_noise_rad_s: NonNeg = 0.005
    acc_noise_m_s2: NonNeg = 0.05
    latency_s: Annotated[float, msgspec.Meta(ge=0, le=0.5)] = 0.005


FaultKind = Literal["packet_loss", "packet_delay", "packet_reorder", "link_down", "estimate_dropout", "motor_loss",
                    "servo_stuck", "mocap_dropout", "mocap_freeze"]


class FaultCfg(_S):
    """One timed fault, active over [start_s, start_s + duration_s) of sim time."""

    kind: FaultKind
    start_s: NonNeg
    duration_s: Pos = 1e9
    link: Literal["onboard", "gcs", "both"] = "both"
    direction: Literal["rx", "tx", "both"] = "both"
    probability: Prob = 0.0        # packet_loss: drop probability per packet
    delay_s: NonNeg = 0.0          # packet_delay: fixed delay; packet_reorder: random delay in [0, delay_s]
    motor_index: Annotated[int, msgspec.Meta(ge=0, le=3)] = 0
    thrust_lost_fraction: Prob = 0.0   # motor_loss

    def __post_init__(self):
        need = {"packet_loss": ("probability", self.probability), "packet_delay": ("delay_s", self.delay_s),
                "packet_reorder": ("delay_s", self.delay_s),
                "motor_loss": ("thrust_lost_fraction", self.thrust_lost_fraction)}.get(self.kind)
        if need is not None and need[1] <= 0:
            raise ValueError(f"faults: kind {self.kind!r} needs {need[0]} > 0")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


class WorldRef(_S):
    """The world around the vehicle (sim/world.py): gaps, holes, objects."""

    file: str = ""                    # world TOML path, or a name in sim/worlds/; "" = empty world
    crash_on_collision: bool = True   # a collision (wall, frame, hard or tilted landing) kills the motors


class SimVehicleConfig(_S):
    schema_version: int
    sim: SimCfg = msgspec.field(default_factory=SimCfg)
    mavlink: MavlinkCfg = msgspec.field(default_factory=MavlinkCfg)
    signing: SigningCfg = msgspec.field(default_factory=SigningCfg)
    offboard: OffboardCfg = msgspec.field(default_factory=OffboardCfg)
    autopilot: AutopilotCfg = msgspec.field(default_factory=AutopilotCfg)
    estimate: EstimateCfg = msgspec.field(default_factory=EstimateCfg)
    battery: BatteryConfig = msgspec.field(default_factory=BatteryConfig)
    world: WorldRef = msgspec.field(default_factory=WorldRef)
    mocap: MocapServerCfg = msgspec.field(default_factory=MocapServerCfg)
    faults: list[FaultCfg] = []
    params: dict[str, float] = {}    # boot values of the profile's parameters (names checked at start)


def config_from_dict(raw: dict, source: str = "<dict>") -> SimVehicleConfig:
    version = raw.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ConfigError(f"{source}: schema_version {version!r} is not supported (expected {SCHEMA_VERSION})")
    try:
        return msgspec.convert(raw, SimVehicleConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_config(path: str | Path | None) -> SimVehicleConfig:
    """Load a sim vehicle TOML file (None: all defaults)."""
    if path is None:
        return config_from_dict({"schema_version": SCHEMA_VERSION}, "<defaults>")
    path = Path(path)
    raw = read_toml(path)  # ConfigError naming the file when unreadable or not TOML
    return config_from_dict(raw, str(path))


def load_faults(path: str | Path) -> list[FaultCfg]:
    """A ``--faults FILE.toml`` with ``[[faults]]`` tables (same schema as the config section)."""
    path = Path(path)
    raw = read_toml(path)  # ConfigError naming the file when unreadable or not TOML
    try:
        return msgspec.convert(raw.get("faults", []), list[FaultCfg])
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{path}: faults: {exc}") from None
