"""Offset-free NMPC: an estimate of the unmodelled force and torque, and the target correction.

:class:`DisturbanceObserver` predicts the measured state one control period ahead with the
controller's own model (the RK4 of onboard.model.dynamics, the stage parameters of the previous
step, the commanded thrusts passed through the first-order motor lag) and low-pass filters the
residual:

    f̂ ← f̂ + α_f (m (v_meas − v_pred)/dt − f̂),     τ̂ ← τ̂ + α_τ (J (ω_meas − ω_pred)/dt − τ̂)

with α = 1 − exp(−dt/τ_filter). Because the residual is a difference of consecutive velocity
measurements, white measurement noise telescopes: the estimate's noise is ≈ m·σ_v/τ_filter.

:func:`correct_reference` is the target calculation of offset-free MPC: the reference thrusts
and attitude are moved to what holds the reference against the estimate (thrust vector
T z_ref − f̂, torque τ_ref − τ̂), so the u − u_ref cost does not pull the vehicle off its path.
"""
from __future__ import annotations

import math

import numpy as np

from onboard.control.trajectories.flatness import allocation_matrices, inertia_matrices
from onboard.model import layout
from onboard.model.allocation import spin_signs
from onboard.model.dynamics import DEFAULT_SPIN_CCW, rk4_step_function


class DisturbanceObserver:
    """Low-pass filtered acceleration residual → (f_ext ENU [N], τ_ext FLU [N·m])."""

    def __init__(self, control_period_s: float, motor_time_constant_s: float, force_time_constant_s: float = 0.2,
                 torque_time_constant_s: float = 0.2, max_force_n: float = 5.0, max_torque_nm: float = 0.3,
                 spin_ccw=DEFAULT_SPIN_CCW):
        self.dt_s = float(control_period_s)
        self._predict = rk4_step_function(self.dt_s, 1, tuple(spin_ccw))
        # Mean over one period of a first-order lag starting at u_eff and driven to u_cmd.
        lag = math.exp(-self.dt_s / motor_time_constant_s) if motor_time_constant_s > 0 else 0.0
        self._lag_end = 1.0 - lag
        self._lag_mean = 1.0 - (motor_time_constant_s / self.dt_s) * (1.0 - lag) if motor_time_constant_s > 0 else 1.0
        self._alpha_f = 1.0 - math.exp(-self.dt_s / force_time_constant_s)
        self._alpha_t = 1.0 - math.exp(-self.dt_s / torque_time_constant_s)
        self.max_force_n = float(max_force_n)
        self.max_torque_nm = float(max_torque_nm)
        self.reset()

    @classmethod
    def from_config(cls, config, vehicle) -> "DisturbanceObserver":
        """From the ``dob_*`` fields of an :class:`~onboard.control.nmpc.config.NmpcConfig`."""
        return cls(config.control_period_s, vehicle.at(vehicle.size_max_m).motor_time_constant_s,
                   config.dob_force_time_constant_s, config.dob_torque_time_constant_s, config.dob_max_force_n,
                   config.dob_max_torque_nm, vehicle.spin_ccw)

    def reset(self) -> None:
        self.force_enu_n = np.zeros(3)
        self.torque_flu_nm = np.zeros(3)
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None   # (state, params row, command)
        self._pending: tuple[np.ndarray, np.ndarray] | None = None
        self._u_eff: np.ndarray | None = None

    def update(self, state: np.ndarray, params_row: np.ndarray) -> None:
        """A new measurement; ``params_row`` is the model now (stage 0, without the estimate)."""
        if not (np.all(np.isfinite(state)) and np.all(np.isfinite(params_row))):
            self._prev = self._pending = None     # skip it; restart from the next good one
            return
        if self._prev is not None:
            x_prev, p_prev, u_cmd = self._prev
            u_mean = self._u_eff + self._lag_mean * (u_cmd - self._u_eff)
            self._u_eff = self._u_eff + self._lag_end * (u_cmd - self._u_eff)
            x_pred = np.asarray(self._predict(x_prev, u_mean, p_prev)).ravel()
            mass = p_prev[0]
            inertia = inertia_matrices(p_prev[None, :])[0]
            force = mass * (state[3:6] - x_pred[3:6]) / self.dt_s
            torque = inertia @ (state[10:13] - x_pred[10:13]) / self.dt_s
            self.force_enu_n = _clip_norm(self.force_enu_n + self._alpha_f * (force - self.force_enu_n),
                                          self.max_force_n)
            self.torque_flu_nm = _clip_norm(self.torque_flu_nm + self._alpha_t * (torque - self.torque_flu_nm),
                                            self.max_torque_nm)
        self._pending = (np.array(state, dtype=float), np.array(params_row, dtype=float))

    def commanded(self, thrusts_n: np.ndarray) -> None:
        """The thrusts sent after the last :meth:`update` (held until the next one)."""
        if self._pending is None:
            return
        x, p = self._pending
        u = np.array(thrusts_n, dtype=float)
        if self._u_eff is None:
            self._u_eff = u.copy()      # assume the motors are where the first command asks
        self._prev = (x, p, u)


