"""Typed, validated configuration of the onboard service (TOML, versioned): ONE object,
:class:`ServiceConfig`, from which the service builds everything it runs.

See config/onboard.example.toml for a documented example. Unknown keys and wrong types are
errors that name the file and the field.

Facts that several parts need are resolved here, once, so that no part reads a second copy:

- the control period: ``[control].rate_hz`` → ``cfg.nmpc.control_period_s`` (the NMPC's
  warm-start shift) and ``cfg.control.period_s`` (the loop, the LQR's discretisation); an
  ``[nmpc] control_period_s`` that disagrees with ``rate_hz`` is refused;
- the servo model: ``[control].servo_sigma_s`` / ``servo_max_rate_m_s`` (defaults:
  onboard/servo/model.py) → the NMPC's size prediction AND ``cfg.executor.servo`` (the mission
  planner, the grasp's contact detector); ``[executor]`` has no ``servo`` key;
- the NMPC's horizon (``cfg.nmpc.horizon_steps``, ``dt_s``) is the executor's reference window;
- the solver cache: ``[control].solver_cache_dir`` → ``cfg.nmpc.cache_dir``.

Adding a section (e.g. ``[mocap]``):

1. write ``class MocapSection(_S)`` here (or in the owning package, imported here) with a default
   for every field, units in the names, ``PosFloat`` / ``Literal`` / ``msgspec.Meta`` for bounds;
2. add ``mocap: MocapSection = MocapSection()`` to :class:`ServiceConfig` (a missing table then
   means "all defaults"; unknown keys are errors for free);
3. cross-field checks (between sections) go into :func:`_check_and_resolve`, raising
   :class:`ConfigError` with ``source`` and the dotted key;
4. document the keys in config/onboard.example.toml; ``tests/service/test_service_config.py``
   loads that example, so a typo there fails a test.

Sections that are frozen dataclasses of their own package (``NmpcConfig``, ``ExecutorConfig``)
work the same way; :func:`_reject_unknown` gives them the unknown-key check msgspec only applies
to Structs.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from onboard.control.nmpc.config import NmpcConfig
from onboard.errors import ConfigError
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.missionfile import load_limits, read_toml
from onboard.missions.config import ExecutorConfig
from onboard.missions.planning import ServoPlanModel
from onboard.servo.model import SERVO_MODEL
from onboard.mocap.config import MocapSection

SCHEMA_VERSION = 1
PosFloat = Annotated[float, msgspec.Meta(gt=0)]


class _S(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    pass


class MavlinkSection(_S):
    """The service's own MAVLink settings; every other key of ``[mavlink]`` is the link's
    (:class:`onboard.mavlink.config.MavlinkLinkConfig`: url, baud, ids, timeouts, retries)."""

    offboard_mode: Literal["motors", "rates"] = "motors"
    # PX4 <= 1.13: the mixer loaded for SET_ACTUATOR_CONTROL_TARGET group 0 (not readable over
    # MAVLink): "passthrough" once the pass-through mixer of docs/operations.md is on the SD card.
    px4_mixer: Literal["airframe", "passthrough"] = "airframe"
    connect_timeout_s: PosFloat = 10.0           # wait this long for the autopilot at start
    state_timeout_s: PosFloat = 0.1              # no state estimate for this long = state dropout
    signing_key_file: str | None = None          # file holding 64 hex chars; never logged
    allow_insecure: bool = False                 # true: a UDP url off loopback without signing is allowed
    # Message rates asked of the autopilot at start (MAV_CMD_SET_MESSAGE_INTERVAL): a PX4 companion
    # link sends ODOMETRY at 30 Hz unless asked; the loop steps on each state. {} asks nothing.
    request_rates_hz: dict[str, float] = msgspec.field(default_factory=lambda: {"ODOMETRY": 100.0})

    def __post_init__(self):
        from onboard.mavlink.streams import check_rates

        try:
            check_rates(self.request_rates_hz)
        except ValueError as exc:
            raise msgspec.ValidationError(str(exc)) from None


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
    rate_hz: PosFloat = 100.0                   # the control period (1 / rate_hz) of the loop and the NMPC
    stage_params: Literal["morph_aware", "frozen"] = "morph_aware"
    servo_sigma_s: PosFloat = SERVO_MODEL.sigma_s            # servo time constant: NMPC prediction, planner, contact
    servo_max_rate_m_s: PosFloat | None = SERVO_MODEL.max_rate_m_s  # servo size rate limit; None: unlimited
    solver_cache_dir: str | None = None         # default ~/.cache/ringrotor/nmpc
    delay_compensation: bool = True             # predict the state to when the command acts (onboard/control/delay.py)
    actuation_delay_s: Annotated[float, msgspec.Meta(ge=0, le=0.05)] = 0.0  # command sent → it acts (autopilot, ESCs)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def servo_plan_model(self) -> ServoPlanModel:
        """The servo model every onboard part uses (planner, contact detector, NMPC prediction)."""
        rate = self.servo_max_rate_m_s if self.servo_max_rate_m_s is not None else math.inf
        return ServoPlanModel(sigma_s=self.servo_sigma_s, max_rate_m_s=rate)


class MissionSection(_S):
    autostart: Literal["none", "builtin"] = "none"   # "builtin": fly the built-in sequence at start
    telemetry_rate_hz: PosFloat = 20.0
    gs_loss_timeout_s: PosFloat = 3.0           # no ground-station heartbeat: finish segment, hold
    low_battery_frac: float = 0.15              # land below this remaining fraction
    state_dropout_land_s: PosFloat = 1.0        # state estimate lost longer than this: land (shorter: hold)


class ServiceSection(_S):
    """The process (onboard/service/realtime.py): applied where the system permits; what was
    granted is logged at start, in the status file and in ``check``."""

    cpu_affinity: list[Annotated[int, msgspec.Meta(ge=0)]] | None = None   # CPUs to run on; None: any
    sched_policy: Literal["other", "batch", "idle", "fifo", "rr"] = "other"
    sched_priority: Annotated[int, msgspec.Meta(ge=0, le=99)] = 0          # 1-99 for fifo / rr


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
    service: ServiceSection = ServiceSection()
    faults: FaultSection = FaultSection()
    limits: VehicleLimits = VehicleLimits()     # [limits], [geofence]: the ground station's keys and loader
    geofence: Geofence = Geofence()             #   (onboard.interface.missionfile.load_limits)
    nmpc: NmpcConfig = NmpcConfig()             # onboard/control/nmpc/config.py (docs/nmpc.md)
    executor: ExecutorConfig = ExecutorConfig()  # onboard/missions/config.py
    mocap: MocapSection = MocapSection()        # motion capture → ODOMETRY (onboard/mocap/config.py)
    zenoh: dict[str, Any] | None = None        # onboard.comms.config.ZenohConfig; None = no Zenoh


def load_service_config(path: str | Path) -> ServiceConfig:
    path = Path(path)
    raw = read_toml(path)  # ConfigError naming the file when unreadable or not TOML
    return service_config_from_dict(raw, str(path))


def service_config_from_dict(raw: dict, source: str = "<dict>") -> ServiceConfig:
    if raw.get("schema_version") != SCHEMA_VERSION:
        raise ConfigError(f"{source}: schema_version {raw.get('schema_version')!r} is not supported "
                          f"(expected {SCHEMA_VERSION})")
    for key, cls, derived in (("nmpc", NmpcConfig, None), ("executor", ExecutorConfig, _EXECUTOR_DERIVED)):
        table = raw.get(key, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: [{key}] must be a table")
        _reject_unknown(table, cls, key, source, derived)
    for old in ("geofence_min_enu_m", "geofence_max_enu_m"):
        if isinstance(raw.get("mission"), dict) and old in raw["mission"]:
            raise ConfigError(f"{source}: mission.{old} has moved to [geofence] {old.removeprefix('geofence_')} "
                              "(the keys the ground station's mission check reads too)")
    limits, geofence = load_limits(raw, source)   # the ground station's loader: same keys, same checks
    try:
        cfg = msgspec.convert({k: v for k, v in raw.items() if k not in ("limits", "geofence")}, ServiceConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from exc
    cfg = msgspec.structs.replace(cfg, limits=limits, geofence=geofence)
    mavlink_service(cfg, source)  # validates both halves of [mavlink]
    if cfg.zenoh is not None:
        from onboard.comms.config import zenoh_config_from_table

        zenoh_config_from_table(cfg.zenoh, f"{source}: zenoh")
    return _check_and_resolve(cfg, raw, source)


# Keys of the dataclass sections that the service derives from another section (never set twice;
# nmpc.control_period_s may be given when it equals 1 / control.rate_hz).
_NMPC_DERIVED = {"control_period_s": "set [control].rate_hz (the NMPC runs at the loop's period)"}
_EXECUTOR_DERIVED = {"servo": "set [control].servo_sigma_s / servo_max_rate_m_s (one servo model for all)"}


def _check_and_resolve(cfg: ServiceConfig, raw: dict, source: str) -> ServiceConfig:
    """Cross-section checks, then the derived facts written into their one place."""
    svc = cfg.service
    if (svc.sched_policy in ("fifo", "rr")) != (svc.sched_priority > 0):
        raise ConfigError(f"{source}: service.sched_priority must be 1-99 with sched_policy fifo/rr and 0 otherwise")
    if svc.cpu_affinity is not None and not svc.cpu_affinity:
        raise ConfigError(f"{source}: service.cpu_affinity must name at least one CPU (or be left out)")
    if not 0.0 <= cfg.mission.low_battery_frac < 1.0:
        raise ConfigError(f"{source}: mission.low_battery_frac must be in [0, 1)")
    ctl = cfg.control
    nmpc_raw = raw.get("nmpc", {})
    if "control_period_s" in nmpc_raw and not math.isclose(float(nmpc_raw["control_period_s"]), ctl.period_s,
                                                            rel_tol=1e-9):
        raise ConfigError(f"{source}: nmpc.control_period_s {nmpc_raw['control_period_s']!r} s disagrees with "
                          f"control.rate_hz {ctl.rate_hz:g} (period {ctl.period_s:g} s); "
                          f"{_NMPC_DERIVED['control_period_s']}")
    cache_dir = cfg.nmpc.cache_dir
    if ctl.solver_cache_dir is not None:
        if cache_dir is not None and Path(cache_dir).expanduser() != Path(ctl.solver_cache_dir).expanduser():
            raise ConfigError(f"{source}: nmpc.cache_dir {cache_dir!r} and control.solver_cache_dir "
                              f"{ctl.solver_cache_dir!r} disagree; set one")
        cache_dir = ctl.solver_cache_dir
    try:
        nmpc = cfg.nmpc.replace(control_period_s=ctl.period_s, cache_dir=cache_dir)
    except ConfigError as exc:   # e.g. a period longer than the NMPC's shooting interval
        raise ConfigError(f"{source}: control.rate_hz {ctl.rate_hz:g}: {exc}") from None
    executor = dataclasses.replace(cfg.executor, servo=ctl.servo_plan_model())
    return msgspec.structs.replace(cfg, nmpc=nmpc, executor=executor)


def _reject_unknown(table: dict, cls, where: str, source: str, derived: dict[str, str] | None = None) -> None:
    """msgspec ignores unknown keys of dataclasses: refuse them here, nested tables included."""
    hints = typing.get_type_hints(cls)
    for key, value in table.items():
        if derived and key in derived:
            raise ConfigError(f"{source}: {where}.{key} is not set here: {derived[key]}")
        if key not in hints:
            known = ", ".join(sorted(set(hints) - set(derived or ())))
            raise ConfigError(f"{source}: unknown key {where}.{key} (known: {known})")
        if isinstance(value, dict) and dataclasses.is_dataclass(hints[key]):
            _reject_unknown(value, hints[key], f"{where}.{key}", source)


def mission_limits(cfg: ServiceConfig) -> tuple[VehicleLimits, Geofence]:
    """What the vehicle validates missions against: ``[limits]`` with the vehicle's facts from its
    model (the executor's ``limits_from_model``) and ``[geofence]``. The ground station's
    ``mission check --config VEHICLE.toml`` uses exactly this."""
    from onboard.model import VehicleModel

    model = VehicleModel.from_toml(cfg.vehicle_model) if cfg.vehicle_model else VehicleModel.default()
    from onboard.missions.planning import limits_from_model

    return limits_from_model(model, cfg.limits, cfg.executor.servo), cfg.geofence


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
