"""Plant profiles: which physics the simulator flies (``--profile realistic|ideal``).

- ``ideal``: the sim's own physics (:mod:`sim.physics`) with the realism switched off: the
  nominal truth, one first-order thrust lag, no quantisation, no battery sag, no aerodynamics
  beyond the linear drag the controllers assume (sim/profiles/ideal.toml), and no sensing or
  command delay in the closed loop: for unit tests of the controllers and the mission logic.
- ``realistic`` (the default for benchmarks, the HIL vehicle and ``make demo``): the same
  physics with per-seed truth, rotor speed states, aerodynamics, battery sag, sensing and timing
  (:mod:`sim.sensing`), every value with its source in sim/profiles/realistic.toml.
Both fly the vehicle of sim/truth_vehicle.toml; neither imports onboard.model.

A profile is a versioned TOML file loaded into frozen msgspec Structs (units in the names).
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from onboard.errors import ConfigError
from onboard.interface.missionfile import read_toml
from sim.truth_vehicle import BodyCfg, RotorCfg, TruthVehicle, load_truth_vehicle

SCHEMA_VERSION = 1
PROFILE_DIR = Path(__file__).with_name("profiles")
PROFILE_NAMES = ("realistic", "ideal")
DEFAULT_PROFILE = "realistic"

Pos = Annotated[float, msgspec.Meta(gt=0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0)]
Frac = Annotated[float, msgspec.Meta(ge=0, lt=1)]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]


class _S(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    pass


class UncertaintyCfg(_S):
    """How far the truth of one seed lies from the nominal values (seed 0..N draws); none by default."""

    mass_sigma_frac: Frac = 0.0
    mass_bound_frac: Frac = 0.0
    inertia_bound_frac: Frac = 0.0
    cog_sigma_m: NonNeg = 0.0
    cog_bound_m: NonNeg = 0.0
    motor_tilt_sigma_deg: NonNeg = 0.0
    motor_tilt_bound_deg: NonNeg = 0.0
    motor_position_bound_m: NonNeg = 0.0
    k_t_spread_frac: Frac = 0.0


class RigidBodyCfg(_S):
    # the -dJ/dt w torque while the size changes (real, and left out of the controllers' model)
    inertia_rate_torque: bool = False


class AeroCfg(_S):
    """Aerodynamics beyond the rotors' thrust; all off by default (the ideal profile)."""

    rotor_drag_k_d_kg_rad: NonNeg = 0.0
    induced_inflow_k_z_kg_rad: NonNeg = 0.0
    translational_lift_k_h_kg_m: NonNeg = 0.0
    flapping_k_flap_kg_m_rad: float = 0.0     # signed: RotorPy's -k_flap Ω (v × e_z); < 0 pitches away from the airspeed (realistic.toml)
    frame_drag_c_d_n_s2_m2: Vec3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    linear_drag_n_s_per_m: Vec3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])   # body FLU, f = -D v_B
    thrust_loss_at_s_frac: Frac = 0.0
    ground_effect: bool = False


class BatteryCfg(_S):
    enabled: bool = False
    initial_soc: Annotated[float, msgspec.Meta(gt=0, le=1)] = 1.0


class SensingCfg(_S):
    mocap_rate_hz: Annotated[float, msgspec.Meta(ge=50, le=1000)] = 120.0
    mocap_latency_s: NonNeg = 0.006
    mocap_pos_noise_m: NonNeg = 0.0003
    mocap_att_noise_rad: NonNeg = 0.0017
    velocity_filter_hz: Pos = 25.0
    gyro_noise_rad_s: NonNeg = 0.005
    gyro_bias_initial_rad_s: NonNeg = 0.005
    gyro_bias_walk_rad_s_sqrt_s: NonNeg = 0.0005
    gyro_latency_s: NonNeg = 0.002
    size_report_rate_hz: Pos = 50.0
    size_latency_s: NonNeg = 0.010
    size_resolution_m: NonNeg = 0.0002


class TimingCfg(_S):
    compute_delay_s: NonNeg = 0.006
    link_delay_s: NonNeg = 0.012


