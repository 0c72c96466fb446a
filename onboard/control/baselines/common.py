"""The part PID and LQR share: stage-parameter unpacking, the outer position loop (Lee et al.
2010, eq. for f and R_d) and the saturating allocation of the plant (wrench_to_thrusts).

Position loop (ENU, g = (0, 0, −9.81)), the printed K_p, K_v taken as per-unit-mass gains:

    a_cmd = a_ref − K_p e_x − K_v e_v − a_I,    e_x = p − p_ref, e_v = v − v_ref
    a_I   = K_i ∫ e_x dt                        (optional, OFF by default: Table II has no K_i)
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
from onboard.frames import rotmat_from_quat
from onboard.model import layout
from onboard.model.allocation import allocation_matrix, wrench_to_thrusts
from onboard.model.vehicle import GRAVITY_M_S2, VehicleModel

_E = layout.IDX
_MIN_THRUST_FRACTION = 0.2   # never ask for less than 20 % of the weight along z (no free fall)
_MAX_INTEGRATION_STEP_S = 0.1   # a longer gap between steps integrates only this long
FALLBACK_K_I_1_S3 = 0.8      # s³ + 2.2 s² + 2 s + 0.8: poles −1, −0.6 ± 0.66j (ζ 0.67)


def hat(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@dataclass(frozen=True)
class PositionGains:
    """Outer-loop gains, per unit mass (Table II: K_p = 2.0 I, K_v = 2.2 I, no integral).

    ``k_i_1_s3`` > 0 adds integral action (must stay below K_p K_v, the Hurwitz limit of
    s³ + K_v s² + K_p s + K_i); ``integral_limit_m_s2`` clamps each axis of K_i ∫e_x.
    """

    k_p_1_s2: float = 2.0
    k_v_1_s: float = 2.2
    k_i_1_s3: float = 0.0
    integral_limit_m_s2: float = 3.0

    def __post_init__(self):
        for name in ("k_p_1_s2", "k_v_1_s", "integral_limit_m_s2"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")
        k_i = self.k_i_1_s3
        if not (np.isfinite(k_i) and 0.0 <= k_i < self.k_p_1_s2 * self.k_v_1_s):
            raise ConfigError(f"k_i_1_s3 must be >= 0 and < k_p_1_s2 * k_v_1_s = "
                              f"{self.k_p_1_s2 * self.k_v_1_s:g} (stability), got {k_i!r}")

    @classmethod
    def fallback(cls) -> "PositionGains":
        """Table II's K_p, K_v plus integral action, for the onboard service's fallback."""
        return cls(k_i_1_s3=FALLBACK_K_I_1_S3)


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


def position_loop(state: np.ndarray, ref: ReferenceWindow, row: StageRow, gains: PositionGains,
                  integral_m_s2: np.ndarray | None = None) -> OuterLoopResult:
    pos, vel, quat, _ = state[0:3], state[3:6], state[6:10], state[10:13]
    rot = rotmat_from_quat(quat)
    a_cmd = ref.acc_enu_m_s2[0] - gains.k_p_1_s2 * (pos - ref.pos_enu_m[0]) - gains.k_v_1_s * (vel - ref.vel_enu_m_s[0])
    if integral_m_s2 is not None:
        a_cmd = a_cmd - integral_m_s2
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
    """Common step(): outer loop → attitude law (subclass) → saturating allocation.

    State between steps: the position integral (if enabled) and, in subclasses, estimators;
    :meth:`reset` clears them (caches keep).
    """

    name = "cascade"

    def __init__(self, model: VehicleModel, position_gains: PositionGains | None = None):
        self.model = model
        self.position_gains = position_gains or PositionGains()
        self.spin_ccw = model.spin_ccw
        rotor = model.config.rotor
        self.thrust_min_n = rotor.thrust_min_n
        self.thrust_max_n = rotor.thrust_max_n
        self.reset()

    def reset(self) -> None:
        self.integral_m_s2 = np.zeros(3)
        self._t_prev_s: float | None = None
        self._saturated_prev = False

    def _integrate(self, t_s: float, state: np.ndarray, ref: ReferenceWindow) -> np.ndarray | None:
        g = self.position_gains
        if g.k_i_1_s3 == 0.0:
            return None
        dt = 0.0 if self._t_prev_s is None else min(max(t_s - self._t_prev_s, 0.0), _MAX_INTEGRATION_STEP_S)
        if not self._saturated_prev:
            self.integral_m_s2 = np.clip(self.integral_m_s2 + g.k_i_1_s3 * dt * (state[0:3] - ref.pos_enu_m[0]),
                                         -g.integral_limit_m_s2, g.integral_limit_m_s2)
        return self.integral_m_s2

    def attitude(self, t_s: float, omega: np.ndarray, outer: OuterLoopResult,
                 row: StageRow) -> tuple[np.ndarray, np.ndarray, dict]:
        """(torque_flu_nm, rate_cmd_flu_rad_s, info) for the attitude law."""
        raise NotImplementedError

    def applied(self, t_s: float, torque_flu_nm: np.ndarray) -> None:
        """The torque the allocated (possibly saturated) thrusts give; for subclass estimators."""

    def step(self, t_s: float, state: np.ndarray, ref: ReferenceWindow, stage_params: np.ndarray) -> ControlOutput:
        t0 = time.perf_counter()
        state = np.asarray(state, dtype=float)
        if state.shape != (layout.N_STATES,) or not np.all(np.isfinite(state)):
            return ControlOutput(np.full(4, self.thrust_min_n), ControllerStatus.FAILED,
                                 info={"reason": "state is not 13 finite values"})
        row = StageRow.from_params(np.asarray(stage_params, dtype=float)[0], self.spin_ccw)
        integral = self._integrate(t_s, state, ref)
        outer = position_loop(state, ref, row, self.position_gains, integral)
        torque, rate_cmd, info = self.attitude(t_s, state[10:13], outer, row)
        alloc = wrench_to_thrusts(row.allocation, outer.thrust_n, torque, self.thrust_min_n, self.thrust_max_n)
        self.applied(t_s, (row.allocation[1:] @ alloc.thrusts_n))
        # Windup guard: pause the integral when the position loop's demand (collective thrust,
        # roll/pitch torque) was not met; a clipped yaw torque alone does not count.
        self._t_prev_s = float(t_s)
        collective_ok = 4 * self.thrust_min_n <= outer.thrust_n <= 4 * self.thrust_max_n
        self._saturated_prev = alloc.saturated and (alloc.tilt_scale < 1.0 or not collective_ok)
        info.update(saturated=alloc.saturated, torque_flu_nm=torque,
                    step_ms=(time.perf_counter() - t0) * 1e3)
        if integral is not None:
            info["integral_m_s2"] = integral.copy()
        return ControlOutput(alloc.thrusts_n, ControllerStatus.OK, 0.0, rate_cmd, outer.thrust_n, info)
