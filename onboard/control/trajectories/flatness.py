"""Differential flatness: flat outputs → attitude, body rates, angular acceleration, rotor thrusts.

Mellinger & Kumar 2011, with the yaw construction and rotor-drag terms of Faessler et al. 2018.
Dynamics as in :mod:`onboard.model.dynamics`: m a = T z_B − R D Rᵀ v + f_ext + m g, g = (0, 0, −9.81).

- Thrust direction: z_B ∥ α = a − g − f_ext/m + (d_xy/m) v, d_xy = (d_x + d_y)/2 (exact when
  d_x = d_y, as in the default model; without drag and f_ext it is z_B ∥ a − g).
- Heading (Faessler 2018): x_B = (y_C × z_B)/‖y_C × z_B‖, y_C = (−sin ψ, cos ψ, 0); y_B = z_B × x_B.
- Collective thrust: T = z_Bᵀ (m (a − g) − f_ext) + d_z z_Bᵀ v.
- Body rates from ż_B (jerk): ω_x = −y_Bᵀ ż_B, ω_y = x_Bᵀ ż_B; ω_z from the yaw constraint
  x_Bᵀ y_C = 0: ω_z = (ω_y z_Bᵀ y_C + ψ̇ x_Bᵀ x_C) / y_Bᵀ y_C.
- Angular acceleration from z̈_B (snap) and ψ̈ by differentiating the same relations.
- Torque τ = J ω̇ + ω × J ω − τ_ext, and rotor thrusts t = H⁻¹ [T, τ] per stage.

Two forms of the same math. :func:`flat_state_numpy` and :func:`rotor_thrusts_numpy` are the
readable reference forms, vectorised over samples with vectors as component-first (3, M) arrays.
:func:`flat_state` and :func:`rotor_thrusts` (what the onboard loop calls every 10 ms on M = N+1
= 21 samples) evaluate the same operations per sample as CasADi kernels
(onboard/control/kernels.py), several times faster than numpy on arrays that small; tests hold
the two forms to the same numbers, degenerate inputs (inf/nan where numpy gives them) included.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from onboard.control.kernels import MAX_ROWS, Kernel, clip, kernel, on_warm_up, over_rows
from onboard.control.trajectories.template import FlatOutputs
from onboard.model import layout
from onboard.model.vehicle import GRAVITY_M_S2

_E = layout.IDX
_J_ORDER = layout.SL_INERTIA.start + np.array([0, 3, 4, 3, 1, 5, 4, 5, 2])   # full 3x3 from 6 entries


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def normalize_derivs(u, du, ddu):
    """n = u/‖u‖ and its first two time derivatives, from u, u̇, ü (component-first arrays)."""
    r = np.sqrt(_dot(u, u))
    n = u / r
    dr = _dot(n, du)
    dn = (du - dr * n) / r
    ddr = _dot(dn, du) + _dot(n, ddu)
    ddn = (ddu - ddr * n - 2.0 * dr * dn) / r
    return n, dn, ddn


def body_axes(z_b: np.ndarray, yaw_rad) -> tuple[np.ndarray, np.ndarray]:
    """x_B, y_B (component-first) for the thrust direction z_B and yaw ψ (Faessler 2018)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    u = np.array([c * z_b[2], s * z_b[2], -s * z_b[1] - c * z_b[0]])   # y_C × z_B
    x_b = u / np.sqrt(_dot(u, u))
    return x_b, _cross(z_b, x_b)


