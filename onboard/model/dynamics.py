"""Rigid-body dynamics of eq. 7-8, defined ONCE symbolically, used in two forms.

- Symbolic: :func:`xdot_expr` builds CasADi expressions (SX or MX) for the NMPC.
- Numeric: :func:`continuous_dynamics` and :func:`rk4_step_function` wrap the same expression
  in CasADi Functions that the simulator calls with numpy arrays.

State x = [pos_enu_m(3), vel_enu_m_s(3), quat_wxyz(4) body FLU→world ENU, rate_flu_rad_s(3)],
input u = rotor thrusts (4, N), parameters p as in :mod:`onboard.model.layout`.

    ṗ = v
    v̇ = (T z_B + f_drag + f_ext) / m + g,      g = (0, 0, -9.81), f_drag = -R D Rᵀ v
    q̇ = ½ q ⊗ (0, ω)
    ω̇ = J⁻¹ (τ − ω × J ω + τ_ext)
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca

from onboard.model import layout
from onboard.model.allocation import spin_signs
from onboard.model.vehicle import GRAVITY_M_S2

DEFAULT_SPIN_CCW = (True, False, True, False)


def quat_to_rot(q):
    """Rotation matrix (body → world) of a [w, x, y, z] quaternion, as a CasADi 3x3."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def quat_mul(a, b):
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return ca.vertcat(
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def inertia_matrix(p):
    jxx, jyy, jzz, jxy, jxz, jyz = (p[i] for i in range(layout.SL_INERTIA.start, layout.SL_INERTIA.stop))
    return ca.vertcat(ca.horzcat(jxx, jxy, jxz), ca.horzcat(jxy, jyy, jyz), ca.horzcat(jxz, jyz, jzz))


def wrench_expr(u, p, spin_ccw=DEFAULT_SPIN_CCW):
    """Collective thrust T (N) and body torque τ (N·m) from the four thrusts (eq. 9-10)."""
    s = spin_signs(spin_ccw)
    cog_x, cog_y = p[layout.IDX["cog_x_m"]], p[layout.IDX["cog_y_m"]]
    kappa = p[layout.IDX["kappa_m"]]
    thrust = u[0] + u[1] + u[2] + u[3]
    tau_x = 0
    tau_y = 0
    tau_z = 0
    for j in range(4):
        mx = p[layout.SL_MOTOR_XY.start + 2 * j]
        my = p[layout.SL_MOTOR_XY.start + 2 * j + 1]
        tau_x = tau_x + (my - cog_y) * u[j]
        tau_y = tau_y - (mx - cog_x) * u[j]
        tau_z = tau_z + s[j] * kappa * u[j]
    return thrust, ca.vertcat(tau_x, tau_y, tau_z)


def xdot_expr(x, u, p, spin_ccw=DEFAULT_SPIN_CCW):
    """dx/dt as a CasADi expression. Works for SX and MX symbols."""
    vel = x[3:6]
    q = x[6:10]
    w = x[10:13]
    mass = p[0]
    rot = quat_to_rot(q)
    thrust, tau = wrench_expr(u, p, spin_ccw)
    drag = ca.diag(p[layout.SL_DRAG])
    f_drag = -rot @ (drag @ (rot.T @ vel))
    f_ext = p[layout.SL_F_EXT]
    tau_ext = p[layout.SL_TAU_EXT]
    acc = (thrust * rot[:, 2] + f_drag + f_ext) / mass + ca.vertcat(0, 0, -GRAVITY_M_S2)
    qdot = 0.5 * quat_mul(q, ca.vertcat(0, w))
    inertia = inertia_matrix(p)
    wdot = ca.solve(inertia, tau - ca.cross(w, inertia @ w) + tau_ext)
    return ca.vertcat(vel, acc, qdot, wdot)


def rk4_expr(x, u, p, dt_s, substeps: int = 1, normalize_quat: bool = True, spin_ccw=DEFAULT_SPIN_CCW):
    """Explicit RK4 over dt_s with the input held, as an expression (used by NMPC and sim)."""
    h = dt_s / substeps
    for _ in range(substeps):
        k1 = xdot_expr(x, u, p, spin_ccw)
        k2 = xdot_expr(x + h / 2 * k1, u, p, spin_ccw)
        k3 = xdot_expr(x + h / 2 * k2, u, p, spin_ccw)
        k4 = xdot_expr(x + h * k3, u, p, spin_ccw)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if normalize_quat:
            q = x[6:10]
            x = ca.vertcat(x[0:6], q / ca.norm_2(q), x[10:13])
    return x


@lru_cache(maxsize=None)
def continuous_dynamics(spin_ccw=DEFAULT_SPIN_CCW) -> ca.Function:
    x = ca.SX.sym("x", layout.N_STATES)
    u = ca.SX.sym("u", layout.N_INPUTS)
    p = ca.SX.sym("p", layout.N_PARAMS)
    return ca.Function("ringrotor_xdot", [x, u, p], [xdot_expr(x, u, p, spin_ccw)], ["x", "u", "p"], ["xdot"])


@lru_cache(maxsize=None)
def rk4_variable_step_function(name: str, spin_ccw=DEFAULT_SPIN_CCW) -> ca.Function:
    """x_next = F(x, u, p, h): one RK4 step of length ``h`` (an input), quaternion renormalised.
    For the onboard estimators that step by measured intervals (disturbance observer, delay
    compensation); evaluate it through ``Function.buffer()`` on preallocated arrays."""
    x = ca.SX.sym("x", layout.N_STATES)
    u = ca.SX.sym("u", layout.N_INPUTS)
    p = ca.SX.sym("p", layout.N_PARAMS)
    h = ca.SX.sym("h")
    return ca.Function(name, [x, u, p, h], [rk4_expr(x, u, p, h, 1, True, tuple(spin_ccw))])


def rk4_step_function(dt_s: float, substeps: int = 1, spin_ccw=DEFAULT_SPIN_CCW) -> ca.Function:
    """x_next = F(x, u, p): one RK4 step, quaternion renormalised. For the simulator."""
    x = ca.SX.sym("x", layout.N_STATES)
    u = ca.SX.sym("u", layout.N_INPUTS)
    p = ca.SX.sym("p", layout.N_PARAMS)
    return ca.Function("ringrotor_rk4", [x, u, p], [rk4_expr(x, u, p, dt_s, substeps, True, spin_ccw)],
                       ["x", "u", "p"], ["x_next"])
