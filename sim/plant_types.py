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


class GroundContact:
    """What both plants (sim/plant.py ideal, sim/physics.py realistic) do alike with their state
    ``x`` (13,), ``t_s``, ``acc_enu_m_s2``, ``size_m``, ``on_ground``, ``crashed``, ``config``."""

    def _touch_down(self, x: np.ndarray) -> None:
        self.crashed |= touch_down(x, self.config)
        self.on_ground = True

    def _rest_on_ground(self) -> None:
        """Resting on the ground (thrust below the weight): level, no motion."""
        self.x[3:6] = 0.0
        self.x[6:10] = yaw_only(self.x[6:10])
        self.x[10:13] = 0.0
        self.x[2] = self.config.ground_z_m
        self.acc_enu_m_s2 = np.zeros(3)

    def _advance(self, x_next: np.ndarray, v_before: np.ndarray, dt: float) -> None:
        """Take the integrated state; below the ground it touches down (a landing or a crash)."""
        self.on_ground = False
        if x_next[2] < self.config.ground_z_m:
            self._touch_down(x_next)
        self.x = x_next
        self.acc_enu_m_s2 = (self.x[3:6] - v_before) / dt

    def _state_with(self, thrusts_n: np.ndarray) -> PlantState:
        x = self.x
        return PlantState(
            t_s=self.t_s, pos_enu_m=x[0:3].copy(), vel_enu_m_s=x[3:6].copy(), quat_wxyz=x[6:10].copy(),
            rate_flu_rad_s=x[10:13].copy(), acc_enu_m_s2=self.acc_enu_m_s2.copy(), thrusts_n=thrusts_n,
            size_m=self.size_m, on_ground=self.on_ground, crashed=self.crashed,
        )
