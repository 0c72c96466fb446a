"""The contract every controller implements, and the reference it consumes.

A controller is called once per control period (10 ms) with the newest state estimate, a
reference window and the stage parameters, and returns rotor thrusts. It never sends anything
itself: the caller (closed-loop simulator or the onboard service's loop) streams the output.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


class ControllerStatus(enum.Enum):
    OK = "ok"
    DEGRADED = "degraded"   # e.g. NMPC returned a shifted previous solution
    FAILED = "failed"       # output unusable: the caller must switch to its fallback


@dataclass
class ReferenceWindow:
    """Reference over the NMPC horizon, sampled every ``dt_s`` from the current time.

    Row 0 is the reference now; rows k = 1..N are k * dt_s ahead. Baselines use row 0 (plus
    acc/jerk feed-forward); the NMPC uses all rows.
    """

    dt_s: float
    pos_enu_m: np.ndarray        # (N+1, 3)
    vel_enu_m_s: np.ndarray      # (N+1, 3)
    acc_enu_m_s2: np.ndarray     # (N+1, 3)
    jerk_enu_m_s3: np.ndarray    # (N+1, 3)
    yaw_rad: np.ndarray          # (N+1,)  ENU yaw
    quat_wxyz: np.ndarray        # (N+1, 4) body FLU -> world ENU, from differential flatness
    rate_flu_rad_s: np.ndarray   # (N+1, 3)
    thrusts_n: np.ndarray        # (N+1, 4) reference rotor thrusts (flatness + allocation)
    size_m: np.ndarray           # (N+1,) planned size profile L_ref(t)

    @property
    def horizon(self) -> int:
        return self.pos_enu_m.shape[0] - 1

    def state_ref(self) -> np.ndarray:
        """(N+1, 13) x_ref = [p v q ω]."""
        return np.hstack([self.pos_enu_m, self.vel_enu_m_s, self.quat_wxyz, self.rate_flu_rad_s])


@dataclass
class ControlOutput:
    thrusts_n: np.ndarray                        # (4,) within [t_min, t_max]
    status: ControllerStatus = ControllerStatus.OK
    solve_ms: float = 0.0                        # solver-only time (0 for baselines)
    rate_cmd_flu_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))  # for "rates" mode
    collective_thrust_n: float = 0.0
    info: dict = field(default_factory=dict)
    feedback_ms: float = 0.0                     # of solve_ms, what ran after the state was known (RTI feedback)


class Controller(Protocol):
    name: str

    def reset(self) -> None: ...

    def step(self, t_s: float, state: np.ndarray, ref: ReferenceWindow, stage_params: np.ndarray) -> ControlOutput:
        """state: (13,) [pos_enu_m, vel_enu_m_s, quat_wxyz, rate_flu_rad_s];
        stage_params: (N+1, N_PARAMS) from VehicleModel.stage_vectors (row 0 = now)."""
        ...
