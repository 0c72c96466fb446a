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

import casadi as ca
import numpy as np

from onboard.control.kernels import MAX_ROWS, Kernel, clip, kernel, on_warm_up, over_rows
from onboard.control.trajectories.flatness import (
    allocation_matrices,
    allocation_rows_sx,
    inertia_matrices,
    solve_allocation_sx,
)
from onboard.model import layout
from onboard.model.allocation import spin_signs
from onboard.model.dynamics import DEFAULT_SPIN_CCW, rk4_variable_step_function


class DisturbanceObserver:
    """Low-pass filtered acceleration residual → (f_ext ENU [N], τ_ext FLU [N·m])."""

    def __init__(self, control_period_s: float, motor_time_constant_s: float, force_time_constant_s: float = 0.2,
                 torque_time_constant_s: float = 0.2, max_force_n: float = 5.0, max_torque_nm: float = 0.3,
                 spin_ccw=DEFAULT_SPIN_CCW):
        self.dt_s = float(control_period_s)        # the nominal step interval (used when none is measured)
        self.motor_time_constant_s = float(motor_time_constant_s)
        self.force_time_constant_s = float(force_time_constant_s)
        self.torque_time_constant_s = float(torque_time_constant_s)
        self.max_force_n = float(max_force_n)
        self.max_torque_nm = float(max_torque_nm)
        # One RK4 step with its length as an input, evaluated through a zero-copy buffer.
        self._fn = rk4_variable_step_function("dob_rk4", spin_ccw)
        self._x, self._u = np.zeros(layout.N_STATES), np.zeros(layout.N_INPUTS)
        self._p, self._h, self._out = np.zeros(layout.N_PARAMS), np.zeros(1), np.zeros(layout.N_STATES)
        self._buf, self._eval = self._fn.buffer()
        for i, arr in enumerate((self._x, self._u, self._p, self._h)):
            self._buf.set_arg(i, memoryview(arr))
        self._buf.set_res(0, memoryview(self._out))
        self.reset()

    def _factors(self, dt_s: float) -> tuple[float, float, float, float]:
        """(lag_end, lag_mean, alpha_f, alpha_t) for one interval of ``dt_s``."""
        tau = self.motor_time_constant_s
        lag = math.exp(-dt_s / tau) if tau > 0 else 0.0
        lag_mean = 1.0 - (tau / dt_s) * (1.0 - lag) if tau > 0 else 1.0
        return (1.0 - lag, lag_mean, 1.0 - math.exp(-dt_s / self.force_time_constant_s),
                1.0 - math.exp(-dt_s / self.torque_time_constant_s))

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

    def update(self, state: np.ndarray, params_row: np.ndarray, dt_s: float | None = None) -> None:
        """A new measurement ``dt_s`` after the previous one (default: the nominal period; the
        service's loop steps on the state stream, so the interval varies); ``params_row`` is the
        model now (stage 0, without the estimate)."""
        if not (np.isfinite(state).all() and np.isfinite(params_row).all()):
            self._prev = self._pending = None     # skip it; restart from the next good one
            return
        dt = self.dt_s if dt_s is None or not math.isfinite(dt_s) else float(dt_s)
        if self._prev is not None and dt > 1e-4:
            x_prev, p_prev, u_cmd = self._prev
            lag_end, lag_mean, alpha_f, alpha_t = self._factors(dt)
            # the motor lag over the interval, in plain floats (4 values: numpy calls cost more)
            u_eff = self._u_eff.tolist()
            u_c = u_cmd.tolist()
            self._u[:] = [e + lag_mean * (c - e) for e, c in zip(u_eff, u_c)]
            self._u_eff = np.array([e + lag_end * (c - e) for e, c in zip(u_eff, u_c)])
            np.copyto(self._x, x_prev)
            np.copyto(self._p, p_prev)
            self._h[0] = dt
            self._eval()
            force, torque = filter_step(self.force_enu_n.tolist(), self.torque_flu_nm.tolist(), p_prev.tolist(),
                                        state.tolist(), self._out.tolist(), dt, alpha_f, alpha_t,
                                        self.max_force_n, self.max_torque_nm)
            self.force_enu_n, self.torque_flu_nm = np.array(force), np.array(torque)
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


