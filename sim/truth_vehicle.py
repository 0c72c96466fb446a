"""The simulator's own description of the true vehicle (sim/truth_vehicle.toml): one home for the
sim's truth, independent of the controller's model (onboard/model).

The sim is the judge: its plant (sim/physics.py, both profiles), its world (the ring's solid and
prop discs), its battery (the hover load), its servo range and its simulated autopilot (the
airframe geometry, allocation and thrust curve a PX4 holds in its own parameters) use this file
and the functions below; nothing on the controller's side reads it. Units are in the names, body
FLU, origin at the ring's geometric centre.

Geometry as a function of the size L (the side of the square footprint, in [S, L]):
- motor hubs at (±(L/2 − inset), ±(L/2 − inset), motor_z) in module order (+,+), (−,+), (−,−), (+,−);
- COG linear in L between its values at S and L; J about the COG the quadratic in L through its
  values at S, (S+L)/2 and L (every part rides on its corner, so its position is affine in L);
  a payload adds its mass and inertia (parallel axis);
- allocation [T, τx, τy, τz] = H t with arms about the COG and yaw k_c/k_t with alternating spins.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np

from onboard.errors import ConfigError
from onboard.interface.missionfile import read_toml

SCHEMA_VERSION = 1
TRUTH_FILE = Path(__file__).with_name("truth_vehicle.toml")
CORNER_SIGNS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])   # modules 1..4

Pos = Annotated[float, msgspec.Meta(gt=0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0)]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]
Vec6 = Annotated[list[float], msgspec.Meta(min_length=6, max_length=6)]


class _S(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    pass


@dataclass(frozen=True)
class Payload:
    """A grasped object as the plant carries it: mass, inertia (3x3, about its own COG, body
    axes), COG position in body FLU."""

    mass_kg: float
    inertia_kg_m2: np.ndarray
    offset_m: np.ndarray
    name: str = "payload"

    def __post_init__(self):
        j = np.asarray(self.inertia_kg_m2, dtype=float)
        j = np.diag(j) if j.shape == (3,) else j
        off = np.asarray(self.offset_m, dtype=float)
        if not (math.isfinite(self.mass_kg) and self.mass_kg >= 0) or j.shape != (3, 3) or off.shape != (3,):
            raise ValueError(f"payload {self.name!r}: mass >= 0 kg, inertia 3x3 and offset 3 values expected")
        object.__setattr__(self, "inertia_kg_m2", j)
        object.__setattr__(self, "offset_m", off)


class BodyCfg(_S):
    """Nominal mass properties and geometry (each realistic seed draws its truth around them)."""

    mass_kg: Pos
    inertia_l_kg_m2: Vec6          # [j_xx, j_yy, j_zz, j_xy, j_xz, j_yz] about the COG at L, body FLU
    inertia_s_kg_m2: Vec6          # at S
    cog_l_m: Vec3
    cog_s_m: Vec3
    size_min_m: Pos
    size_max_m: Pos
    motor_inset_m: NonNeg
    motor_z_m: float
    prop_z_m: float
    spin_ccw: Annotated[list[bool], msgspec.Meta(min_length=4, max_length=4)]
    rim_width_m: Pos
    hub_height_landed_m: Pos
    inertia_m_kg_m2: Vec6 | None = None   # at (S+L)/2 (J quadratic in L); None: J linear in L² between S and L


class RotorCfg(_S):
    k_t_n_per_rad_s2: Pos
    kappa_m: Pos
    tau_up_s: Pos
    tau_down_s: Pos
    thrust_max_ref_n: Pos
    ref_voltage_v: Pos
    thrust_voltage_exponent: NonNeg
    command_steps: Annotated[int, msgspec.Meta(ge=0)]
    command_full_scale_rad_s: Pos
    rotor_radius_m: Pos
    # "speed": per-rotor speed states (tau_up_s up, tau_down_s down); "thrust": one first-order lag
    # on the thrust (tau_up_s), the idealisation the controllers assume (the ideal profile)
    lag: Literal["speed", "thrust"] = "speed"


class TruthVehicle(_S):
    schema_version: int
    name: str
    body: BodyCfg
    rotor: RotorCfg

    def __post_init__(self):
        if self.schema_version != SCHEMA_VERSION:
            raise ValueError(f"schema_version {self.schema_version} is not supported (expected {SCHEMA_VERSION})")
        b = self.body
        if not b.size_min_m < b.size_max_m:
            raise ValueError("body.size_min_m must be below body.size_max_m")
        if b.motor_inset_m < self.rotor.rotor_radius_m - 1e-9:
            raise ValueError(f"body.motor_inset_m ({b.motor_inset_m} m) is below rotor.rotor_radius_m "
                             f"({self.rotor.rotor_radius_m} m): the props would stick out of the ring")

    # ------------------------------------------------------------------ geometry
    @property
    def size_min_m(self) -> float:
        return self.body.size_min_m

    @property
    def size_max_m(self) -> float:
        return self.body.size_max_m

    @property
    def prop_radius_m(self) -> float:
        return self.rotor.rotor_radius_m

    def check_size(self, size_m: float) -> float:
        s = float(size_m)
        if not math.isfinite(s) or not (self.size_min_m - 1e-9 <= s <= self.size_max_m + 1e-9):
            raise ValueError(f"size {size_m!r} m is outside [{self.size_min_m}, {self.size_max_m}] m")
        return min(max(s, self.size_min_m), self.size_max_m)

    def inner_opening_m(self, size_m: float) -> float:
        return size_m - 2 * self.body.rim_width_m

    def motor_positions_m(self, size_m: float) -> np.ndarray:
        """(4, 3) rotor hubs (body FLU, from the geometric centre), nominal (no per-seed offset)."""
        half = size_m / 2 - self.body.motor_inset_m
        return np.column_stack([CORNER_SIGNS * half, np.full(4, self.body.motor_z_m)])

    def spin_signs(self) -> np.ndarray:
        """Yaw torque sign per rotor: a counter-clockwise rotor's drag torque points down."""
        return np.array([-1.0 if ccw else 1.0 for ccw in self.body.spin_ccw])

    # -------------------------------------------------------- mass properties
    def nominal_mass_properties(self, size_m: float) -> tuple[float, np.ndarray, np.ndarray]:
        """(mass, J (3x3) about the COG, COG (3,)) of the nominal vehicle at a size."""
        b = self.body
        mid = None if b.inertia_m_kg_m2 is None else inertia_matrix(b.inertia_m_kg_m2)
        return mass_properties_at(size_m, b.size_min_m, b.size_max_m, b.mass_kg, inertia_matrix(b.inertia_s_kg_m2),
                                  inertia_matrix(b.inertia_l_kg_m2), np.asarray(b.cog_s_m, float),
                                  np.asarray(b.cog_l_m, float), inertia_m=mid)[:3]

    def allocation_matrix(self, size_m: float) -> np.ndarray:
        _, _, cog = self.nominal_mass_properties(size_m)
        return allocation_matrix(self.motor_positions_m(size_m) - cog, self.spin_signs() * self.rotor.kappa_m)

    # ------------------------------------------------------------ thrust curve
    @property
    def motor_thrust_full_scale_n(self) -> float:
        """Thrust of one motor at full command (the loaded top speed at the reference voltage)."""
        return self.rotor.thrust_max_ref_n

    def command_to_thrust_n(self, command) -> np.ndarray:
        """Normalised motor command c in [0, 1] → thrust: t = t_full c² (thrust ∝ speed², the
        speed ∝ command; PX4's THR_MDL_FAC = 1)."""
        c = np.clip(np.asarray(command, dtype=float), 0.0, 1.0)
        return self.motor_thrust_full_scale_n * c * c

    def thrust_to_command(self, thrusts_n) -> np.ndarray:
        """Inverse of :meth:`command_to_thrust_n`, clipped to [0, 1]."""
        t = np.clip(np.asarray(thrusts_n, dtype=float), 0.0, None)
        return np.clip(np.sqrt(t / self.motor_thrust_full_scale_n), 0.0, 1.0)


