"""The NMPC optimal-control problem, symbolically (no solver, no compilation here).

Multiple shooting over N stages with the model's RK4 step (onboard.model.dynamics.rk4_expr):

    min  Σ_k ½‖r_k(x_k, u_k)‖²_W + ½‖r_N(x_N)‖²_{W_N}
    s.t. x_{k+1} = F(x_k, u_k, p_k),  x_0 = x̂_0,  u_min <= u_k <= u_max

with r_k = [p − p_ref, v − v_ref, vec(conj(q_ref) ⊗ q), ω − ω_ref, u − u_ref]. The attitude
residual is the vector part of the error quaternion: its squared norm is sin²(θ/2), the same for
q and −q, so the cost is sign-invariant (eq. 12) and the residual is linear in q for a fixed q_ref.

Decision vector w = [x_0 u_0 x_1 u_1 … x_{N−1} u_{N−1} x_N] (hpipm's stage order). One flat
parameter vector P = [x̂_0 | stage params (N+1)×N_PARAMS | x_ref (N+1)×13 | u_ref N×4 | shift]
carries everything that changes from step to step; ``shift`` is the measured time since the
previous step over dt_s (the warm start moves by what really elapsed, not a nominal period).

:meth:`NmpcProblem.rti_function` builds the Gauss-Newton linearisation of one real-time
iteration: from the previous solution (shifted by the measured step interval) and P it returns the QP
in the step Δw: H, g, A, b (A Δw = b), lbx, ubx.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import casadi as ca
import numpy as np

from onboard.control.nmpc.config import NmpcConfig
from onboard.model import dynamics, layout
from onboard.model.dynamics import DEFAULT_SPIN_CCW, quat_mul, rk4_expr

NX = layout.N_STATES
NU = layout.N_INPUTS
NPAR = layout.N_PARAMS
# Sources whose text defines the problem: editing any of them changes the cache key.
_SOURCES = (Path(__file__), Path(dynamics.__file__), Path(layout.__file__),
            Path(dynamics.__file__).with_name("allocation.py"))


def quat_error_vec(q, q_ref):
    """vec(conj(q_ref) ⊗ q): zero at q = ±q_ref, squared norm sin²(θ/2)."""
    q_ref_conj = ca.vertcat(q_ref[0], -q_ref[1], -q_ref[2], -q_ref[3])
    return quat_mul(q_ref_conj, q)[1:4]


class NmpcProblem:
    """Dimensions, index maps and the symbolic RTI linearisation of the NMPC."""

    def __init__(self, config: NmpcConfig, spin_ccw=DEFAULT_SPIN_CCW):
        self.config = config
        self.spin_ccw = tuple(bool(s) for s in spin_ccw)
        self.N = config.horizon_steps
        self.nw = (self.N + 1) * NX + self.N * NU
        self.off_params = NX
        self.off_xref = self.off_params + (self.N + 1) * NPAR
        self.off_uref = self.off_xref + (self.N + 1) * NX
        self.off_shift = self.off_uref + self.N * NU
        self.n_p = self.off_shift + 1

    # ------------------------------------------------------------- index maps
    def x_slice(self, k: int) -> slice:
        return slice(k * (NX + NU), k * (NX + NU) + NX)

    def u_slice(self, k: int) -> slice:
        start = k * (NX + NU) + NX
        return slice(start, start + NU)

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N+1, 13) states and (N, 4) inputs of a decision vector."""
        w = np.asarray(w).ravel()
        xs = np.stack([w[self.x_slice(k)] for k in range(self.N + 1)])
        us = np.stack([w[self.u_slice(k)] for k in range(self.N)])
        return xs, us

    def join(self, xs: np.ndarray, us: np.ndarray) -> np.ndarray:
        w = np.empty(self.nw)
        for k in range(self.N + 1):
            w[self.x_slice(k)] = xs[k]
        for k in range(self.N):
            w[self.u_slice(k)] = us[k]
        return w

    def pack_params(self, out: np.ndarray, x0: np.ndarray, stage_params: np.ndarray,
                    x_ref: np.ndarray, u_ref: np.ndarray, shift_s: float | None = None) -> np.ndarray:
        """Write P into ``out`` (preallocated, length n_p) without allocating. ``shift_s``: how
        far to move the previous solution (the measured time since the last step; default the
        control period), at most one shooting interval."""
        out[:NX] = x0
        out[self.off_params:self.off_xref] = stage_params.reshape(-1)
        out[self.off_xref:self.off_uref] = x_ref.reshape(-1)
        out[self.off_uref:self.off_shift] = u_ref.reshape(-1)
        shift = self.config.control_period_s if shift_s is None else shift_s
        out[self.off_shift] = min(max(shift / self.config.dt_s, 0.0), 1.0)
        return out

    @property
    def hpipm_structure(self) -> dict:
        """Explicit OCP structure for casadi's hpipm conic (skips its detection heuristics)."""
        n = self.N
        return {"N": n, "nx": [NX] * (n + 1), "nu": [NU] * n + [0], "ng": [0] * (n + 1)}

    # --------------------------------------------------------------- symbolic
    def _shifted(self, w_prev, a=None):
        """The previous solution moved forward by the fraction ``a`` of a shooting interval (the
        time since the previous step / dt_s, a parameter of the compiled function; default: one
        control period); linear interpolation."""
        if a is None:
            a = self.config.control_period_s / self.config.dt_s
        xs = [w_prev[self.x_slice(k)] for k in range(self.N + 1)]
        us = [w_prev[self.u_slice(k)] for k in range(self.N)]
        xs = [(1 - a) * xs[k] + a * xs[k + 1] for k in range(self.N)] + [xs[self.N]]
        us = [(1 - a) * us[k] + a * us[k + 1] for k in range(self.N - 1)] + [us[self.N - 1]]
        parts = []
        for k in range(self.N):
            parts += [xs[k], us[k]]
        return ca.vertcat(*parts, xs[self.N])

    def stage_function(self) -> ca.Function:
        """F(x, u, p) and its Jacobian [∂F/∂x ∂F/∂u]: the model's RK4 step, one stage.

        Marked never_inline, so the generated code holds it once and calls it N times
        (small code, fast compile) instead of N inlined copies.
        """
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        p = ca.SX.sym("p", NPAR)
        f = ca.cse(rk4_expr(x, u, p, self.config.dt_s, 1, True, self.spin_ccw))
        jac = ca.cse(ca.jacobian(f, ca.vertcat(x, u)))
        return ca.Function("rti_stage", [x, u, p], [f, jac], ["x", "u", "p"], ["f", "jac"],
                           {"never_inline": True})

    def rti_function(self) -> ca.Function:
        """rti_prep(w_prev, P) -> (w_lin, H, g, A, b, lbx, ubx) for the QP in Δw."""
        c = self.config
        n = self.N
        stage = self.stage_function()
        w_prev = ca.SX.sym("w_prev", self.nw)
        p_all = ca.SX.sym("P", self.n_p)
        w = self._shifted(w_prev, p_all[self.off_shift])   # the linearisation point
        x0_hat = p_all[:NX]
        stage_p = [p_all[self.off_params + k * NPAR:self.off_params + (k + 1) * NPAR] for k in range(n + 1)]
        x_ref = [p_all[self.off_xref + k * NX:self.off_xref + (k + 1) * NX] for k in range(n + 1)]
        u_ref = [p_all[self.off_uref + k * NU:self.off_uref + (k + 1) * NU] for k in range(n)]
        xs = [w[self.x_slice(k)] for k in range(n + 1)]
        us = [w[self.u_slice(k)] for k in range(n)]

        # Cost: ½‖√W r‖², r affine in w except the quaternion part (linear in q): exact GN on w.
        w_x = np.concatenate([c.weight_pos, c.weight_vel, c.weight_att, c.weight_rate])
        w_stage = np.concatenate([w_x, c.weight_thrust])
        w_term = c.terminal_weight_scale * w_x
        w_sym = ca.SX.sym("w", self.nw)
        xs_s = [w_sym[self.x_slice(k)] for k in range(n + 1)]
        us_s = [w_sym[self.u_slice(k)] for k in range(n)]

        def state_residual(x, xr):
            return ca.vertcat(x[0:6] - xr[0:6], quat_error_vec(x[6:10], xr[6:10]), x[10:13] - xr[10:13])

        residuals = []
        for k in range(n):
            residuals += [state_residual(xs_s[k], x_ref[k]), us_s[k] - u_ref[k]]
        residuals.append(state_residual(xs_s[n], x_ref[n]))
        sqrt_w = ca.DM(np.sqrt(np.concatenate([w_stage] * n + [w_term])))
        rw = sqrt_w * ca.vertcat(*residuals)
        j_rw = ca.jacobian(rw, w_sym)
        hess = ca.mtimes(j_rw.T, j_rw) + c.hessian_reg * ca.SX.eye(self.nw)
        grad = ca.mtimes(j_rw.T, rw)
        hess, grad = ca.substitute([hess, grad], [w_sym], [w])

        # Dynamics: rows k of A are [.. ∂F/∂x_k ∂F/∂u_k −I ..], A Δw = x_{k+1} − F(x_k, u_k).
        rows, rhs = [], []
        for k in range(n):
            f_k, jac_k = stage(xs[k], us[k], stage_p[k])
            left = k * (NX + NU)
            right = self.nw - left - (NX + NU) - NX
            rows.append(ca.horzcat(ca.SX(NX, left), jac_k, -ca.SX.eye(NX), ca.SX(NX, right)))
            rhs.append(xs[k + 1] - f_k)
        a_mat = ca.vertcat(*rows)
        b = ca.vertcat(*rhs)

        lbx, ubx = [], []
        for k in range(n + 1):
            free = ca.inf * ca.DM.ones(NX)
            lbx.append(x0_hat - xs[0] if k == 0 else -free)
            ubx.append(x0_hat - xs[0] if k == 0 else free)
            if k < n:
                lbx.append(c.thrust_min_n - us[k])
                ubx.append(c.thrust_max_n - us[k])
        return ca.Function("rti_prep", [w_prev, p_all],
                           [w, hess, grad, a_mat, b, ca.vertcat(*lbx), ca.vertcat(*ubx)],
                           ["w_prev", "P"], ["w_lin", "H", "g", "A", "b", "lbx", "ubx"])

    # ------------------------------------------------------------------ hashing
    def key_material(self) -> dict:
        """Everything that defines the generated code (for the cache key)."""
        src = hashlib.sha256()
        for path in _SOURCES:
            src.update(path.read_bytes())
        return {"config": {k: getattr(self.config, k) for k in _PROBLEM_FIELDS},
                "spin_ccw": self.spin_ccw, "sources_sha256": src.hexdigest(), "casadi": ca.__version__}


# NmpcConfig fields that change the generated code (solver options and cache location do not).
_PROBLEM_FIELDS = ("horizon_steps", "dt_s", "control_period_s", "weight_pos", "weight_vel", "weight_att",
                   "weight_rate", "weight_thrust", "terminal_weight_scale", "thrust_min_n", "thrust_max_n",
                   "hessian_reg")