def filter_step(force: list, torque: list, params_row: list, state: list, predicted: list, dt: float,
                alpha_f: float, alpha_t: float, max_force_n: float, max_torque_nm: float) -> tuple[list, list]:
    """One update of the estimate (f̂, τ̂) from the measured and predicted states, in plain floats
    on 3-vectors (the reference form is :func:`filter_step_numpy`)."""
    mass = params_row[0]
    jxx, jyy, jzz, jxy, jxz, jyz = params_row[layout.SL_INERTIA]
    dvx, dvy, dvz = state[3] - predicted[3], state[4] - predicted[4], state[5] - predicted[5]
    dwx, dwy, dwz = state[10] - predicted[10], state[11] - predicted[11], state[12] - predicted[12]
    f_res = (mass * dvx / dt, mass * dvy / dt, mass * dvz / dt)
    t_res = ((jxx * dwx + jxy * dwy + jxz * dwz) / dt, (jxy * dwx + jyy * dwy + jyz * dwz) / dt,
             (jxz * dwx + jyz * dwy + jzz * dwz) / dt)
    f = [e + alpha_f * (r - e) for e, r in zip(force, f_res)]
    t = [e + alpha_t * (r - e) for e, r in zip(torque, t_res)]
    return _clip_norm_floats(f, max_force_n), _clip_norm_floats(t, max_torque_nm)


def _clip_norm_floats(v: list, limit: float) -> list:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return v if n <= limit else [x * (limit / n) for x in v]


def filter_step_numpy(force: np.ndarray, torque: np.ndarray, params_row: np.ndarray, state: np.ndarray,
                      predicted: np.ndarray, dt: float, alpha_f: float, alpha_t: float, max_force_n: float,
                      max_torque_nm: float) -> tuple[np.ndarray, np.ndarray]:
    """Reference form of :func:`filter_step` (numpy)."""
    mass = params_row[0]
    inertia = inertia_matrices(params_row[None, :])[0]
    f_res = mass * (state[3:6] - predicted[3:6]) / dt
    t_res = inertia @ (state[10:13] - predicted[10:13]) / dt
    return (_clip_norm(force + alpha_f * (f_res - force), max_force_n),
            _clip_norm(torque + alpha_t * (t_res - torque), max_torque_nm))


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= limit else v * (limit / n)


def correct_reference(params: np.ndarray, quat_ref: np.ndarray, u_ref: np.ndarray, force_enu_n: np.ndarray,
                      torque_flu_nm: np.ndarray, spin_ccw, thrust_min_n: float, thrust_max_n: float):
    """(quat_ref', u_ref') that hold the reference against the estimated force and torque.

    ``params`` (N+1, N_PARAMS), ``quat_ref`` (N+1, 4), ``u_ref`` (N, 4). The thrust vector of each
    stage, T_ref z_ref, becomes T_ref z_ref − f̂: the attitude is tilted by the smallest rotation
    from z_ref to the new direction and the thrusts re-allocated for (‖·‖, τ_ref − τ̂). The
    terminal stage keeps the last thrust. A CasADi kernel (onboard/control/kernels.py); the
    reference form is :func:`correct_reference_numpy`.
    """
    n = u_ref.shape[0]
    m = params.shape[0]
    if quat_ref.shape != (m, 4) or u_ref.shape != (m - 1, 4) or params.shape[1] != layout.N_PARAMS or m > MAX_ROWS:
        return correct_reference_numpy(params, quat_ref, u_ref, force_enu_n, torque_flu_nm, spin_ccw,
                                       thrust_min_n, thrust_max_n)     # numpy says what does not fit
    k = _correct_kernel(m)
    u_all = k.inputs[2]
    u_all[:n] = u_ref
    u_all[n] = u_ref[-1]
    q_new, u_new = k(params, quat_ref, u_all, force_enu_n, torque_flu_nm, spin_signs(spin_ccw),
                     thrust_min_n, thrust_max_n)
    return q_new.copy(), u_new[:n].copy()


