"""The Ring-Rotor vehicle model: mass properties, rotor geometry and allocation vs size.

Geometry (see docs/model.md and docs/conventions.md):
- The size L is the side of the square footprint, in [0.284, 0.414] m.
- Module k (k = 1..4) sits at the corner with signs (+,+), (-,+), (-,-), (+,-): front-left,
  rear-left, rear-right, front-right. Module k is module 1 rotated by R_z((k-1)π/2) (eq. 5).
- Every part belongs to a module and moves with its corner: position = (sx (L/2 - inset_x),
  sy (L/2 - inset_y), z). The springs between modules change length; nothing sits at the centre.
- The inner opening (grabbing area) of the ring is a square of side L - 2 * rim_width.

Because all positions are affine in L, the COG is affine and the inertia about the COG is a
quadratic polynomial in L (for a fixed payload); :meth:`VehicleModel.param_polynomial` exploits
this to fill NMPC stage parameters along a size profile in one numpy operation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from onboard.errors import ModelError
from onboard.model import layout
from onboard.model.allocation import allocation_matrix
from onboard.model.components import (
    PlacedPart,
    cuboid_inertia,
    cylinder_inertia,
    l_module_inertia,
    parallel_axis,
    rot_z,
)
from onboard.model.config import VehicleConfig, load_vehicle_config

GRAVITY_M_S2 = 9.81
CORNER_SIGNS = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])  # modules 1..4


@dataclass(frozen=True)
class Payload:
    """A grasped object: mass, inertia about its own COG (body axes), COG position in body FLU."""

    mass_kg: float
    inertia_kg_m2: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    name: str = "payload"

    def __post_init__(self):
        j = np.asarray(self.inertia_kg_m2, dtype=float)
        if j.shape == (3,):
            j = np.diag(j)
        off = np.asarray(self.offset_m, dtype=float)
        if not (math.isfinite(self.mass_kg) and self.mass_kg >= 0):
            raise ModelError(f"payload mass must be a finite number >= 0 kg, got {self.mass_kg!r}")
        if j.shape != (3, 3) or not np.all(np.isfinite(j)):
            raise ModelError("payload inertia must be 3 or 9 finite values in kg·m²")
        if not np.allclose(j, j.T, atol=1e-12):
            raise ModelError("payload inertia must be symmetric")
        if np.any(np.linalg.eigvalsh(j) < -1e-12):
            raise ModelError("payload inertia must be positive semi-definite")
        if off.shape != (3,) or not np.all(np.isfinite(off)):
            raise ModelError("payload offset must be 3 finite values in m")
        object.__setattr__(self, "inertia_kg_m2", j)
        object.__setattr__(self, "offset_m", off)


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters at one size (and payload). Body FLU axes, SI units."""

    size_m: float
    mass_kg: float
    inertia_kg_m2: np.ndarray          # about the COG
    cog_m: np.ndarray                  # from the geometric centre
    motor_positions_m: np.ndarray      # (4, 3) rotor hubs from the geometric centre
    spin_ccw: tuple[bool, ...]         # viewed from above
    allocation: np.ndarray             # [T, tau_x, tau_y, tau_z] = allocation @ thrusts_n
    kappa_m: float                     # k_c / k_t
    thrust_min_n: float
    thrust_max_n: float
    drag_coeff_n_s_per_m: np.ndarray   # (3,) body frame
    motor_time_constant_s: float
    k_t_n_per_rpm2: float
    payload: Payload | None = None

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    def stage_vector(self, f_ext_enu_n=(0.0, 0.0, 0.0), tau_ext_flu_nm=(0.0, 0.0, 0.0)) -> np.ndarray:
        """The parameter vector of :mod:`onboard.model.layout`."""
        j = self.inertia_kg_m2
        return np.concatenate([
            [self.mass_kg, j[0, 0], j[1, 1], j[2, 2], j[0, 1], j[0, 2], j[1, 2]],
            self.cog_m,
            self.motor_positions_m[:, :2].reshape(-1),
            [self.kappa_m],
            self.drag_coeff_n_s_per_m,
            np.asarray(f_ext_enu_n, dtype=float),
            np.asarray(tau_ext_flu_nm, dtype=float),
        ])

    def to_dict(self) -> dict:
        return {
            "size_m": self.size_m,
            "mass_kg": self.mass_kg,
            "inertia_kg_m2": self.inertia_kg_m2.tolist(),
            "cog_m": self.cog_m.tolist(),
            "motor_positions_m": self.motor_positions_m.tolist(),
            "motor_spin_ccw": list(self.spin_ccw),
            "allocation": self.allocation.tolist(),
            "thrust_min_n": self.thrust_min_n,
            "thrust_max_n": self.thrust_max_n,
            "kappa_m": self.kappa_m,
        }