def body_rates(x, y, z, dz, ddz, cos_yaw, sin_yaw, dyaw, ddyaw) -> tuple:
    """(ω_x, ω_y, ω_z, ω̇_x, ω̇_y, ω̇_z) from the body axes, ż_B, z̈_B and the yaw (module docstring).

    Plain arithmetic on the components u[0], u[1], u[2] of each vector: the numpy form passes
    component-first (3, M) arrays, the CasADi kernel lists of SX scalars."""
    cy, sy = cos_yaw, sin_yaw

    def dot_xc(u):                                            # uᵀ x_C, x_C = (cos ψ, sin ψ, 0)
        return u[0] * cy + u[1] * sy

    def dot_yc(u):                                            # uᵀ y_C, y_C = (−sin ψ, cos ψ, 0)
        return u[1] * cy - u[0] * sy

    wx, wy = -_dot(y, dz), _dot(x, dz)
    zy, xx, yy = dot_yc(z), dot_xc(x), dot_yc(y)
    wz = (wy * zy + dyaw * xx) / yy
    # z̈_B = (ω̇_y + ω_x ω_z) x_B + (ω_y ω_z − ω̇_x) y_B − (ω_x² + ω_y²) z_B
    dwx = wy * wz - _dot(y, ddz)
    dwy = _dot(x, ddz) - wx * wz
    # d/dt of ω_z (y_Bᵀy_C) = ω_y (z_Bᵀy_C) + ψ̇ (x_Bᵀx_C), with ẏ_C = −ψ̇ x_C, ẋ_C = ψ̇ y_C,
    # ẋ_B = ω_z y_B − ω_y z_B, ẏ_B = −ω_z x_B + ω_x z_B
    d_yy = -wz * dot_yc(x) + wx * zy - dyaw * dot_xc(y)
    d_zy = dot_yc(dz) - dyaw * dot_xc(z)
    d_xx = wz * dot_xc(y) - wy * dot_xc(z)
    dwz = (dwy * zy + wy * d_zy + ddyaw * xx + dyaw * d_xx - wz * d_yy) / yy
    return wx, wy, wz, dwx, dwy, dwz


def rot_to_quat(rot: np.ndarray, continuous: bool = False) -> np.ndarray:
    """(M, 4) [w, x, y, z] from (M, 3, 3) rotation matrices (Shepperd's method).

    Each quaternion has w >= 0; with ``continuous`` the signs are instead made continuous along
    the samples (only differs when a rotation passes 180°)."""
    r = rot
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    if np.all(tr > -0.5):                                   # fast path: rotation angle < 139°
        w4 = 2.0 * np.sqrt(1.0 + tr)
        q = np.empty((r.shape[0], 4))
        q[:, 0] = 0.25 * w4
        q[:, 1] = (r[:, 2, 1] - r[:, 1, 2]) / w4
        q[:, 2] = (r[:, 0, 2] - r[:, 2, 0]) / w4
        q[:, 3] = (r[:, 1, 0] - r[:, 0, 1]) / w4
        return q
    cand = np.stack([
        [1 + tr, r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]],
        [r[:, 2, 1] - r[:, 1, 2], 1 + 2 * r[:, 0, 0] - tr, r[:, 0, 1] + r[:, 1, 0], r[:, 0, 2] + r[:, 2, 0]],
        [r[:, 0, 2] - r[:, 2, 0], r[:, 0, 1] + r[:, 1, 0], 1 + 2 * r[:, 1, 1] - tr, r[:, 1, 2] + r[:, 2, 1]],
        [r[:, 1, 0] - r[:, 0, 1], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 2] + r[:, 2, 1], 1 + 2 * r[:, 2, 2] - tr],
    ])                                                       # (4 cases, 4 comps, M)
    best = np.argmax(np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]]), axis=0)
    q = cand[best, :, np.arange(r.shape[0])]                # (M, 4), case `best` ∝ q_best · q
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    if continuous and q.shape[0] > 1:
        flips = np.sign(np.sum(q[1:] * q[:-1], axis=1))
        q[1:] *= np.cumprod(np.where(flips == 0, 1.0, flips))[:, None]
    return q


def inertia_matrices(params: np.ndarray) -> np.ndarray:
    """(M, 3, 3) inertia about the COG from stage parameter rows."""
    return params[:, _J_ORDER].reshape(-1, 3, 3)


def allocation_matrices(params: np.ndarray, spin_signs: np.ndarray) -> np.ndarray:
    """(M, 4, 4) allocation H with [T, τ] = H t from stage parameter rows (as allocation.py)."""
    m = params.shape[0]
    xy = params[:, layout.SL_MOTOR_XY].reshape(m, 4, 2)
    h = np.empty((m, 4, 4))
    h[:, 0] = 1.0
    h[:, 1] = xy[:, :, 1] - params[:, _E["cog_y_m"], None]
    h[:, 2] = params[:, _E["cog_x_m"], None] - xy[:, :, 0]
    h[:, 3] = params[:, _E["kappa_m"], None] * spin_signs[None, :]
    return h


