"""The truth plant: rigid body (the model's dynamics), motor lag, saturation, rotor drag,
size dynamics, payload and the ground.

One class serves both the in-process closed-loop simulator (stepped as fast as possible) and the
real-time HIL vehicle (stepped at >= 500 Hz by its own clock). It knows nothing of MAVLink or
serial: those endpoints sit on top of it.

The size either follows the paper's first-order servo model internally
(dL/dt = (L_ref - L) / sigma, rate-limited), or comes from an external source (the simulated
servo board's mechanics) through ``size_source``. The internal model stops at
:meth:`Plant.set_size_obstruction_m` (a grasped object) and freezes while ``size_stuck`` (fault).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from onboard.frames import quat_from_yaw, yaw_from_quat  # pure math (one home); the physics here is the sim's own
from onboard.model import GRAVITY_M_S2, Payload, VehicleModel
from onboard.model import layout
from onboard.model.dynamics import rk4_step_function
from sim.plant_types import GroundContact, Mismatch, PlantConfig, PlantState, yaw_only

__all__ = ["Mismatch", "Plant", "PlantConfig", "PlantState", "yaw_only"]


class Plant(GroundContact):
    """Truth plant of the ``ideal`` profile (the controller's model). Not thread-safe: one owner
    steps it. The ``realistic`` profile's plant is :class:`sim.physics.RealisticPlant`."""

    profile_name = "ideal"

    def __init__(self, model: VehicleModel | None = None, config: PlantConfig | None = None,
                 size_source: Callable[[], float] | None = None, initial_size_m: float | None = None,
                 initial_pos_enu_m=(0.0, 0.0, 0.0)):
        self.model = model or VehicleModel.default()
        self.config = config or PlantConfig()
        self._step = rk4_step_function(self.config.dt_s)
        self._size_source = size_source
        self.size_m = float(initial_size_m if initial_size_m is not None else self.model.size_max_m)
        self.size_target_m = self.size_m
        self.size_obstruction_m: float | None = None   # internal size model: a grasped object stops it here
        self.size_stuck = False                        # internal size model: the servo does not move (fault)
        self.payload: Payload | None = None
        self.motor_scale = np.ones(4)   # thrust efficiency per motor (fault injection)
        self.f_ext_enu_n = np.asarray(self.config.f_ext_enu_n, dtype=float)
        self._coeffs = self._truth_coeffs()
        p0 = self.model.at(self.size_m)
        self._tau_motor = p0.motor_time_constant_s
        self._t_min, self._t_max = p0.thrust_min_n, p0.thrust_max_n
        self.thrust_cmd_n = np.zeros(4)
        x = np.zeros(13)
        x[0:3] = initial_pos_enu_m
        x[6] = 1.0
        self.x = x
        self.thrusts_n = np.zeros(4)
        self.acc_enu_m_s2 = np.zeros(3)
        self.t_s = 0.0
        self.on_ground = x[2] <= self.config.ground_z_m + 1e-6
        self.crashed = False

    # ----------------------------------------------------------------- inputs
    def set_thrust_command_n(self, thrusts_n) -> None:
        t = np.asarray(thrusts_n, dtype=float)
        if t.shape != (4,) or not np.all(np.isfinite(t)):
            raise ValueError(f"thrust command must be 4 finite values, got {thrusts_n!r}")
        self.thrust_cmd_n = np.clip(t, self._t_min, self._t_max)

    def set_size_target_m(self, size_m: float) -> None:
        self.size_target_m = self.model.check_size(size_m)

    def set_size_obstruction_m(self, min_m: float | None) -> None:
        """Lowest size the internal size model can reach (an object in the ring); None clears it.
        An external ``size_source`` (the servo board) takes its own obstruction instead."""
        if min_m is not None and not math.isfinite(min_m):
            raise ValueError(f"size obstruction must be finite or None, got {min_m!r}")
        self.size_obstruction_m = None if min_m is None else float(min_m)
        if self.size_obstruction_m is not None and self._size_source is None:
            self.size_m = min(max(self.size_m, self.size_obstruction_m), self.model.size_max_m)

    def attach_payload(self, payload: Payload | None) -> None:
        self.payload = payload
        self._coeffs = self._truth_coeffs()

    def reset_state(self, x: np.ndarray) -> None:
        self.x = np.asarray(x, dtype=float).copy()
        self.on_ground = False

    # ------------------------------------------------------------------ truth
    def _truth_coeffs(self) -> np.ndarray:
        c = self.model.param_polynomial(self.payload).copy()
        mm = self.config.mismatch
        c[:, layout.SL_MASS] *= mm.mass_scale
        c[:, layout.SL_INERTIA] *= mm.inertia_scale
        c[0, layout.SL_COG] += np.asarray(mm.cog_offset_m)
        return c

    def truth_params(self) -> np.ndarray:
        p = self.model.stage_vectors(np.array([self.size_m]), coeffs=self._coeffs)[0]
        p[layout.SL_F_EXT] = self.f_ext_enu_n
        return p

    @property
    def mass_kg(self) -> float:
        return float(self.truth_params()[0])

    # ------------------------------------------------------------------- step
    def _advance_size(self, dt: float) -> None:
        if self._size_source is not None:
            self.size_m = float(self._size_source())
            return
        if self.size_stuck:
            return
        cfg = self.config
        rate = (self.size_target_m - self.size_m) / cfg.servo_sigma_s
        rate = max(-cfg.servo_max_rate_m_s, min(cfg.servo_max_rate_m_s, rate))
        lo = max(self.model.size_min_m, self.size_obstruction_m or 0.0)
        self.size_m = float(np.clip(self.size_m + rate * dt, lo, self.model.size_max_m))

    def step(self, dt_s: float | None = None) -> PlantState:
        dt = self.config.dt_s if dt_s is None else dt_s
        if dt != self.config.dt_s:
            raise ValueError("the plant integrates with its configured dt_s")
        self._advance_size(dt)
        alpha = 1.0 - math.exp(-dt / self._tau_motor)
        target = self.thrust_cmd_n if not self.crashed else np.zeros(4)
        self.thrusts_n = self.thrusts_n + alpha * (target - self.thrusts_n)
        actual = self.thrusts_n * self.motor_scale
        p = self.truth_params()
        v_before = self.x[3:6].copy()
        if self.crashed:
            self.t_s += dt
            return self.state()
        weight = p[0] * GRAVITY_M_S2
        if self.on_ground and actual.sum() <= weight:
            self._rest_on_ground()
        else:
            self._advance(np.asarray(self._step(self.x, actual, p)).ravel(), v_before, dt)
        self.t_s += dt
        return self.state()

    def state(self) -> PlantState:
        return self._state_with(self.thrusts_n * self.motor_scale)
