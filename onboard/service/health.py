"""Motor health from the controller's disturbance estimate.

A rotor that delivers less thrust than commanded shows up in the offset-free NMPC's estimate
of the external wrench w = [f_z(body), τ]: a missing thrust Δ_j on rotor j is the wrench
−h_j Δ_j, with h_j the allocation column of rotor j. Single-fault isolation: for each rotor the
least-squares Δ_j that explains w, and the residual; the rotor that explains the estimate best
(most of its weighted energy) is the suspect. A suspect persistently short by more than
``threshold_frac`` of its command is reported, once per flight. The vehicle keeps flying on the
remaining margin: the observer already compensates the loss.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.frames import rotmat_from_quat
from onboard.model import layout
from onboard.model.allocation import allocation_matrix


@dataclass(frozen=True)
class MotorReport:
    motor: int                 # 1..4
    deficit_frac: float        # estimated missing thrust / commanded thrust
    deficit_n: float
    margin_n: float            # remaining headroom of that rotor below its upper limit


class MotorHealthMonitor:
    def __init__(self, spin_ccw, kappa_m: float, thrust_max_n: float, threshold_frac: float = 0.15,
                 confirm_s: float = 1.0, min_thrust_n: float = 1.0):
        self.spin_ccw = tuple(spin_ccw)
        self.kappa_m = kappa_m
        self.thrust_max_n = thrust_max_n
        self.threshold_frac = threshold_frac
        self.confirm_s = confirm_s
        self.min_thrust_n = min_thrust_n
        self.reported: set[int] = set()
        self.max_residual_frac = 0.5     # the suspect must explain most of the estimated wrench
        # weight the torque rows like forces at a typical arm, so no row dominates the fit
        self._weights = np.array([1.0, 1 / 0.2, 1 / 0.2, 1 / 0.2])
        self._since: dict[int, float] = {}
        self.last_deficit_n = np.zeros(4)

    def update(self, t_s: float, controller, params_row: np.ndarray, thrusts_n: np.ndarray,
               quat_wxyz: np.ndarray) -> MotorReport | None:
        obs = getattr(controller, "observer", None)
        if obs is None:
            return None
        motor_xy = params_row[layout.SL_MOTOR_XY].reshape(4, 2)
        h = allocation_matrix(motor_xy, params_row[layout.SL_COG], self.kappa_m, self.spin_ccw)
        f_body_z = float((rotmat_from_quat(quat_wxyz).T @ obs.force_enu_n)[2])
        wrench = np.concatenate([[f_body_z], obs.torque_flu_nm]) * self._weights
        cols = h * self._weights[:, None]
        deficit = -(cols.T @ wrench) / np.sum(cols * cols, axis=0)          # per single-rotor hypothesis
        residual = np.linalg.norm(wrench[:, None] + cols * deficit[None, :], axis=0)
        self.last_deficit_n = deficit
        energy = float(np.linalg.norm(wrench))
        j = int(np.argmin(residual))
        cmd = max(float(thrusts_n[j]), self.min_thrust_n)
        explained = energy > 0 and residual[j] < self.max_residual_frac * energy
        if not (explained and deficit[j] / cmd > self.threshold_frac):
            self._since.clear()
            return None
        for other in list(self._since):
            if other != j:
                del self._since[other]
        start = self._since.setdefault(j, t_s)
        if t_s - start < self.confirm_s or self.reported:
            return None
        self.reported.add(j)
        return MotorReport(j + 1, float(deficit[j] / cmd), float(deficit[j]), float(self.thrust_max_n - thrusts_n[j]))