@dataclass
class FlatState:
    """Full state and wrench along a flat trajectory. Shapes (M, …)."""

    rot: np.ndarray                  # (M, 3, 3) body FLU → world ENU
    quat_wxyz: np.ndarray            # (M, 4), sign continuous along the samples
    rate_flu_rad_s: np.ndarray       # (M, 3)
    ang_acc_flu_rad_s2: np.ndarray   # (M, 3)
    thrust_n: np.ndarray             # (M,) collective
    torque_flu_nm: np.ndarray        # (M, 3)


def flat_state_numpy(flat: FlatOutputs, params: np.ndarray, use_drag: bool = True) -> FlatState:
    """Reference form of :func:`flat_state` (vectorised numpy)."""
    mass = params[:, _E["mass_kg"]]
    drag = params[:, layout.SL_DRAG].T if use_drag else np.zeros((3, mass.shape[0]))
    d_xy = 0.5 * (drag[0] + drag[1]) / mass
    v, a, j, s = flat.vel_enu_m_s.T, flat.acc_enu_m_s2.T, flat.jerk_enu_m_s3.T, flat.snap_enu_m_s4.T
    mg = a * mass - params[:, layout.SL_F_EXT].T              # m (a − g) − f_ext
    mg[2] += GRAVITY_M_S2 * mass
    z, dz, ddz = normalize_derivs(mg / mass + d_xy * v, j + d_xy * a, s + d_xy * j)
    yaw, dyaw, ddyaw = flat.yaw_rad, flat.yaw_rate_rad_s, flat.yaw_acc_rad_s2
    x, y = body_axes(z, yaw)
    wx, wy, wz, dwx, dwy, dwz = body_rates(x, y, z, dz, ddz, np.cos(yaw), np.sin(yaw), dyaw, ddyaw)
    rot = np.stack([x.T, y.T, z.T], axis=2)
    rate = np.array([wx, wy, wz])
    ang_acc = np.array([dwx, dwy, dwz]).T
    thrust = _dot(z, mg) + drag[2] * _dot(z, v)
    inertia = inertia_matrices(params)
    j_w = np.einsum("mij,jm->im", inertia, rate)
    torque = np.einsum("mij,mj->mi", inertia, ang_acc) + _cross(rate, j_w).T - params[:, layout.SL_TAU_EXT]
    return FlatState(rot, rot_to_quat(rot, continuous=True), rate.T, ang_acc, thrust, torque)


def rotor_thrusts_numpy(params: np.ndarray, thrust_n: np.ndarray, torque_flu_nm: np.ndarray,
                        spin_signs: np.ndarray, thrust_min_n: float, thrust_max_n: float) -> np.ndarray:
    """Reference form of :func:`rotor_thrusts` (batched ``np.linalg.solve``)."""
    wrench = np.column_stack([thrust_n, torque_flu_nm])[:, :, None]
    t = np.linalg.solve(allocation_matrices(params, spin_signs), wrench)[:, :, 0]
    return np.clip(t, thrust_min_n, thrust_max_n)


