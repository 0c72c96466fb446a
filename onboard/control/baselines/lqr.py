"""Body-rate LQR after Faessler, Falanga & Scaramuzza 2017, under the shared position loop and the
tilt-prioritised attitude controller (Brescianini & D'Andrea, as used by Faessler's group).

Rate loop (the LQR), designed on the CURRENT inertia J (stage_params row 0) and the rotors'
first-order lag τ_m (30 ms, the model's rotor time constant), discretised at the control period
dt (zero-order hold, exact):
- state x = [e, d]: e = Ω − Ω_cmd (3), d = τ_act − τ_ff (3) the delivered torque's deviation
  from the feed-forward τ_ff = Ω × JΩ + J Ω̇_ff − τ_ext; input u = τ_cmd − τ_ff (3);
  ė = J⁻¹ d, ḋ = (u − d)/τ_m.  Q = blkdiag(10 I, 0) (Table II's Q = 10 I on the rate error),
  R = diag(1, 1, 100) on the body torque: Table II's R = I on roll/pitch, and a yaw weight of
  10²: yaw authority per newton of rotor-thrust difference is κ = k_c/k_t = 15 mm, ~1/10 of the
  0.13–0.20 m roll/pitch arms, and with R = I the rate noise alone clipped a rotor on ~20 % of the
  steps.  u = −K_e e − K_d d.
- d is not measured: a first-order model of the motors, driven by the torque the allocated
  (possibly saturated) thrusts give, predicts τ_act; it starts at τ_ff after :meth:`reset`.
- ``motor_lag_s=0`` gives the lag-free design e⁺ = e + dt J⁻¹ u (K_d = 0). On the truth plant
  it rings: with the 30 ms lag its roll rate loop has ζ = 0.18 at S and the attitude loop
  ζ = 0.06. The lag-aware design: rate loop ζ 0.72–0.79 (roll/pitch), 1.0 (yaw); attitude loop
  ζ >= 0.52 with the filter below, at both sizes.
- Closed form: ũ = R^½ u, d̃ = R^½ d make R = I; the SVD J⁻¹R^-½ = U Σ Vᵀ then splits the DARE
  into three 2-state, 1-input DAREs (ė' = σ d̃'; Q = qI and αI are invariant under U, V). Per
  axis (Chang–Letov) the closed-loop poles are the stable roots of a(z)a(1/z) + q b(z)b(1/z),
  with b/a the transfer u → e; that palindromic quartic is a quadratic in w = z + 1/z.
  Ackermann's formula then gives K from the poles. ~55 µs for the three axes; ``method="scipy"``
  solves the 6-state DARE with scipy.linalg.solve_discrete_are (~1 ms). Gains are cached by
  inertia (rounded to 1e-7 kg·m²).

Attitude → rate command: q_e = q⁻¹ ⊗ q_d split into tilt and yaw,
    Ω_cmd = LP_τ[2 k_rp (q_xy,x, q_xy,y, 0) + 2 k_yaw sgn(q_e,w) (0, 0, q_z,z)] + Rᵀ R_d Ω_d,
with k_rp = 12 /s (rpg_quadrotor_control's default; the paper lists neither gain), k_yaw = 2 /s
(below rpg's 5 /s, for the 15 mm yaw lever) and LP_τ a first-order low-pass, τ = 20 ms: the tilt
loop's k_rp K_e ≈ 24–30 N·m/rad turned the 0.5° mocap noise into ~0.3 N·m of torque noise
(rotors clipped on 2–3 % of the steps even with the yaw weight). Its pole, 50 rad/s, is ~4× the
tilt loop's 12 rad/s.
"""
from __future__ import annotations

import math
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
_MAX_ESTIMATOR_GAP_S = 0.5     # a longer gap between steps restarts the torque estimate and the filter
# Yaw authority per newton of rotor-thrust difference is ~1/10 of roll/pitch's (κ = 15 mm against
# 0.13–0.20 m arms): weighting yaw torque by 10² prices every axis in rotor thrust.
YAW_TORQUE_WEIGHT = 100.0
# First-order low-pass on the attitude-error feedback (pole 50 rad/s, ~4x the 12 rad/s tilt loop).
ATTITUDE_FILTER_S = 0.02


