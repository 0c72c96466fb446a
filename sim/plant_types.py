"""Types both truth plants share (the ideal :class:`sim.plant.Plant` and the realistic
:class:`sim.physics.RealisticPlant`): configuration, the state they report, the ground's yaw-only
attitude. No dependency on the controller's model (onboard.model)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from onboard.frames import quat_from_yaw, yaw_from_quat  # pure math (one home)

GRAVITY_M_S2 = 9.81


@dataclass(frozen=True)
class Mismatch:
    """Differences between the truth plant and the controller's model (model mismatch)."""

    mass_scale: float = 1.0
    inertia_scale: float = 1.0
    cog_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PlantConfig:
    dt_s: float = 0.002                     # physics step (500 Hz)
    servo_sigma_s: float = 0.15             # internal first-order size model time constant
    servo_max_rate_m_s: float = 0.08        # size rate limit: the DS3230 at full speed (sim/servo_board/mechanics.py)
    crash_speed_m_s: float = 2.5            # vertical impact speed counted as a crash
    crash_tilt_rad: float = math.radians(75)
    ground_z_m: float = 0.0
    mismatch: Mismatch = field(default_factory=Mismatch)
    f_ext_enu_n: tuple[float, float, float] = (0.0, 0.0, 0.0)   # constant disturbance force


@dataclass
class PlantState:
    t_s: float
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    quat_wxyz: np.ndarray
    rate_flu_rad_s: np.ndarray
    acc_enu_m_s2: np.ndarray
    thrusts_n: np.ndarray          # actual rotor thrusts after lag and saturation
    size_m: float
    on_ground: bool
    crashed: bool

    def vector(self) -> np.ndarray:
        return np.concatenate([self.pos_enu_m, self.vel_enu_m_s, self.quat_wxyz, self.rate_flu_rad_s])

    def specific_force_flu_m_s2(self) -> np.ndarray:
        """What an accelerometer measures (body FLU), excluding gravity's reaction on the ground."""
        from onboard.frames import quat_multiply  # small helper, pure numpy
        a = self.acc_enu_m_s2 - np.array([0.0, 0.0, -GRAVITY_M_S2])
        q = self.quat_wxyz
        qc = q * np.array([1, -1, -1, -1])
        return quat_multiply(quat_multiply(qc, np.concatenate([[0.0], a])), q)[1:]


def yaw_only(q: np.ndarray) -> np.ndarray:
    """The heading part of an attitude (level, same yaw)."""
    return quat_from_yaw(yaw_from_quat(q))


def touch_down(x: np.ndarray, cfg: PlantConfig) -> bool:
    """The vehicle meets the ground (state ``x`` changed in place: on the ground, at rest, level,
    same yaw). True when it hit too fast or too tilted to count as a landing (a crash)."""
    tilt = 2 * math.acos(min(1.0, math.sqrt(x[6] ** 2 + x[9] ** 2)))
    crashed = -x[5] > cfg.crash_speed_m_s or tilt > cfg.crash_tilt_rad
    x[2] = cfg.ground_z_m
    x[3:6] = 0.0
    x[10:13] = 0.0
    x[6:10] = yaw_only(x[6:10])
    return bool(crashed)
