"""Cascade geometric controller of Lee, Leok & McClamroch 2010 with Table II's constant gains.

Attitude law (body FLU, torques in N·m):

    e_R = ½ (R_dᵀ R − Rᵀ R_d)^∨,    Ω_c = Rᵀ R_d Ω_d,    e_Ω = Ω − Ω_c
    M   = −K_R e_R − K_Ω e_Ω + Ω × J Ω − J (Ω̂ Ω_c − Rᵀ R_d Ω̇_d) − τ_ext

How the printed gains are used:
- K_p = 2.0, K_v = 2.2 multiply the position/velocity errors per unit MASS (an acceleration
  command, see common.py). Lee's law multiplies the errors directly (N/m); scaling by m keeps the
  position-loop bandwidth when a payload is grasped (mass is constant otherwise, so this only
  rescales the numbers by 1.665): ω_n = 1.41 rad/s, ζ = 0.78.
- K_R, K_Ω multiply e_R, e_Ω DIRECTLY (torque gains, N·m/rad and N·m·s/rad), are constant and are
  NOT scaled by the inertia. Read literally (0.25, 0.23) they cannot work on this vehicle: the
  attitude loop's slow pole sits near K_R/K_Ω ≈ 1.1 rad/s, below the position loop, and the
  linearised cascade is unstable at L size (poles 0.10 ± 1.57j); no common unit factor on both
  fixes that, since it keeps the ratio. We therefore scale them by the constants 10 and 2
  (K_R = 2.5, K_Ω = 0.46), the smallest round factors with which the linearised cascade is damped
  (ζ >= 0.45) at both sizes, with and without a 30 ms motor lag. At L (J_xx = 0.0386) the roll
  loop has ω_n = 8.0 rad/s, ζ = 0.74; at S (J_xx = 0.0143) ω_n = 13.2 rad/s, ζ = 1.22, and with
  a 30 ms motor lag the cascade's damping at S drops to 0.46 (0.83 at L): the same gains do worse
  once the inertia drops 62 %, which is the paper's point. Only the feed-forward terms (Ω × JΩ,
  J Ω̇_d) use the current inertia.
- Yaw keeps the printed gains unscaled (K_R,z = 0.25, K_Ω,z = 0.23): the ×10/×2 factors are
  needed only by roll/pitch, which carry the position loop; yaw is outside that cascade. Yaw
  authority per newton of rotor-thrust difference is the rotor-drag lever κ = k_c/k_t = 15 mm,
  about 1/10 of the 0.13–0.20 m roll/pitch arms, so K_R = 2.5 on yaw turned the 0.5° mocap noise
  into 0.4 N (1σ) of rotor-thrust jitter in hover (0.09 N now). Yaw loop: ω_n 2.8 (S) – 1.7 (L)
  rad/s, ζ 1.3 – 0.8.
- For the "rates" offboard mode the rate command is Ω_c − (K_R/K_Ω) e_R (per axis): the body rate
  at which the torque feedback −K_R e_R − K_Ω e_Ω vanishes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.control.baselines.common import (
    CascadeController,
    OuterLoopResult,
    PositionGains,
    StageRow,
    cross3,
    hat,
    vee,
)
from onboard.errors import ConfigError
from onboard.model.vehicle import VehicleModel


TABLE_II_K_R = 0.25
TABLE_II_K_OMEGA = 0.23
# Constant unit factors applied to the printed attitude gains (see the module docstring).
K_R_FACTOR = 10.0
K_OMEGA_FACTOR = 2.0


@dataclass(frozen=True)
class LeeAttitudeGains:
    """Attitude gains of Lee's law, SI: K_R (N·m/rad), K_Ω (N·m·s/rad); roll/pitch and yaw apart.

    Default: roll/pitch Table II's K_R = 0.25, K_ω = 0.23 times the constant factors 10 and 2
    (2.5, 0.46); yaw the printed values unscaled (see the module docstring).
    :meth:`table_ii_literal` gives the printed numbers unscaled on every axis (unstable at L size).
    """

    k_r_nm_per_rad: float = TABLE_II_K_R * K_R_FACTOR
    k_omega_nm_s_per_rad: float = TABLE_II_K_OMEGA * K_OMEGA_FACTOR
    k_r_yaw_nm_per_rad: float = TABLE_II_K_R
    k_omega_yaw_nm_s_per_rad: float = TABLE_II_K_OMEGA

    def __post_init__(self):
        for name in ("k_r_nm_per_rad", "k_omega_nm_s_per_rad", "k_r_yaw_nm_per_rad", "k_omega_yaw_nm_s_per_rad"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")

    @classmethod
    def table_ii_literal(cls) -> "LeeAttitudeGains":
        return cls(TABLE_II_K_R, TABLE_II_K_OMEGA)

    @property
    def k_r_diag(self) -> np.ndarray:
        """K_R per body axis (x, y, z)."""
        return np.array([self.k_r_nm_per_rad, self.k_r_nm_per_rad, self.k_r_yaw_nm_per_rad])

    @property
    def k_omega_diag(self) -> np.ndarray:
        """K_Ω per body axis (x, y, z)."""
        return np.array([self.k_omega_nm_s_per_rad, self.k_omega_nm_s_per_rad, self.k_omega_yaw_nm_s_per_rad])


class LeePidController(CascadeController):
    """Implements :class:`onboard.control.base.Controller`."""

    name = "pid"

    def __init__(self, model: VehicleModel, position_gains: PositionGains | None = None,
                 attitude_gains: LeeAttitudeGains | None = None):
        super().__init__(model, position_gains)
        self.attitude_gains = attitude_gains or LeeAttitudeGains()

    def attitude(self, t_s: float, omega: np.ndarray, outer: OuterLoopResult, row: StageRow):
        g = self.attitude_gains
        r, r_d = outer.rot, outer.rot_des
        r_rel = r.T @ r_d
        e_r = 0.5 * vee(r_d.T @ r - r_rel)
        omega_c = r_rel @ outer.rate_ref_flu_rad_s
        e_w = omega - omega_c
        j = row.inertia_kg_m2
        k_r, k_w = g.k_r_diag, g.k_omega_diag
        torque = (-k_r * e_r - k_w * e_w + cross3(omega, j @ omega)
                  - j @ (hat(omega) @ omega_c - r_rel @ outer.ang_acc_ref_flu_rad_s2) - row.tau_ext_flu_nm)
        rate_cmd = omega_c - (k_r / k_w) * e_r
        return torque, rate_cmd, {"e_r": e_r}
