"""Plant profiles: which physics the simulator flies (``--profile realistic|ideal``).

- ``ideal``: today's plant (:class:`sim.plant.Plant`), which integrates the controller's own
  model (onboard/model): for unit tests of the controllers and the mission logic.
- ``realistic`` (the default for benchmarks, the HIL vehicle and ``make demo``): the plant's own
  physics (:mod:`sim.physics`), sensing and timing (:mod:`sim.sensing`), with every value and
  its source in sim/profiles/realistic.toml. It does not import onboard.model.

A profile is a versioned TOML file loaded into frozen msgspec Structs (units in the names).
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import msgspec

from onboard.errors import ConfigError
from onboard.interface.missionfile import read_toml

SCHEMA_VERSION = 1
PROFILE_DIR = Path(__file__).with_name("profiles")
PROFILE_NAMES = ("realistic", "ideal")
DEFAULT_PROFILE = "realistic"

Pos = Annotated[float, msgspec.Meta(gt=0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0)]
Frac = Annotated[float, msgspec.Meta(ge=0, lt=1)]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]
Vec6 = Annotated[list[float], msgspec.Meta(min_length=6, max_length=6)]


class _S(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    pass


class BodyCfg(_S):
    """Nominal mass properties and geometry of the truth (before the per-seed draw)."""

    mass_kg: Pos = 1.665
    # [j_xx, j_yy, j_zz, j_xy, j_xz, j_yz] about the COG, body FLU
    inertia_l_kg_m2: Vec6 = msgspec.field(default_factory=lambda: [0.0380, 0.0459, 0.0823, 0.0, 0.0, 0.0])
    inertia_s_kg_m2: Vec6 = msgspec.field(default_factory=lambda: [0.0144, 0.0188, 0.0317, 0.0, 0.0, 0.0])
    cog_l_m: Vec3 = msgspec.field(default_factory=lambda: [-0.027, -0.009, 0.0])
    cog_s_m: Vec3 = msgspec.field(default_factory=lambda: [-0.0185, -0.0062, 0.0])
    size_min_m: Pos = 0.284
    size_max_m: Pos = 0.414
    motor_inset_m: NonNeg = 0.010
    motor_z_m: float = -0.030
    spin_ccw: list[bool] = msgspec.field(default_factory=lambda: [True, False, True, False])
    hub_height_landed_m: Pos = 0.05


class UncertaintyCfg(_S):
    """How far the truth of one seed lies from the nominal values (seed 0..N draws)."""

    mass_sigma_frac: Frac = 0.01
    mass_bound_frac: Frac = 0.03
    inertia_bound_frac: Frac = 0.10
    cog_sigma_m: NonNeg = 0.001
    cog_bound_m: NonNeg = 0.005
    motor_tilt_sigma_deg: NonNeg = 0.3
    motor_tilt_bound_deg: NonNeg = 1.0
    motor_position_bound_m: NonNeg = 0.002
    k_t_spread_frac: Frac = 0.02


class RotorCfg(_S):
    k_t_n_per_rad_s2: Pos = 6.5616e-7
    kappa_m: Pos = 0.0150
    tau_up_s: Pos = 0.030
    tau_down_s: Pos = 0.045
    thrust_max_ref_n: Pos = 6.49
    ref_voltage_v: Pos = 23.8
    thrust_voltage_exponent: NonNeg = 1.694
    command_steps: Annotated[int, msgspec.Meta(ge=0)] = 2000
    command_full_scale_rad_s: Pos = 6626.0
    rotor_radius_m: Pos = 0.0508


class AeroCfg(_S):
    rotor_drag_k_d_kg_rad: NonNeg = 2.0e-5
    induced_inflow_k_z_kg_rad: NonNeg = 4.0e-5
    translational_lift_k_h_kg_m: NonNeg = 0.0
    flapping_k_flap_kg_m_rad: NonNeg = 0.0
    frame_drag_c_d_n_s2_m2: Vec3 = msgspec.field(default_factory=lambda: [0.02, 0.02, 0.04])
    thrust_loss_at_s_frac: Frac = 0.02
    ground_effect: bool = True


class BatteryCfg(_S):
    enabled: bool = True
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
    body: BodyCfg = msgspec.field(default_factory=BodyCfg)
    uncertainty: UncertaintyCfg = msgspec.field(default_factory=UncertaintyCfg)
    rotor: RotorCfg = msgspec.field(default_factory=RotorCfg)
    aero: AeroCfg = msgspec.field(default_factory=AeroCfg)
    battery: BatteryCfg = msgspec.field(default_factory=BatteryCfg)
    sensing: SensingCfg = msgspec.field(default_factory=SensingCfg)
    timing: TimingCfg = msgspec.field(default_factory=TimingCfg)

    def __post_init__(self):
        if self.schema_version != SCHEMA_VERSION:
            raise ValueError(f"schema_version {self.schema_version} is not supported (expected {SCHEMA_VERSION})")
        b = self.body
        if not b.size_min_m < b.size_max_m:
            raise ValueError("body.size_min_m must be below body.size_max_m")
        if len(b.spin_ccw) != 4:
            raise ValueError("body.spin_ccw must list 4 rotors")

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
    """A profile by name (sim/profiles/NAME.toml) or by path; None = the default (realistic)."""
    key = DEFAULT_PROFILE if name_or_path is None else str(name_or_path)
    path = PROFILE_DIR / f"{key}.toml" if key in PROFILE_NAMES else Path(key)
    if not path.is_file():
        raise ConfigError(f"plant profile {key!r}: no such profile (known: {', '.join(PROFILE_NAMES)}) or file")
    try:
        return msgspec.convert(read_toml(path), PlantProfile)
    except (msgspec.ValidationError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}") from None


def add_profile_argument(p, default: str | None = DEFAULT_PROFILE) -> None:
    shown = default or "the config's, realistic unless set"
    p.add_argument("--profile", default=default, metavar="realistic|ideal|FILE",
                   help=f"plant profile (default {shown}): realistic physics, sensing and delay, "
                        "or the ideal plant (the controller's own model)")



def make_plant(profile: PlantProfile, model=None, seed: int | None = 0, config=None, size_source=None,
               initial_size_m: float | None = None, initial_pos_enu_m=(0.0, 0.0, 0.0), voltage_source=None):
    """The truth plant of ``profile``: :class:`sim.physics.RealisticPlant` (its own physics, the
    truth drawn by ``seed``) or the ideal :class:`sim.plant.Plant` (built on ``model``)."""
    if profile.realistic:
        from sim.physics import RealisticPlant

        return RealisticPlant(profile, seed, config, size_source, initial_size_m, initial_pos_enu_m, voltage_source)
    from sim.plant import Plant

    plant = Plant(model, config, size_source, initial_size_m, initial_pos_enu_m)
    plant.profile_name = profile.name
    return plant