@dataclass(frozen=True)
class RateLqrGain:
    """u = −rate e − torque d (3x3 each; torque is zero for the lag-free design)."""

    rate: np.ndarray      # N·m per rad/s
    torque: np.ndarray    # N·m per N·m


def _zoh(lam: np.ndarray, dt_s: float, lag_s: float):
    """Per-axis ZOH model of ė = d/λ, ḋ = (u − d)/τ: A = [[1, a12], [0, α]], B = [b1, b2]."""
    alpha = math.exp(-dt_s / lag_s)
    return alpha, lag_s * (1.0 - alpha) / lam, (dt_s - lag_s * (1.0 - alpha)) / lam, 1.0 - alpha


def _augmented_closed_form(lam: np.ndarray, dt_s: float, lag_s: float, q: float, r: float):
    alpha, a12, b1, b2 = _zoh(lam, dt_s, lag_s)
    n1, n0 = b1, a12 * b2 - alpha * b1                     # b(z) = n1 z + n0, a(z) = (z − 1)(z − α)
    c2, c1 = r * alpha, q * n0 * n1 - r * (1.0 + alpha) ** 2
    c0 = 2.0 * r * (1.0 + alpha * alpha) + q * (n0 * n0 + n1 * n1)
    disc = np.sqrt((c1 * c1 - 4.0 * c2 * c0).astype(complex))
    poles = []
    for w in ((-c1 + disc) / (2.0 * c2), (-c1 - disc) / (2.0 * c2)):
        s = np.sqrt(w * w - 4.0)
        z = 0.5 * (w - s)
        poles.append(np.where(np.abs(z) > 1.0, 0.5 * (w + s), z))
    p1, p0 = -(poles[0] + poles[1]).real, (poles[0] * poles[1]).real   # z² + p1 z + p0
    phi_11, phi_12, phi_22 = 1.0 + p1 + p0, a12 * (1.0 + alpha + p1), alpha * alpha + p1 * alpha + p0
    det = b2 * (alpha * b1 - b1 - a12 * b2)                 # det [B, AB]
    return -b2 * phi_11 / det, (b1 * phi_22 - b2 * phi_12) / det


def _augmented_scipy(inertia: np.ndarray, dt_s: float, lag_s: float, q: float, r_mat: np.ndarray):
    alpha = math.exp(-dt_s / lag_s)
    j_inv, eye, zero = np.linalg.inv(inertia), np.eye(3), np.zeros((3, 3))
    a = np.block([[eye, lag_s * (1 - alpha) * j_inv], [zero, alpha * eye]])
    b = np.vstack([(dt_s - lag_s * (1 - alpha)) * j_inv, (1 - alpha) * eye])
    p = scipy.linalg.solve_discrete_are(a, b, np.block([[q * eye, zero], [zero, zero]]), r_mat)
    k = np.linalg.solve(r_mat + b.T @ p @ b, b.T @ p @ a)
    return k[:, :3], k[:, 3:]