# ------------------------------------------------------------------ fast forms (CasADi)
def _stage_flat_function() -> ca.Function:
    """The math of :func:`flat_state_numpy` for one sample, as scalar SX (see onboard/control/kernels.py)."""
    p = ca.SX.sym("p", layout.N_PARAMS)
    v, a, j, s = (ca.SX.sym(n, 3) for n in ("v", "a", "j", "s"))
    yaw, dyaw, ddyaw, drag_on = (ca.SX.sym(n) for n in ("yaw", "dyaw", "ddyaw", "use_drag"))
    mass = p[_E["mass_kg"]]
    drx, dry, drz = (ca.if_else(drag_on, p[layout.SL_DRAG.start + i], 0.0) for i in range(3))
    d_xy = 0.5 * (drx + dry) / mass
    f_ext = [p[layout.SL_F_EXT.start + i] for i in range(3)]
    mg = [a[i] * mass - f_ext[i] for i in range(3)]           # m (a − g) − f_ext
    mg[2] = mg[2] + GRAVITY_M_S2 * mass
    u = [mg[i] / mass + d_xy * v[i] for i in range(3)]
    du = [j[i] + d_xy * a[i] for i in range(3)]
    ddu = [s[i] + d_xy * j[i] for i in range(3)]

    dot = _dot

    def cross(x, y):                                           # _cross for lists of SX
        return [x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]]

    r = ca.sqrt(dot(u, u))                                     # normalize_derivs
    z = [u[i] / r for i in range(3)]
    dr = dot(z, du)
    dz = [(du[i] - dr * z[i]) / r for i in range(3)]
    ddr = dot(dz, du) + dot(z, ddu)
    ddz = [(ddu[i] - ddr * z[i] - 2.0 * dr * dz[i]) / r for i in range(3)]
    cy, sy = ca.cos(yaw), ca.sin(yaw)                          # body_axes
    w = [cy * z[2], sy * z[2], -sy * z[1] - cy * z[0]]
    nw = ca.sqrt(dot(w, w))
    x = [w[i] / nw for i in range(3)]
    y = cross(z, x)
    wx, wy, wz, dwx, dwy, dwz = body_rates(x, y, z, dz, ddz, cy, sy, dyaw, ddyaw)
    rate, ang_acc = [wx, wy, wz], [dwx, dwy, dwz]
    thrust = dot(z, mg) + drz * dot(z, v)
    jxx, jyy, jzz, jxy, jxz, jyz = (p[layout.SL_INERTIA.start + i] for i in range(6))
    inertia = [[jxx, jxy, jxz], [jxy, jyy, jyz], [jxz, jyz, jzz]]
    j_w = [inertia[i][0] * wx + inertia[i][1] * wy + inertia[i][2] * wz for i in range(3)]
    gyro = cross(rate, j_w)
    torque = [inertia[i][0] * dwx + inertia[i][1] * dwy + inertia[i][2] * dwz + gyro[i]
              - p[layout.SL_TAU_EXT.start + i] for i in range(3)]
    rot = [x[0], y[0], z[0], x[1], y[1], z[1], x[2], y[2], z[2]]   # row-major (columns x_B, y_B, z_B)
    # rot_to_quat's fast path (the caller takes the slow one when a trace is <= -0.5)
    tr = rot[0] + rot[4] + rot[8]
    w4 = 2.0 * ca.sqrt(1.0 + tr)
    quat = [0.25 * w4, (rot[7] - rot[5]) / w4, (rot[2] - rot[6]) / w4, (rot[3] - rot[1]) / w4]
    return ca.Function("flat_state_stage", [p, v, a, j, s, yaw, dyaw, ddyaw, drag_on],
                       [ca.vertcat(*rot), ca.vertcat(*quat), ca.vertcat(*rate), ca.vertcat(*ang_acc), thrust,
                        ca.vertcat(*torque), tr])


def _flat_kernel(m: int) -> Kernel:
    def build():
        fn = over_rows(_stage_flat_function(), m, [False] * 8 + [True])
        return fn, [(m, layout.N_PARAMS)] + [(m, 3)] * 4 + [(m,)] * 3 + [()], \
            [(m, 3, 3), (m, 4), (m, 3), (m, 3), (m,), (m, 3), (m,)]
    return kernel(("flat_state", m), build)


def flat_state(flat: FlatOutputs, params: np.ndarray, use_drag: bool = True) -> FlatState:
    """State, collective thrust and torque along ``flat``; ``params`` (M, N_PARAMS) per sample.

    The math of :func:`flat_state_numpy` (the module docstring), evaluated as a CasADi kernel."""
    m = params.shape[0]
    if flat.yaw_rad.shape != (m,) or params.shape != (m, layout.N_PARAMS) or not 0 < m <= MAX_ROWS:
        return flat_state_numpy(flat, params, use_drag)          # numpy says what does not fit
    rot, quat, rate, ang_acc, thrust, torque, trace = _flat_kernel(m)(
        params, flat.vel_enu_m_s, flat.acc_enu_m_s2, flat.jerk_enu_m_s3, flat.snap_enu_m_s4, flat.yaw_rad,
        flat.yaw_rate_rad_s, flat.yaw_acc_rad_s2, 1.0 if use_drag else 0.0)
    rot = rot.copy()
    quat = quat.copy() if trace.min() > -0.5 else rot_to_quat(rot, continuous=True)   # a rotation > 139°
    return FlatState(rot, quat, rate.copy(), ang_acc.copy(), thrust.copy(), torque.copy())


