"""Body-rate LQR after Faessler, Falanga & Scaramuzza 2017, under the shared position loop and the
tilt-prioritised attitude controller (Brescianini & D'Andrea, as used by Faessler's group).

Rate loop (the LQR), designed on the CURRENT inertia J (stage_params row 0):
- state e = Ω − Ω_cmd (3), input u = τ − Ω × JΩ + τ_ext − J Ω̇_ff (3), model ė = J⁻¹ u, i.e. A = 0,
  B = J⁻¹; Q = 10 I, R = I (Table II).
- Discretised at the control period (100 Hz, zero-order hold): e⁺ = e + Γ u, Γ = dt J⁻¹, and the
  gain K of the discrete Riccati equation (DARE). The continuous CARE would give K = √(q/r) I
  whatever J is, with a closed-loop pole at −K/J ≈ −220 rad/s at S size: beyond what a 10 ms
  loop can realise (it diverges when sampled). The discrete design keeps the inertia dependence
  the paper credits LQR with.
- For Q = q I, R = r I the DARE decouples along the principal axes of J (eigenvalues λ):
  γ = dt/λ, p = (q + √(q² + 4 q r / γ²)) / 2, k = γ p / (r + γ² p), K = U diag(k) Uᵀ. That
  closed form costs ~15 µs; ``method="scipy"`` uses scipy.linalg.solve_discrete_are instead
  (~0.7 ms). Either is cached by inertia (rounded to 1e-7 kg·m²).

Attitude → rate command: q_e = q⁻¹ ⊗ q_d split into tilt and yaw,
    Ω_cmd = 2 k_rp (q_xy,x, q_xy,y, 0) + 2 k_yaw sgn(q_e,w) (0, 0, q_z,z) + Rᵀ R_d Ω_d,
with k_rp = 12 /s, k_yaw = 5 /s (rpg_quadrotor_control's defaults; the paper does not list them).
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from onboard.control.baselines.common import CascadeController, OuterLoopResult, PositionGains, StageRow, cross3
from onboard.control.trajectories.flatness import rot_to_quat
from onboard.errors import ConfigError
from onboard.model.vehicle import VehicleModel

_CACHE_SIZE = 256
_CACHE_QUANTUM_KG_M2 = 1e-7


def body_rate_lqr_gain(inertia_kg_m2: np.ndarray, dt_s: float, q: float = 10.0, r: float = 1.0,
                       method: str = "closed_form") -> np.ndarray:
    """3x3 gain K (N·m per rad/s) of the discrete body-rate LQR, u = −K e."""
    inertia = np.asarray(inertia_kg_m2, dtype=float)
    if method == "scipy":
        b = dt_s * np.linalg.inv(inertia)
        p = scipy.linalg.solve_discrete_are(np.eye(3), b, q * np.eye(3), r * np.eye(3))
        return np.linalg.solve(r * np.eye(3) + b.T @ p @ b, b.T @ p)
    if method != "closed_form":
        raise ConfigError(f"LQR method must be 'closed_form' or 'scipy', got {method!r}")
    lam, u = np.linalg.eigh(inertia)
    gam = dt_s / lam
    p = 0.5 * (q + np.sqrt(q * q + 4.0 * q * r / gam ** 2))
    k = gam * p / (r + gam ** 2 * p)
    return (u * k) @ u.T


@dataclass(frozen=True)
class LqrGains:
    q_rate: float = 10.0             # Table II, Q = 10 I
    r_torque: float = 1.0            # Table II, R = I
    k_rp_1_s: float = 12.0           # tilt error → roll/pitch rate
    k_yaw_1_s: float = 5.0           # yaw error → yaw rate

    def __post_init__(self):
        for name in ("q_rate", "r_torque", "k_rp_1_s", "k_yaw_1_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")


def tilt_prioritized_rates(rot: np.ndarray, rot_des: np.ndarray, k_rp: float, k_yaw: float) -> np.ndarray:
    """Body-rate command from the attitude error, tilt first, yaw second."""
    qw, qx, qy, qz = rot_to_quat((rot.T @ rot_des)[None])[0]      # q_e = q⁻¹ ⊗ q_d, w >= 0
    n = np.sqrt(qw * qw + qz * qz)
    if n < 1e-6:                                                 # 180° tilt error: no yaw part
        return 2.0 * k_rp * np.array([qx, qy, 0.0])
    return np.array([2.0 * k_rp * (qw * qx - qy * qz) / n, 2.0 * k_rp * (qw * qy + qx * qz) / n,
                     2.0 * k_yaw * qz / n])


class BodyRateLqrController(CascadeController):
    """Implements :class:`onboard.control.base.Controller`."""

    name = "lqr"

    def __init__(self, model: VehicleModel, position_gains: PositionGains | None = None,
                 gains: LqrGains | None = None, control_period_s: float = 0.01, method: str = "closed_form"):
        super().__init__(model, position_gains)
        self.gains = gains or LqrGains()
        if not (np.isfinite(control_period_s) and control_period_s > 0):
            raise ConfigError(f"control_period_s must be > 0, got {control_period_s!r}")
        self.control_period_s = float(control_period_s)
        self.method = method
        body_rate_lqr_gain(np.eye(3) * 0.01, control_period_s, method=method)   # validates method
        self._cache: OrderedDict[bytes, np.ndarray] = OrderedDict()

    def gain(self, inertia_kg_m2: np.ndarray) -> np.ndarray:
        """LQR gain for this inertia, from the cache when the inertia has not changed."""
        key = np.round(inertia_kg_m2 / _CACHE_QUANTUM_KG_M2).astype(np.int64).tobytes()
        k = self._cache.get(key)
        if k is None:
            k = body_rate_lqr_gain(inertia_kg_m2, self.control_period_s, self.gains.q_rate,
                                   self.gains.r_torque, self.method)
            self._cache[key] = k
            if len(self._cache) > _CACHE_SIZE:
                self._cache.popitem(last=False)
        return k

    def attitude(self, omega: np.ndarray, outer: OuterLoopResult, row: StageRow):
        g = self.gains
        r_rel = outer.rot.T @ outer.rot_des
        rate_cmd = (tilt_prioritized_rates(outer.rot, outer.rot_des, g.k_rp_1_s, g.k_yaw_1_s)
                    + r_rel @ outer.rate_ref_flu_rad_s)
        j = row.inertia_kg_m2
        k = self.gain(j)
        torque = (-k @ (omega - rate_cmd) + cross3(omega, j @ omega)
                  + j @ (r_rel @ outer.ang_acc_ref_flu_rad_s2) - row.tau_ext_flu_nm)
        return torque, rate_cmd, {"lqr_gain": k}
