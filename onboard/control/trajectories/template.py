"""The trajectory contract (after RotorPy's ``traj_template.py``) and the flat-output container.

A trajectory is anything with ``duration_s`` and ``sample(t_s) -> FlatOutputs``, vectorised over
a time array. Times before 0 hold the start, times after ``duration_s`` hold the end, so a
finished trajectory is a hover. World frame ENU (z up), SI units, yaw in radians (ENU, from +x).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class FlatOutputs:
    """Flat outputs and their derivatives at M times. Vectors are (M, 3), scalars (M,)."""

    t_s: np.ndarray
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    acc_enu_m_s2: np.ndarray
    jerk_enu_m_s3: np.ndarray
    snap_enu_m_s4: np.ndarray
    yaw_rad: np.ndarray
    yaw_rate_rad_s: np.ndarray
    yaw_acc_rad_s2: np.ndarray

    @classmethod
    def from_derivatives(cls, t_s: np.ndarray, pos: np.ndarray, yaw: np.ndarray) -> "FlatOutputs":
        """pos: (5, M, 3) position and derivatives 1..4; yaw: (3, M) yaw and derivatives 1..2."""
        return cls(t_s, pos[0], pos[1], pos[2], pos[3], pos[4], yaw[0], yaw[1], yaw[2])

    def __len__(self) -> int:
        return self.t_s.shape[0]


@runtime_checkable
class Trajectory(Protocol):
    """Anything that can be sampled. Implementations must be vectorised over ``t_s``."""

    duration_s: float

    def sample(self, t_s) -> FlatOutputs:
        """Flat outputs at the times ``t_s`` (scalar or 1-D array, seconds from the start)."""
        ...


def as_times(t_s) -> np.ndarray:
    """A 1-D float array of times from a scalar or array."""
    return np.atleast_1d(np.asarray(t_s, dtype=float)).reshape(-1)