# ================================================================ shared by the plant and the airframe
def inertia_matrix(v) -> np.ndarray:
    """[j_xx, j_yy, j_zz, j_xy, j_xz, j_yz] → symmetric 3x3."""
    jxx, jyy, jzz, jxy, jxz, jyz = (float(x) for x in v)
    return np.array([[jxx, jxy, jxz], [jxy, jyy, jyz], [jxz, jyz, jzz]])


def mass_properties_at(size_m: float, lo: float, hi: float, mass_kg: float, inertia_s: np.ndarray,
                       inertia_l: np.ndarray, cog_s: np.ndarray, cog_l: np.ndarray, payload=None,
                       inertia_m: np.ndarray | None = None):
    """(mass, J about the COG, COG, dJ/dL) at a size: the COG linear in L; J the quadratic in L
    through S, (S+L)/2 and L (``inertia_m`` None: linear in L² between S and L); a payload
    (mass_kg, inertia_kg_m2 about its COG, offset_m) by the parallel-axis rule."""
    if inertia_m is None:
        w2 = (size_m * size_m - lo * lo) / (hi * hi - lo * lo)
        inertia = inertia_s + w2 * (inertia_l - inertia_s)
        dj = 2 * size_m / (hi * hi - lo * lo) * (inertia_l - inertia_s)
    else:   # Lagrange basis on (lo, mid, hi)
        mid = 0.5 * (lo + hi)
        a, b, c = (size_m - mid) * (size_m - hi), (size_m - lo) * (size_m - hi), (size_m - lo) * (size_m - mid)
        da, db, dc = 2 * size_m - mid - hi, 2 * size_m - lo - hi, 2 * size_m - lo - mid
        na, nb, nc = (lo - mid) * (lo - hi), (mid - lo) * (mid - hi), (hi - lo) * (hi - mid)
        inertia = inertia_s * (a / na) + inertia_m * (b / nb) + inertia_l * (c / nc)
        dj = inertia_s * (da / na) + inertia_m * (db / nb) + inertia_l * (dc / nc)
    cog = cog_s + (size_m - lo) / (hi - lo) * (cog_l - cog_s)
    mass = mass_kg
    if payload is not None and payload.mass_kg > 0:
        m_p, off = float(payload.mass_kg), np.asarray(payload.offset_m, float)
        total = mass + m_p
        cog_new = (mass * cog + m_p * off) / total
        d1, d2 = cog - cog_new, off - cog_new
        inertia = (inertia + mass * (d1 @ d1 * np.eye(3) - np.outer(d1, d1))
                   + np.asarray(payload.inertia_kg_m2, float) + m_p * (d2 @ d2 * np.eye(3) - np.outer(d2, d2)))
        mass, cog = total, cog_new
    return mass, inertia, cog, dj