def body_rate_lqr_gain(inertia_kg_m2: np.ndarray, dt_s: float, q: float = 10.0, r: float = 1.0,
                       method: str = "closed_form", motor_lag_s: float = 0.0,
                       r_yaw: float | None = None) -> RateLqrGain:
    """Gain of the discrete body-rate LQR (see the module docstring); ``motor_lag_s`` = 0: lag-free.

    Q = q I on the rate error, R = diag(r, r, r_yaw) on the body torque (``r_yaw`` None: R = r I).
    """
    inertia = np.asarray(inertia_kg_m2, dtype=float)
    if method not in ("closed_form", "scipy"):
        raise ConfigError(f"LQR method must be 'closed_form' or 'scipy', got {method!r}")
    if not (math.isfinite(motor_lag_s) and motor_lag_s >= 0):
        raise ConfigError(f"motor_lag_s must be >= 0, got {motor_lag_s!r}")
    r_body = np.array([r, r, r if r_yaw is None else r_yaw], dtype=float)
    if method == "scipy":
        r_mat = np.diag(r_body)
        if motor_lag_s > 0:
            return RateLqrGain(*_augmented_scipy(inertia, dt_s, motor_lag_s, q, r_mat))
        b = dt_s * np.linalg.inv(inertia)
        p = scipy.linalg.solve_discrete_are(np.eye(3), b, q * np.eye(3), r_mat)
        return RateLqrGain(np.linalg.solve(r_mat + b.T @ p @ b, b.T @ p), np.zeros((3, 3)))
    # ũ = R^½ u and d̃ = R^½ d make R = I; with J⁻¹R^-½ = U Σ Vᵀ, e' = Uᵀe and d̃' = Vᵀd̃ give three
    # decoupled axes ė' = σ d̃' (σ plays 1/λ). Back: K_e = R^-½ V k_e Uᵀ, K_d = R^-½ V k_d Vᵀ R^½.
    s = 1.0 / np.sqrt(r_body)
    u, sigma, vt = np.linalg.svd(np.linalg.inv(inertia) * s)
    lam, left = 1.0 / sigma, s[:, None] * vt.T
    if motor_lag_s > 0:
        k_e, k_d = _augmented_closed_form(lam, dt_s, motor_lag_s, q, 1.0)
        return RateLqrGain((left * k_e) @ u.T, (left * k_d) @ (vt / s))
    gam = dt_s / lam
    p = 0.5 * (q + np.sqrt(q * q + 4.0 * q / gam ** 2))
    return RateLqrGain((left * (gam * p / (1.0 + gam ** 2 * p))) @ u.T, np.zeros((3, 3)))


@dataclass(frozen=True)
class LqrGains:
    q_rate: float = 10.0             # Table II, Q = 10 I (on the rate error)
    r_torque: float = 1.0            # Table II, R = I (body roll/pitch torque)
    r_yaw_torque: float = YAW_TORQUE_WEIGHT   # body yaw torque (see the module docstring)
    k_rp_1_s: float = 12.0           # tilt error → roll/pitch rate
    k_yaw_1_s: float = 2.0           # yaw error → yaw rate (rpg: 5; see the module docstring)
    attitude_filter_s: float = ATTITUDE_FILTER_S   # low-pass on the attitude feedback; 0: off

    def __post_init__(self):
        for name in ("q_rate", "r_torque", "r_yaw_torque", "k_rp_1_s", "k_yaw_1_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")
        if not (np.isfinite(self.attitude_filter_s) and self.attitude_filter_s >= 0):
            raise ConfigError(f"attitude_filter_s must be >= 0, got {self.attitude_filter_s!r}")


def tilt_prioritized_rates(rot: np.ndarray, rot_des: np.ndarray, k_rp: float, k_yaw: float) -> np.ndarray:
    """Body-rate command from the attitude error, tilt first, yaw second."""
    qw, qx, qy, qz = rot_to_quat((rot.T @ rot_des)[None])[0]      # q_e = q⁻¹ ⊗ q_d, w >= 0
    n = np.sqrt(qw * qw + qz * qz)
    if n < 1e-6:                                                 # 180° tilt error: no yaw part
        return 2.0 * k_rp * np.array([qx, qy, 0.0])
    return np.array([2.0 * k_rp * (qw * qx - qy * qz) / n, 2.0 * k_rp * (qw * qy + qx * qz) / n,
                     2.0 * k_yaw * qz / n])