def _stage_thrusts_function() -> ca.Function:
    """:func:`rotor_thrusts_numpy` for one stage as scalar SX: t₀ = T − t₁ − t₂ − t₃ from the
    first row of H (all ones), the remaining 3×3 system by Cramer's rule, then the clip."""
    p = ca.SX.sym("p", layout.N_PARAMS)
    wrench = ca.SX.sym("wrench", 4)
    spin = ca.SX.sym("spin", 4)
    lo, hi = ca.SX.sym("lo"), ca.SX.sym("hi")
    t = ca.vertcat(*(clip(ti, lo, hi) for ti in solve_allocation_sx(p, spin, wrench)))
    return ca.Function("rotor_thrusts_stage", [p, wrench, spin, lo, hi], [t])


def allocation_rows_sx(p, spin) -> list[list]:
    """Rows 1-3 of :func:`allocation_matrices` (row 0 is all ones) for one stage's ``p`` (SX)."""
    mx = [p[layout.SL_MOTOR_XY.start + 2 * k] for k in range(4)]
    my = [p[layout.SL_MOTOR_XY.start + 2 * k + 1] for k in range(4)]
    cog_x, cog_y, kappa = p[_E["cog_x_m"]], p[_E["cog_y_m"]], p[_E["kappa_m"]]
    return [[my[k] - cog_y for k in range(4)], [cog_x - mx[k] for k in range(4)], [kappa * spin[k] for k in range(4)]]


def solve_allocation_sx(p, spin, wrench) -> list:
    """t with H t = wrench for one stage's parameters ``p`` (SX), H as :func:`allocation_matrices`."""
    rows = allocation_rows_sx(p, spin)
    e = [[row[k] - row[0] for k in (1, 2, 3)] for row in rows]   # Σ_{k≥1} (h_k − h_0) t_k = τ − h_0 T
    rhs = [wrench[i + 1] - rows[i][0] * wrench[0] for i in range(3)]
    cof = [[e[(j + 1) % 3][(i + 1) % 3] * e[(j + 2) % 3][(i + 2) % 3]
            - e[(j + 1) % 3][(i + 2) % 3] * e[(j + 2) % 3][(i + 1) % 3] for j in range(3)] for i in range(3)]  # adj(e)
    det = e[0][0] * cof[0][0] + e[0][1] * cof[1][0] + e[0][2] * cof[2][0]
    t = [(cof[i][0] * rhs[0] + cof[i][1] * rhs[1] + cof[i][2] * rhs[2]) / det for i in range(3)]
    return [wrench[0] - t[0] - t[1] - t[2]] + t


def _thrusts_kernel(m: int) -> Kernel:
    def build():
        fn = over_rows(_stage_thrusts_function(), m, [False, False, True, True, True])
        return fn, [(m, layout.N_PARAMS), (m, 4), (4,), (), ()], [(m, 4)]
    return kernel(("rotor_thrusts", m), build)


on_warm_up(lambda m: (_flat_kernel(m), _thrusts_kernel(m)))


def rotor_thrusts(params: np.ndarray, thrust_n: np.ndarray, torque_flu_nm: np.ndarray,
                  spin_signs: np.ndarray, thrust_min_n: float, thrust_max_n: float) -> np.ndarray:
    """(M, 4) exact allocation inverse per stage, clipped to the motor limits (a CasADi kernel;
    the reference form is :func:`rotor_thrusts_numpy`)."""
    m = params.shape[0]
    if not 0 < m <= MAX_ROWS or params.shape[1] != layout.N_PARAMS:
        return rotor_thrusts_numpy(params, thrust_n, torque_flu_nm, spin_signs, thrust_min_n, thrust_max_n)
    k = _thrusts_kernel(m)
    wrench = k.inputs[1]
    wrench[:, 0] = thrust_n
    wrench[:, 1:] = torque_flu_nm
    (t,) = k(params, wrench, spin_signs, thrust_min_n, thrust_max_n)
    return t.copy()