def allocation_matrix(arms_m: np.ndarray, yaw_m: np.ndarray) -> np.ndarray:
    """H with [T, τx, τy, τz] = H t for thrusts along body +z at ``arms_m`` (4, 3) from the COG;
    ``yaw_m`` (4,) the signed drag-torque arm k_c/k_t of each rotor."""
    a = np.asarray(arms_m, dtype=float)
    return np.vstack([np.ones(4), a[:, 1], -a[:, 0], np.asarray(yaw_m, dtype=float)])


def allocate(inverse: np.ndarray, thrust_n: float, torque_flu_nm, lo_n: float, hi_n: float) -> np.ndarray:
    """Four thrusts in [lo, hi] for a collective thrust and torque (``inverse`` = H⁻¹), the way a
    flight controller's mixer desaturates: the collective (clipped to what four motors give)
    first, then roll/pitch (scaled down whole, direction kept), then yaw with what is left."""
    tau = np.asarray(torque_flu_nm, dtype=float)
    exact = inverse @ np.array([thrust_n, tau[0], tau[1], tau[2]])
    if exact.min() >= lo_n - 1e-9 and exact.max() <= hi_n + 1e-9:
        return np.clip(exact, lo_n, hi_n)
    collective = float(min(max(thrust_n, 4 * lo_n), 4 * hi_n))
    parts = (inverse[:, 0] * collective, inverse[:, 1:3] @ tau[:2], inverse[:, 3] * tau[2])
    out = parts[0]
    if out.min() < lo_n - 1e-9 or out.max() > hi_n + 1e-9:
        return np.clip(out, lo_n, hi_n)          # no feasible hover split: clip
    for part in parts[1:]:
        out = out + _room(out, part, lo_n, hi_n) * part
    return np.clip(out, lo_n, hi_n)


def _room(base: np.ndarray, step: np.ndarray, lo: float, hi: float) -> float:
    """Largest s in [0, 1] with every lo ≤ base + s·step ≤ hi."""
    s = 1.0
    for b, d in zip(base.tolist(), step.tolist()):
        if d > 1e-12:
            s = min(s, (hi - b) / d)
        elif d < -1e-12:
            s = min(s, (lo - b) / d)
    return max(s, 0.0)


@lru_cache(maxsize=8)
def _load(path: str) -> TruthVehicle:
    try:
        return msgspec.convert(read_toml(Path(path)), TruthVehicle)
    except (msgspec.ValidationError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}") from None


def load_truth_vehicle(path: str | Path | None = None) -> TruthVehicle:
    """The sim's vehicle description (default sim/truth_vehicle.toml); frozen, cached per file."""
    p = Path(path) if path is not None else TRUTH_FILE
    if not p.is_file():
        raise ConfigError(f"truth vehicle {p}: no such file")
    return _load(str(p.resolve()))