class WithDisturbanceObserver:
    """Any :class:`~onboard.control.base.Controller` made offset-free through the f_ext / τ_ext of
    its stage parameters (the baselines consume them in their position and attitude laws)."""

    def __init__(self, inner, observer: DisturbanceObserver):
        self.inner = inner
        self.observer = observer
        self.name = inner.name

    def reset(self) -> None:
        self.inner.reset()
        self.observer.reset()

    def step(self, t_s: float, state: np.ndarray, ref, stage_params: np.ndarray):
        obs = self.observer
        obs.update(state, stage_params[0])
        out = self.inner.step(t_s, state, ref, add_estimate(stage_params, obs.force_enu_n, obs.torque_flu_nm))
        obs.commanded(out.thrusts_n)
        return out


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= limit else v * (limit / n)


def correct_reference(params: np.ndarray, quat_ref: np.ndarray, u_ref: np.ndarray, force_enu_n: np.ndarray,
                      torque_flu_nm: np.ndarray, spin_ccw, thrust_min_n: float, thrust_max_n: float):
    """(quat_ref', u_ref') that hold the reference against the estimated force and torque.

    ``params`` (N+1, N_PARAMS), ``quat_ref`` (N+1, 4), ``u_ref`` (N, 4). The thrust vector of each
    stage, T_ref z_ref, becomes T_ref z_ref − f̂: the attitude is tilted by the smallest rotation
    from z_ref to the new direction and the thrusts re-allocated for (‖·‖, τ_ref − τ̂).
    """
    n = u_ref.shape[0]
    h = allocation_matrices(params, spin_signs(spin_ccw))
    u_all = np.vstack([u_ref, u_ref[-1:]])                  # the terminal stage keeps the last thrust
    wrench = np.einsum("mij,mj->mi", h, u_all)
    w, x, y, z = quat_ref.T
    z_ref = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)
    f_req = wrench[:, :1] * z_ref - force_enu_n
    thrust = np.linalg.norm(f_req, axis=1)
    z_new = f_req / thrust[:, None]
    axis = np.cross(z_ref, z_new)
    s = np.linalg.norm(axis, axis=1)
    c = np.einsum("mi,mi->m", z_ref, z_new)
    half = 0.5 * np.arctan2(s, c)
    unit = np.divide(axis, s[:, None], out=np.zeros_like(axis), where=s[:, None] > 1e-12)
    q_rot = np.column_stack([np.cos(half), np.sin(half)[:, None] * unit])
    q_new = _quat_mul(q_rot, quat_ref)
    wrench_new = np.column_stack([thrust, wrench[:, 1:] - torque_flu_nm])
    u_new = np.linalg.solve(h, wrench_new[:, :, None])[:, :, 0]
    return q_new, np.clip(u_new[:n], thrust_min_n, thrust_max_n)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.column_stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw])


def add_estimate(params: np.ndarray, force_enu_n: np.ndarray, torque_flu_nm: np.ndarray) -> np.ndarray:
    """A copy of the stage parameters with the estimate added to f_ext and τ_ext on every stage."""
    out = params.copy()
    out[:, layout.SL_F_EXT] += force_enu_n
    out[:, layout.SL_TAU_EXT] += torque_flu_nm
    return out
