"""The part PID and LQR share: stage-parameter unpacking, the outer position loop (Lee et al.
2010, eq. for f and R_d) and the saturating allocation of the plant (wrench_to_thrusts).

Position loop (ENU, g = (0, 0, −9.81)), the printed K_p, K_v taken as per-unit-mass gains:

    a_cmd = a_ref − K_p e_x − K_v e_v,          e_x = p − p_ref, e_v = v − v_ref
    F     = m (a_cmd − g) − f_ext + R D Rᵀ v    (rotor-drag compensation, as in the flatness)
    z_d   = F / ‖F‖, heading from the reference yaw (same construction as the flatness)
    T     = Fᵀ R e_3                            (collective thrust along the current body z)
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from onboard.control.base import ControllerStatus, ControlOutput, ReferenceWindow
from onboard.control.trajectories.flatness import body_axes, inertia_matrices
from onboard.errors import ConfigError
from onboard.model import layout
from onboard.model.allocation import allocation_matrix, wrench_to_thrusts
from onboard.model.vehicle import GRAVITY_M_S2, VehicleModel

_E = layout.IDX
_MIN_THRUST_FRACTION = 0.2   # never ask for less than 20 % of the weight along z (no free fall)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """3x3 rotation (body → world) of a [w, x, y, z] quaternion (normalised here)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def hat(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass(frozen=True)
class PositionGains:
    """Outer-loop gains, per unit mass (Table II: K_p = 2.0 I, K_v = 2.2 I)."""

    k_p_1_s2: float = 2.0
    k_v_1_s: float = 2.2

    def __post_init__(self):
        for name in ("k_p_1_s2", "k_v_1_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")


@dataclass
class StageRow:
    """The vehicle now (stage_params row 0), unpacked."""

    mass_kg: float
    inertia_kg_m2: np.ndarray
    allocation: np.ndarray
    drag_n_s_per_m: np.ndarray
    f_ext_enu_n: np.ndarray
    tau_ext_flu_nm: np.ndarray

    @classmethod
    def from_params(cls, row: np.ndarray, spin_ccw) -> "StageRow":
        return cls(
            mass_kg=float(row[_E["mass_kg"]]),
            inertia_kg_m2=inertia_matrices(row[None, :])[0],
            allocation=allocation_matrix(row[layout.SL_MOTOR_XY], row[layout.SL_COG], row[_E["kappa_m"]], spin_ccw),
            drag_n_s_per_m=row[layout.SL_DRAG],
            f_ext_enu_n=row[layout.SL_F_EXT],
            tau_ext_flu_nm=row[layout.SL_TAU_EXT],
        )


@dataclass
class OuterLoopResult:
    rot: np.ndarray            # current attitude, body → world
    rot_des: np.ndarray        # desired attitude R_d
    thrust_n: float            # collective thrust command
    rate_ref_flu_rad_s: np.ndarray      # Ω_d (flatness, reference body frame)
    ang_acc_ref_flu_rad_s2: np.ndarray  # Ω̇_d (finite difference of the window's rates)


def position_loop(state: np.ndarray, ref: ReferenceWindow, row: StageRow, gains: PositionGains) -> OuterLoopResult:
    pos, vel, quat, _ = state[0:3], state[3:6], state[6:10], state[10:13]
    rot = quat_to_rot(quat)
    a_cmd = ref.acc_enu_m_s2[0] - gains.k_p_1_s2 * (pos - ref.pos_enu_m[0]) - gains.k_v_1_s * (vel - ref.vel_enu_m_s[0])
    a_cmd[2] += GRAVITY_M_S2
    force = row.mass_kg * a_cmd - row.f_ext_enu_n + rot @ (row.drag_n_s_per_m * (rot.T @ vel))
    force[2] = max(force[2], _MIN_THRUST_FRACTION * row.mass_kg * GRAVITY_M_S2)
    z_d = force / np.linalg.norm(force)
    x_d, y_d = body_axes(z_d[:, None], ref.yaw_rad[:1])
    rot_des = np.column_stack([x_d[:, 0], y_d[:, 0], z_d])
    rates = ref.rate_flu_rad_s
    ang_acc = (rates[1] - rates[0]) / ref.dt_s if rates.shape[0] > 1 else np.zeros(3)
    return OuterLoopResult(rot, rot_des, float(force @ rot[:, 2]), rates[0], ang_acc)


class CascadeController:
    """Common step(): outer loop → attitude law (subclass) → saturating allocation."""

    name = "cascade"

    def __init__(self, model: VehicleModel, position_gains: PositionGains | None = None):
        self.model = model
        self.position_gains = position_gains or PositionGains()
        self.spin_ccw = model.spin_ccw
        rotor = model.config.rotor
        self.thrust_min_n = rotor.thrust_min_n
        self.thrust_max_n = rotor.thrust_max_n

    def reset(self) -> None:
        """Baselines are stateless between steps (caches keep)."""

    def attitude(self, omega: np.ndarray, outer: OuterLoopResult, row: StageRow) -> tuple[np.ndarray, np.ndarray, dict]:
        """(torque_flu_nm, rate_cmd_flu_rad_s, info) for the attitude law."""
        raise NotImplementedError

    def step(self, t_s: float, state: np.ndarray, ref: ReferenceWindow, stage_params: np.ndarray) -> ControlOutput:
        t0 = time.perf_counter()
        state = np.asarray(state, dtype=float)
        if state.shape != (layout.N_STATES,) or not np.all(np.isfinite(state)):
            return ControlOutput(np.full(4, self.thrust_min_n), ControllerStatus.FAILED,
                                 info={"reason": "state is not 13 finite values"})
        row = StageRow.from_params(np.asarray(stage_params, dtype=float)[0], self.spin_ccw)
        outer = position_loop(state, ref, row, self.position_gains)
        torque, rate_cmd, info = self.attitude(state[10:13], outer, row)
        alloc = wrench_to_thrusts(row.allocation, outer.thrust_n, torque, self.thrust_min_n, self.thrust_max_n)
        info.update(saturated=alloc.saturated, torque_flu_nm=torque,
                    step_ms=(time.perf_counter() - t0) * 1e3)
        return ControlOutput(alloc.thrusts_n, ControllerStatus.OK, 0.0, rate_cmd, outer.thrust_n, info)
