"""The autopilot's own controllers: position → attitude → body rate → rotor thrusts.

PX4-like cascade used for AUTO modes, POSCTL, the offboard-loss failsafe and to turn offboard
body-rate setpoints into thrusts. Gains are per unit inertia/mass (the airframe description
supplies J and m at the current size), so one set serves both sizes. World ENU, body FLU, SI units.

The airframe is the sim's own vehicle description (sim/truth_vehicle.toml, its nominal values as
a PX4 holds them in CA_ROTOR*_PX/PY/KM, the vehicle's mass and inertia in its tuning), never the
companion's model; allocation and desaturation are the sim's own (:func:`sim.truth_vehicle.allocate`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from onboard.frames import quat_from_rotmat, quat_multiply, rotmat_from_quat
from sim.autopilot.config import ControlGains
from sim.plant_types import GRAVITY_M_S2
from sim.truth_vehicle import TruthVehicle, allocate

_E_Z = np.array([0.0, 0.0, 1.0])
# m·s. Vertical: room for a payload or a weak motor (it stands in for PX4's hover-thrust estimate).
_POS_INTEGRAL_LIMIT = np.array([0.5, 0.5, 3.0])


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = math.sqrt(float(v @ v))
    return v * (limit / n) if n > limit else v


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross is ~20x slower for 3-vectors; this loop runs at 500 Hz."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _clip(v: np.ndarray, limit: float) -> np.ndarray:
    return np.minimum(np.maximum(v, -limit), limit)


@dataclass(frozen=True)
class AirframeAt:
    """What the autopilot knows of its airframe at one size (nominal, from the description)."""

    mass_kg: float
    inertia_kg_m2: np.ndarray
    allocation: np.ndarray       # [T, τx, τy, τz] (FLU) = allocation @ thrusts
    inverse: np.ndarray
    thrust_min_n: float
    thrust_max_n: float

    @classmethod
    def of(cls, vehicle: TruthVehicle, size_m: float) -> "AirframeAt":
        mass, inertia, _ = vehicle.nominal_mass_properties(size_m)
        h = vehicle.allocation_matrix(size_m)
        return cls(mass, inertia, h, np.linalg.inv(h), 0.0, vehicle.motor_thrust_full_scale_n)


class Cascade:
    """Position/attitude/rate cascade with integrators. Not thread-safe: the sim loop owns it."""

    def __init__(self, vehicle: TruthVehicle, gains: ControlGains):
        self.vehicle = vehicle
        self.g = gains
        self._params = lru_cache(maxsize=256)(lambda size_mm: AirframeAt.of(vehicle, size_mm / 1000.0))
        self.reset()

    def reset(self) -> None:
        self.rate_integral = np.zeros(3)
        self.pos_integral = np.zeros(3)

    def params(self, size_m: float) -> AirframeAt:
        return self._params(int(round(size_m * 1000.0)))

    # ------------------------------------------------------------------ loops
    def rates(self, rate_cmd_flu: np.ndarray, rate_flu: np.ndarray, thrust_n: float, size_m: float,
              dt_s: float) -> np.ndarray:
        """Body-rate PI (× inertia, + gyroscopic term) and allocation → four thrusts (N)."""
        size_mm = int(round(size_m * 1000.0))
        p = self._params(size_mm)
        err = np.asarray(rate_cmd_flu, dtype=float) - rate_flu
        self.rate_integral = _clip(self.rate_integral + err * dt_s, 0.3)
        j = p.inertia_kg_m2
        torque = j @ (self.g.rate_kp_1_s * err + self.g.rate_ki_1_s2 * self.rate_integral) + _cross(rate_flu, j @ rate_flu)
        exact = p.inverse @ np.array([thrust_n, torque[0], torque[1], torque[2]])
        if p.thrust_min_n <= exact.min() and exact.max() <= p.thrust_max_n:
            return exact   # fast path; allocate() desaturates with axis priorities
        return allocate(p.inverse, thrust_n, torque, p.thrust_min_n, p.thrust_max_n)

    def attitude(self, q_des: np.ndarray, q: np.ndarray, rate_flu: np.ndarray, thrust_n: float, size_m: float,
                 dt_s: float, rate_ff_flu: np.ndarray | None = None) -> np.ndarray:
        q_err = quat_multiply(quat_conj(q), q_des)
        if q_err[0] < 0:
            q_err = -q_err
        rate_cmd = 2.0 * self.g.att_kp_1_s * q_err[1:]
        if rate_ff_flu is not None:
            rate_cmd = rate_cmd + rate_ff_flu
        rate_cmd = _clip_norm(rate_cmd, self.g.max_rate_rad_s)
        return self.rates(rate_cmd, rate_flu, thrust_n, size_m, dt_s)

    def position(self, pos_ref_enu_m: np.ndarray, vel_ref_enu_m_s: np.ndarray, yaw_ref_rad: float,
                 pos_enu_m: np.ndarray, vel_enu_m_s: np.ndarray, q: np.ndarray, rate_flu: np.ndarray,
                 size_m: float, dt_s: float) -> np.ndarray:
        g = self.g
        mass = self.params(size_m).mass_kg
        err = _clip_norm(np.asarray(pos_ref_enu_m) - pos_enu_m, g.vel_kd_1_s * g.max_speed_m_s / g.pos_kp_1_s2)
        self.pos_integral = np.minimum(np.maximum(self.pos_integral + err * dt_s, -_POS_INTEGRAL_LIMIT),
                                       _POS_INTEGRAL_LIMIT)
        acc = g.pos_kp_1_s2 * err + g.vel_kd_1_s * (np.asarray(vel_ref_enu_m_s) - vel_enu_m_s) \
            + g.pos_ki_1_s3 * self.pos_integral
        acc[:2] = _clip_norm(acc[:2], GRAVITY_M_S2 * math.tan(g.max_tilt_rad))
        force = mass * (acc + GRAVITY_M_S2 * _E_Z)
        force[2] = max(force[2], 0.2 * mass * GRAVITY_M_S2)
        z_b = force / math.sqrt(float(force @ force))
        x_c = np.array([math.cos(yaw_ref_rad), math.sin(yaw_ref_rad), 0.0])
        y_b = _cross(z_b, x_c)
        y_b /= math.sqrt(float(y_b @ y_b))
        q_des = quat_from_rotmat(np.column_stack([_cross(y_b, z_b), y_b, z_b]))
        thrust_n = float(force @ rotmat_from_quat(q)[:, 2])
        return self.attitude(q_des, q, rate_flu, max(thrust_n, 0.0), size_m, dt_s)