def _correct_stage_function() -> ca.Function:
    """:func:`correct_reference_numpy` for one stage, as scalar SX."""
    p, q, u = ca.SX.sym("p", layout.N_PARAMS), ca.SX.sym("q", 4), ca.SX.sym("u", 4)
    f_hat, tau_hat, spin = ca.SX.sym("f", 3), ca.SX.sym("tau", 3), ca.SX.sym("spin", 4)
    lo, hi = ca.SX.sym("lo"), ca.SX.sym("hi")
    rows = allocation_rows_sx(p, spin)
    thrust_ref = u[0] + u[1] + u[2] + u[3]
    torque_ref = [row[0] * u[0] + row[1] * u[1] + row[2] * u[2] + row[3] * u[3] for row in rows]
    w, x, y, z = q[0], q[1], q[2], q[3]
    z_ref = [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]   # the third column of R(q)
    f_req = [thrust_ref * z_ref[i] - f_hat[i] for i in range(3)]
    thrust = ca.sqrt(f_req[0] * f_req[0] + f_req[1] * f_req[1] + f_req[2] * f_req[2])
    z_new = [f_req[i] / thrust for i in range(3)]
    axis = [z_ref[1] * z_new[2] - z_ref[2] * z_new[1], z_ref[2] * z_new[0] - z_ref[0] * z_new[2],
            z_ref[0] * z_new[1] - z_ref[1] * z_new[0]]
    s = ca.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    c = z_ref[0] * z_new[0] + z_ref[1] * z_new[1] + z_ref[2] * z_new[2]
    half = 0.5 * ca.atan2(s, c)
    unit = [ca.if_else(s > 1e-12, axis[i] / s, 0.0) for i in range(3)]   # no rotation: no axis
    q_rot = ca.vertcat(ca.cos(half), *(ca.sin(half) * unit[i] for i in range(3)))
    wrench_new = ca.vertcat(thrust, *(torque_ref[i] - tau_hat[i] for i in range(3)))
    u_new = [clip(t, lo, hi) for t in solve_allocation_sx(p, spin, wrench_new)]
    return ca.Function("correct_reference_stage", [p, q, u, f_hat, tau_hat, spin, lo, hi],
                       [_quat_mul(q_rot.T, q.T).T, ca.vertcat(*u_new)])


def _correct_kernel(m: int) -> Kernel:
    def build():
        fn = over_rows(_correct_stage_function(), m, [False] * 3 + [True] * 5)
        return fn, [(m, layout.N_PARAMS), (m, 4), (m, 4), (3,), (3,), (4,), (), ()], [(m, 4), (m, 4)]
    return kernel(("correct_reference", m), build)


on_warm_up(_correct_kernel)


def correct_reference_numpy(params: np.ndarray, quat_ref: np.ndarray, u_ref: np.ndarray, force_enu_n: np.ndarray,
                      torque_flu_nm: np.ndarray, spin_ccw, thrust_min_n: float, thrust_max_n: float):
    """Reference form of :func:`correct_reference` (vectorised numpy)."""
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


def _quat_mul(a, b):
    """Row-wise Hamilton products of (M, 4) arrays (numpy, or 1×4 SX rows)."""
    aw, ax, ay, az = (a[:, i] for i in range(4))
    bw, bx, by, bz = (b[:, i] for i in range(4))
    cols = [aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw]
    return np.column_stack(cols) if isinstance(a, np.ndarray) else ca.horzcat(*cols)


def add_estimate(params: np.ndarray, force_enu_n: np.ndarray, torque_flu_nm: np.ndarray) -> np.ndarray:
    """A copy of the stage parameters with the estimate added to f_ext and τ_ext on every stage."""
    out = params.copy()
    out[:, layout.SL_F_EXT] += force_enu_n
    out[:, layout.SL_TAU_EXT] += torque_flu_nm
    return out
