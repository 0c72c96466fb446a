"""Online estimate of an UNKNOWN grasped object's mass and horizontal COG offset (beyond the
paper: its future work 3).

Mass, from the vertical momentum balance (eq. 7 projected on world z, integrated since the
last reset at t₀):

    m (v_z(t) − v_z(t₀) + g (t − t₀)) = ∫ T (z_B · ẑ) dt

T is the collective thrust the rotors deliver: the commanded thrusts through the motors'
first-order lag. Integrating instead of differentiating the velocity keeps the measurement
noise small: a velocity error δv gives a relative mass error of about √2 δv / (g (t − t₀)), i.e.
0.15 % after 0.5 s for 5 mm/s, which matters because the payload is a small part of the total.

Horizontal COG, from the torque about the geometric centre: at equilibrium the thrusts balance
the weight about the true COG, so on average ``τ_gc,x = r_y T`` and ``τ_gc,y = −r_x T``;
r = ∫τ_gc dt / ∫T dt.

Thrust-coefficient and mass errors of the model would bias an absolute estimate, so the estimate
made in hover BEFORE the capture is kept as a baseline (:meth:`mark_baseline`) and the payload is
reported as the change: ``m_p = m_model (m̂ / m̂₀ − 1)``, the COG likewise. Convergence: at least
``min_time_s`` of data, the noise-predicted relative std below ``rel_std_max``, and the estimate
moving less than ``settle_frac`` over the last ``settle_window_s``.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from onboard.model import GRAVITY_M_S2


@dataclass(frozen=True)
class EstimatorConfig:
    motor_time_constant_s: float = 0.030
    vel_noise_m_s: float = 0.005      # velocity measurement noise (1 σ), for the predicted std
    min_time_s: float = 0.5           # of data before convergence can be declared
    rel_std_max: float = 0.003        # predicted relative std of the total-mass estimate
    settle_window_s: float = 0.3
    settle_frac: float = 0.003        # max relative change of m̂ over the settle window


@dataclass(frozen=True)
class PayloadEstimate:
    total_mass_kg: float            # absolute estimate of vehicle + payload
    payload_mass_kg: float          # change since the baseline, scaled to the model's mass
    payload_offset_xy_m: tuple[float, float]  # payload COG in body FLU (from the COG shift)
    rel_std: float
    elapsed_s: float                # since the last reset
    converged: bool


class PayloadEstimator:
    """Feed it every control period with :meth:`update`; read :meth:`estimate`."""

    def __init__(self, model_mass_kg: float, config: EstimatorConfig = EstimatorConfig()):
        self.config = config
        self.model_mass_kg = float(model_mass_kg)
        self._baseline: tuple[float, np.ndarray] | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the data (not the baseline); call at capture."""
        self._t0: float | None = None
        self._t_last = 0.0
        self._v0_z = 0.0
        self._v_z = 0.0
        self._thrust_act: np.ndarray | None = None
        self._impulse_z = 0.0                 # ∫ T z_B·ẑ dt
        self._impulse = 0.0                   # ∫ T dt
        self._torque_impulse = np.zeros(2)    # ∫ τ_gc,xy dt
        self._history: deque[tuple[float, float]] = deque()

    def mark_baseline(self, model_cog_xy_m) -> bool:
        """Remember the current (payload-free) estimate as the reference, with the model's COG at
        the current size; False (and nothing kept) if the estimate has not converged."""
        est = self.estimate()
        if not est.converged:
            return False
        self._baseline = (est.total_mass_kg, self._cog_estimate() - np.asarray(model_cog_xy_m, float))
        return True

    @property
    def has_baseline(self) -> bool:
        return self._baseline is not None

    def update(self, t_s: float, thrust_cmd_n, quat_wxyz, vel_enu_m_s, motor_xy_m) -> None:
        """One sample: commanded rotor thrusts (4), attitude, measured velocity, motor xy (4, 2)."""
        cmd = np.asarray(thrust_cmd_n, dtype=float)
        v_z = float(vel_enu_m_s[2])
        if self._t0 is None:
            self._t0 = self._t_last = t_s
            self._v0_z = self._v_z = v_z
            self._thrust_act = cmd.copy()
            return
        dt = t_s - self._t_last
        if dt <= 1e-6:
            return
        # The command of the previous period acted during this interval, through the motor lag.
        a = 1.0 - math.exp(-dt / self.config.motor_time_constant_s)
        prev = self._thrust_act
        self._thrust_act = prev + a * (cmd - prev)
        t_mid = 0.5 * (prev + self._thrust_act)
        w, x, y, z = quat_wxyz
        zb_z = 1.0 - 2.0 * (x * x + y * y)  # world z component of the body z axis
        total = float(t_mid.sum())
        xy = np.asarray(motor_xy_m, dtype=float).reshape(4, 2)
        self._impulse_z += total * zb_z * dt
        self._impulse += total * dt
        self._torque_impulse += np.array([xy[:, 1] @ t_mid, -(xy[:, 0] @ t_mid)]) * dt
        self._t_last, self._v_z = t_s, v_z
        m = self._mass()
        if math.isfinite(m):
            self._history.append((t_s, m))
            while self._history and self._history[0][0] < t_s - self.config.settle_window_s:
                self._history.popleft()

    def _mass(self) -> float:
        den = self._v_z - self._v0_z + GRAVITY_M_S2 * (self._t_last - (self._t0 or 0.0))
        return self._impulse_z / den if den > 1e-3 else float("nan")

    def _cog_estimate(self) -> np.ndarray:
        if self._impulse <= 1e-6:
            return np.zeros(2)
        tx, ty = self._torque_impulse / self._impulse
        return np.array([-ty, tx])  # r_x = −τ_y / T, r_y = τ_x / T

    def estimate(self, model_cog_xy_m=(0.0, 0.0)) -> PayloadEstimate:
        """The estimate now; ``model_cog_xy_m``: the payload-free model's COG at the current size."""
        c = self.config
        m = self._mass()
        elapsed = (self._t_last - self._t0) if self._t0 is not None else 0.0
        rel_std = (math.sqrt(2) * c.vel_noise_m_s / (GRAVITY_M_S2 * elapsed)) if elapsed > 0 else math.inf
        settled = False
        if len(self._history) >= 2 and math.isfinite(m):
            vals = [v for _, v in self._history]
            settled = (max(vals) - min(vals)) / m < c.settle_frac
        converged = bool(elapsed >= c.min_time_s and rel_std < c.rel_std_max and settled)
        cog = self._cog_estimate()
        if self._baseline is not None and math.isfinite(m):
            m0, cog_bias = self._baseline
            payload = self.model_mass_kg * (m / m0 - 1.0)
            # M1 r1 = M0 r0 + m_p r_p, the measured COG corrected by its payload-free bias.
            r0 = np.asarray(model_cog_xy_m, dtype=float)
            r1 = cog - cog_bias
            off = ((self.model_mass_kg + payload) * r1 - self.model_mass_kg * r0) / payload \
                if payload > 1e-3 else np.zeros(2)
        else:
            payload = m - self.model_mass_kg if math.isfinite(m) else float("nan")
            off = np.zeros(2)
        return PayloadEstimate(float(m), float(payload), (float(off[0]), float(off[1])),
                               float(rel_std), float(elapsed), converged)
