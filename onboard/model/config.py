"""Typed, validated vehicle-model configuration (onboard/model/vehicle.toml)."""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import msgspec

from onboard.errors import ConfigError
from onboard.interface.missionfile import read_toml

SCHEMA_VERSION = 1
DEFAULT_PATH = Path(__file__).with_name("vehicle.toml")

Pos = Annotated[float, msgspec.Meta(gt=0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0)]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]


class _S(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    pass


class SizeCfg(_S):
    min_m: Pos
    max_m: Pos


class MassCfg(_S):
    total_kg: Pos


class ModuleCfg(_S):
    square_side_m: Pos
    rim_width_m: Pos
    thickness_m: Pos
    z_m: float


class MotorCfg(_S):
    mass_kg: Pos
    radius_m: Pos
    height_m: Pos
    inset_m: NonNeg
    z_m: float
    spin_ccw: Annotated[list[bool], msgspec.Meta(min_length=4, max_length=4)]
    prop_radius_m: Pos = 0.0508    # GEMFAN 4023: 4 inch diameter; the disc sits under the motor

    @property
    def prop_z_m(self) -> float:
        """Body z of the prop disc: under the motor, which hangs under its module."""
        return self.z_m - self.height_m / 2 - 0.005


class RotorCfg(_S):
    k_t_n_per_rpm2: Pos
    k_c_nm_per_rpm2: Pos
    thrust_min_n: NonNeg
    thrust_max_n: Pos
    max_total_thrust_n: Pos
    time_constant_s: Pos
    drag_coeff_n_s_per_m: Vec3


class MountedCfg(_S):
    name: str
    mass_kg: Pos
    dims_m: Vec3
    module: Annotated[int, msgspec.Meta(ge=1, le=4)]
    inset_x_m: NonNeg
    inset_y_m: NonNeg
    z_m: float
    rim: Literal["x", "y"] = "x"  # "x": on the strip along the front/rear edge; "y": along a side edge


class VehicleConfig(_S):
    schema_version: int
    size: SizeCfg
    mass: MassCfg
    module: ModuleCfg
    motor: MotorCfg
    rotor: RotorCfg
    mounted_parts: list[MountedCfg]

    def mounted(self) -> dict[str, MountedCfg]:
        return {p.name: p for p in self.mounted_parts}


def load_vehicle_config(path: str | Path | None = None) -> VehicleConfig:
    """Load and validate a vehicle TOML file; errors name the file and the field."""
    path = Path(path) if path is not None else DEFAULT_PATH
    raw = read_toml(path)  # ConfigError naming the file when unreadable or not TOML
    return vehicle_config_from_dict(raw, source=str(path))


def vehicle_config_from_dict(raw: dict, source: str = "<dict>") -> VehicleConfig:
    version = raw.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ConfigError(f"{source}: schema_version {version!r} is not supported (expected {SCHEMA_VERSION})")
    try:
        cfg = msgspec.convert(raw, VehicleConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from exc
    if not cfg.size.min_m < cfg.size.max_m:
        raise ConfigError(f"{source}: size.min_m must be below size.max_m")
    if cfg.module.rim_width_m >= cfg.module.square_side_m:
        raise ConfigError(f"{source}: module.rim_width_m must be below module.square_side_m")
    if len(cfg.mounted()) != len(cfg.mounted_parts):
        raise ConfigError(f"{source}: mounted_parts names must be unique")
    if cfg.motor.inset_m < cfg.motor.prop_radius_m - 1e-9:
        raise ConfigError(f"{source}: motor.inset_m ({cfg.motor.inset_m} m) below motor.prop_radius_m "
                          f"({cfg.motor.prop_radius_m} m): the props would stick out of the ring's square")
    if 2 * cfg.module.square_side_m > cfg.size.min_m + 1e-9:
        raise ConfigError(f"{source}: two modules ({2 * cfg.module.square_side_m} m) do not fit in the S size")
    return cfg