class VehicleModel:
    """Component model of the vehicle; query it with :meth:`at`."""

    def __init__(self, config: VehicleConfig):
        self.config = config
        c = config
        fixed = 4 * c.motor.mass_kg + sum(p.mass_kg for p in c.mounted().values())
        self.module_mass_kg = (c.mass.total_kg - fixed) / 4.0
        if self.module_mass_kg <= 0:
            raise ModelError(f"the listed parts ({fixed:.3f} kg) exceed the total mass {c.mass.total_kg} kg")
        self._module_cog_corner, self._module_j1 = l_module_inertia(
            self.module_mass_kg, c.module.square_side_m, c.module.rim_width_m, c.module.thickness_m
        )
        self.size_min_m = c.size.min_m
        self.size_max_m = c.size.max_m
        self.rim_width_m = c.module.rim_width_m
        self.spin_ccw = tuple(c.motor.spin_ccw)
        self.kappa_m = c.rotor.k_c_nm_per_rpm2 / c.rotor.k_t_n_per_rpm2

    @classmethod
    def default(cls) -> "VehicleModel":
        return cls(load_vehicle_config())

    @classmethod
    def from_toml(cls, path) -> "VehicleModel":
        return cls(load_vehicle_config(path))

    # ------------------------------------------------------------------ geometry
    def check_size(self, size_m: float) -> float:
        try:
            size = float(size_m)
        except (TypeError, ValueError):
            raise ModelError(f"size must be a number in metres, got {size_m!r}") from None
        if not math.isfinite(size) or not (self.size_min_m - 1e-9 <= size <= self.size_max_m + 1e-9):
            raise ModelError(f"size {size_m!r} m is outside [{self.size_min_m}, {self.size_max_m}] m")
        return min(max(size, self.size_min_m), self.size_max_m)

    def inner_opening_m(self, size_m: float) -> float:
        """Side of the square grabbing area at the centre of the ring."""
        return self.check_size(size_m) - 2 * self.rim_width_m

    def size_for_opening_m(self, opening_m: float) -> float:
        """The size whose inner opening equals ``opening_m`` (may lie outside the range)."""
        return opening_m + 2 * self.rim_width_m

    def motor_positions_m(self, size_m: float) -> np.ndarray:
        c = self.config.motor
        half = size_m / 2 - c.inset_m
        xy = CORNER_SIGNS * half
        return np.column_stack([xy, np.full(4, c.z_m)])

    def parts(self, size_m: float, payload: Payload | None = None) -> list[PlacedPart]:
        """Every rigid part placed at this size (module k = module 1 rotated, eq. 5)."""
        size = self.check_size(size_m)
        c = self.config
        out: list[PlacedPart] = []
        corner1 = np.array([size / 2, size / 2, c.module.z_m])
        for k in range(4):
            rz = rot_z(k * math.pi / 2)
            pos = rz @ (corner1 + self._module_cog_corner)
            out.append(PlacedPart(f"module{k + 1}", self.module_mass_kg, pos, rz @ self._module_j1 @ rz.T))
        j_mot = cylinder_inertia(c.motor.mass_kg, c.motor.radius_m, c.motor.height_m)
        for k, pos in enumerate(self.motor_positions_m(size)):
            out.append(PlacedPart(f"motor{k + 1}", c.motor.mass_kg, pos, j_mot))
        for name, m in c.mounted().items():
            sx, sy = CORNER_SIGNS[m.module - 1]
            pos = np.array([sx * (size / 2 - m.inset_x_m), sy * (size / 2 - m.inset_y_m), m.z_m])
            out.append(PlacedPart(name, m.mass_kg, pos, cuboid_inertia(m.mass_kg, m.dims_m)))
        if payload is not None and payload.mass_kg > 0:
            out.append(PlacedPart(payload.name, payload.mass_kg, payload.offset_m, payload.inertia_kg_m2))
        return out

    # ------------------------------------------------------------ mass properties
    @staticmethod
    def mass_properties(parts: list[PlacedPart]) -> tuple[float, np.ndarray, np.ndarray]:
        """Total mass, COG (eq. 1-2) and inertia about the COG (eq. 6)."""
        mass = sum(p.mass_kg for p in parts)
        cog = sum(p.mass_kg * p.pos_m for p in parts) / mass
        inertia = sum(parallel_axis(p.inertia_kg_m2, p.mass_kg, p.pos_m - cog) for p in parts)
        return mass, cog, 0.5 * (inertia + inertia.T)

    def at(self, size_m: float, payload: Payload | None = None) -> VehicleParams:
        size = self.check_size(size_m)
        mass, cog, inertia = self.mass_properties(self.parts(size, payload))
        motors = self.motor_positions_m(size)
        r = self.config.rotor
        return VehicleParams(
            size_m=size,
            mass_kg=mass,
            inertia_kg_m2=inertia,
            cog_m=cog,
            motor_positions_m=motors,
            spin_ccw=self.spin_ccw,
            allocation=allocation_matrix(motors[:, :2], cog, self.kappa_m, self.spin_ccw),
            kappa_m=self.kappa_m,
            thrust_min_n=r.thrust_min_n,
            thrust_max_n=r.thrust_max_n,
            drag_coeff_n_s_per_m=np.asarray(r.drag_coeff_n_s_per_m, dtype=float),
            motor_time_constant_s=r.time_constant_s,
            k_t_n_per_rpm2=r.k_t_n_per_rpm2,
            payload=payload,
        )

    # -------------------------------------------------------- stage parameters
    def param_polynomial(self, payload: Payload | None = None) -> np.ndarray:
        """Coefficients C (3, N_PARAMS) with stage_vector(L) == C[0] + C[1] L + C[2] L², exactly.

        Positions are affine in L, so the COG is affine and J about the COG is quadratic.
        """
        sizes = np.array([self.size_min_m, 0.5 * (self.size_min_m + self.size_max_m), self.size_max_m])
        values = np.array([self.at(s, payload).stage_vector() for s in sizes])
        vander = np.vander(sizes, 3, increasing=True)
        return np.linalg.solve(vander, values)

    def stage_vectors(self, sizes_m: np.ndarray, payload: Payload | None = None,
                      coeffs: np.ndarray | None = None) -> np.ndarray:
        """Stage parameter vectors (len(sizes), N_PARAMS) for a profile of sizes."""
        c = self.param_polynomial(payload) if coeffs is None else coeffs
        s = np.clip(np.asarray(sizes_m, dtype=float), self.size_min_m, self.size_max_m)[:, None]
        return c[0] + c[1] * s + c[2] * s * s

    @cached_property
    def thrust_max_total_n(self) -> float:
        return 4 * self.config.rotor.thrust_max_n

    def motor_top_speed_rpm(self) -> float:
        """Loaded top speed: the speed at which the four motors give the measured max total thrust."""
        r = self.config.rotor
        return math.sqrt(r.max_total_thrust_n / 4 / r.k_t_n_per_rpm2)


def n_params() -> int:
    return layout.N_PARAMS