class BodyRateLqrController(CascadeController):
    """Implements :class:`onboard.control.base.Controller`.

    ``motor_lag_s``: None = the model's rotor time constant (lag-aware design, default);
    0 = the lag-free design (rings on the truth plant, kept for comparison).
    """

    name = "lqr"

    def __init__(self, model: VehicleModel, position_gains: PositionGains | None = None,
                 gains: LqrGains | None = None, control_period_s: float = 0.01, method: str = "closed_form",
                 motor_lag_s: float | None = None):
        super().__init__(model, position_gains)
        self.gains = gains or LqrGains()
        if not (np.isfinite(control_period_s) and control_period_s > 0):
            raise ConfigError(f"control_period_s must be > 0, got {control_period_s!r}")
        self.control_period_s = float(control_period_s)
        self.motor_lag_s = float(model.config.rotor.time_constant_s if motor_lag_s is None else motor_lag_s)
        self.method = method
        self._cache: OrderedDict[bytes, RateLqrGain] = OrderedDict()
        self.gain(np.eye(3) * 0.01)                  # validates method and lag
        self._cache.clear()

    def reset(self) -> None:
        super().reset()
        self._torque_est_flu_nm: np.ndarray | None = None    # τ_act predicted at _t_est_s
        self._torque_applied_flu_nm = np.zeros(3)
        self._t_est_s = 0.0
        self._att_feedback_rad_s: np.ndarray | None = None    # filtered attitude feedback at _t_att_s
        self._t_att_s = 0.0

    def gain(self, inertia_kg_m2: np.ndarray) -> RateLqrGain:
        """LQR gain for this inertia, from the cache when the inertia has not changed."""
        key = np.round(inertia_kg_m2 / _CACHE_QUANTUM_KG_M2).astype(np.int64).tobytes()
        k = self._cache.get(key)
        if k is None:
            g = self.gains
            k = body_rate_lqr_gain(inertia_kg_m2, self.control_period_s, g.q_rate, g.r_torque, self.method,
                                   self.motor_lag_s, g.r_yaw_torque)
            self._cache[key] = k
            if len(self._cache) > _CACHE_SIZE:
                self._cache.popitem(last=False)
        return k

    def _delivered_torque(self, t_s: float, torque_ff: np.ndarray) -> np.ndarray:
        """First-order motor model: the torque the rotors deliver now."""
        est = self._torque_est_flu_nm
        gap = t_s - self._t_est_s
        if est is None or not (0.0 <= gap <= _MAX_ESTIMATOR_GAP_S):
            return torque_ff.copy()
        decay = math.exp(-gap / self.motor_lag_s)
        return self._torque_applied_flu_nm + decay * (est - self._torque_applied_flu_nm)

    def _attitude_feedback(self, t_s: float, raw_rad_s: np.ndarray) -> np.ndarray:
        """The tilt-prioritised rate feedback through the first-order low-pass (restarts after a gap)."""
        tau, prev, gap = self.gains.attitude_filter_s, self._att_feedback_rad_s, t_s - self._t_att_s
        if tau > 0 and prev is not None and 0.0 <= gap <= _MAX_ESTIMATOR_GAP_S:
            raw_rad_s = prev + (1.0 - math.exp(-gap / tau)) * (raw_rad_s - prev)
        self._att_feedback_rad_s, self._t_att_s = raw_rad_s, float(t_s)
        return raw_rad_s

    def applied(self, t_s: float, torque_flu_nm: np.ndarray) -> None:
        self._torque_applied_flu_nm = torque_flu_nm
        self._t_est_s = float(t_s)

    def attitude(self, t_s: float, omega: np.ndarray, outer: OuterLoopResult, row: StageRow):
        g = self.gains
        r_rel = outer.rot.T @ outer.rot_des
        feedback = self._attitude_feedback(t_s, tilt_prioritized_rates(outer.rot, outer.rot_des, g.k_rp_1_s,
                                                                        g.k_yaw_1_s))
        rate_cmd = feedback + r_rel @ outer.rate_ref_flu_rad_s
        j = row.inertia_kg_m2
        k = self.gain(j)
        torque_ff = cross3(omega, j @ omega) + j @ (r_rel @ outer.ang_acc_ref_flu_rad_s2) - row.tau_ext_flu_nm
        torque = torque_ff - k.rate @ (omega - rate_cmd)
        info = {"lqr_gain": k.rate, "lqr_torque_gain": k.torque}
        if self.motor_lag_s > 0:
            delivered = self._delivered_torque(t_s, torque_ff)
            self._torque_est_flu_nm = info["torque_delivered_flu_nm"] = delivered
            torque = torque - k.torque @ (delivered - torque_ff)
        return torque, rate_cmd, info