class PlantProfile(_S):
    name: str = "ideal"
    kind: Literal["ideal", "realistic"] = "ideal"
    schema_version: int = SCHEMA_VERSION
    # the sim's vehicle description (sim/truth_vehicle.toml), with this profile's overrides
    body: BodyCfg = msgspec.field(default_factory=lambda: load_truth_vehicle().body)
    uncertainty: UncertaintyCfg = msgspec.field(default_factory=UncertaintyCfg)
    rotor: RotorCfg = msgspec.field(default_factory=lambda: load_truth_vehicle().rotor)
    rigid_body: RigidBodyCfg = msgspec.field(default_factory=RigidBodyCfg)
    aero: AeroCfg = msgspec.field(default_factory=AeroCfg)
    battery: BatteryCfg = msgspec.field(default_factory=BatteryCfg)
    sensing: SensingCfg = msgspec.field(default_factory=SensingCfg)
    timing: TimingCfg = msgspec.field(default_factory=TimingCfg)

    def __post_init__(self):
        if self.schema_version != SCHEMA_VERSION:
            raise ValueError(f"schema_version {self.schema_version} is not supported (expected {SCHEMA_VERSION})")
        self.vehicle()   # the description's own checks

    def vehicle(self) -> TruthVehicle:
        """The true vehicle this profile flies (the description with the profile's overrides)."""
        return TruthVehicle(SCHEMA_VERSION, "ring-rotor", self.body, self.rotor)

    @property
    def realistic(self) -> bool:
        return self.kind == "realistic"

    def nominal_delay_s(self) -> float:
        """Mean sensor-to-actuator delay of the closed loop: mocap latency, the mean age of the
        last mocap sample, the mean wait for the next 100 Hz control step, compute and link."""
        s, t = self.sensing, self.timing
        return s.mocap_latency_s + 0.5 / s.mocap_rate_hz + 0.005 + t.compute_delay_s + t.link_delay_s

    def summary(self) -> dict:
        """What every output reports about the plant."""
        out = {"name": self.name, "kind": self.kind}
        if self.realistic:
            out["sensor_to_actuator_delay_ms"] = round(1e3 * self.nominal_delay_s(), 1)
        return out


def load_profile(name_or_path: str | Path | None = None) -> PlantProfile:
    """A profile by name (sim/profiles/NAME.toml) or by path; None = the default (realistic).

    The profile's ``[body]`` and ``[rotor]`` tables override single fields of the sim's vehicle
    description (sim/truth_vehicle.toml, or the file named by ``vehicle_file``, relative to the
    profile); every other section is the profile's own."""
    key = DEFAULT_PROFILE if name_or_path is None else str(name_or_path)
    path = PROFILE_DIR / f"{key}.toml" if key in PROFILE_NAMES else Path(key)
    if not path.is_file():
        raise ConfigError(f"plant profile {key!r}: no such profile (known: {', '.join(PROFILE_NAMES)}) or file")
    return _load_profile(str(path.resolve()))


@lru_cache(maxsize=16)
def _load_profile(path_str: str) -> PlantProfile:
    path = Path(path_str)
    raw = read_toml(path)
    vehicle_file = raw.pop("vehicle_file", None)
    vehicle = load_truth_vehicle(path.parent / vehicle_file if vehicle_file else None)
    for section in ("body", "rotor"):
        overrides = raw.get(section, {})
        if not isinstance(overrides, dict):
            raise ConfigError(f"{path}: [{section}] must be a table")
        raw[section] = {**msgspec.to_builtins(getattr(vehicle, section)), **overrides}
    try:
        return msgspec.convert(raw, PlantProfile)
    except (msgspec.ValidationError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}") from None


def add_profile_argument(p, default: str | None = DEFAULT_PROFILE) -> None:
    shown = default or "the config's, realistic unless set"
    p.add_argument("--profile", default=default, metavar="realistic|ideal|FILE",
                   help=f"plant profile (default {shown}): realistic physics, sensing and delay, "
                        "or the ideal plant (the sim's physics with the realism off)")


def make_plant(profile: PlantProfile | None = None, seed: int | None = 0, config=None, size_source=None,
               initial_size_m: float | None = None, initial_pos_enu_m=(0.0, 0.0, 0.0), voltage_source=None):
    """The truth plant of ``profile`` (default: ideal): :class:`sim.physics.RealisticPlant`, the
    sim's own physics with the profile's realism; the realistic truth is drawn by ``seed``."""
    from sim.physics import RealisticPlant

    profile = profile if profile is not None else load_profile("ideal")
    if not isinstance(profile, PlantProfile):
        raise TypeError(f"make_plant(profile, seed, ...) takes a PlantProfile, not {type(profile).__name__}: "
                        "the plant flies the sim's own vehicle, not the controller's model")
    return RealisticPlant(profile, seed, config, size_source, initial_size_m, initial_pos_enu_m, voltage_source)
