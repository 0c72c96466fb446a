"""In-process closed-loop simulator, faster than real time.

The truth plant runs at its own step (2 ms); the controller runs every ``control_period_s``
(10 ms). The size follows the servo's first-order model toward the planned profile L_ref(t).

- ``profile`` ideal (or None): :class:`sim.plant.Plant`, the sim's own physics with the realism
  off and an optional mismatch; the controller measures the truth plus white noise, without
  delay, and its command acts at once.
- ``profile`` realistic: :class:`sim.physics.RealisticPlant` (its own physics, the truth drawn
  by ``seed``), :class:`sim.sensing.SensorSuite` (mocap at 120 Hz with latency, differentiated
  velocity, gyro bias, the size through the servo board) and :class:`sim.sensing.CommandDelay`
  (compute + link): about 30 ms from sensor to actuator.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from onboard.control.base import Controller, ControllerStatus, ReferenceWindow
from onboard.model import VehicleModel
from sim.plant import PlantConfig
from sim.profile import PlantProfile, make_plant

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NoiseConfig:
    pos_std_m: float = 0.001
    att_std_rad: float = math.radians(0.5)
    vel_std_m_s: float = 0.005
    rate_std_rad_s: float = 0.01
    seed: int = 0


@dataclass
class ClosedLoopConfig:
    duration_s: float
    control_period_s: float = 0.01
    plant: PlantConfig = field(default_factory=PlantConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    initial_pos_enu_m: tuple[float, float, float] | None = None   # default: the reference at t=0
    initial_size_m: float | None = None
    profile: PlantProfile | None = None    # None: the ideal plant
    seed: int = 0                          # realistic profile: the truth draw and the sensor noise

    @property
    def realistic(self) -> bool:
        return self.profile is not None and self.profile.realistic


@dataclass
class ClosedLoopLog:
    t_s: np.ndarray
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    quat_wxyz: np.ndarray
    rate_flu_rad_s: np.ndarray
    ref_pos_enu_m: np.ndarray
    ref_rate_flu_rad_s: np.ndarray
    thrust_cmd_n: np.ndarray
    size_m: np.ndarray
    size_ref_m: np.ndarray
    status: list
    step_ms: np.ndarray
    solve_ms: np.ndarray
    crashed: bool
    wall_s: float
    rotor_thrusts_n: np.ndarray | None = None   # realised rotor thrusts (realistic: after lag, sag, spread)
    meas_size_m: np.ndarray | None = None       # the size the controller knew

    @property
    def pos_error_m(self) -> np.ndarray:
        return np.linalg.norm(self.pos_enu_m - self.ref_pos_enu_m, axis=1)

    def saturated_fraction(self, thrust_max_n: float, tol_n: float = 1e-3) -> float:
        """Fraction of control steps in which at least one rotor is at its upper limit."""
        return float(np.mean(np.any(self.thrust_cmd_n >= thrust_max_n - tol_n, axis=1)))

    @property
    def realtime_factor(self) -> float:
        return float(self.t_s[-1] / self.wall_s) if self.wall_s > 0 else float("inf")


def _quat_noise(q: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    dtheta = rng.normal(0.0, std, 3)
    dq = np.concatenate([[1.0], 0.5 * dtheta])
    w1, x1, y1, z1 = q
    w2, x2, y2, z2 = dq
    out = np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])
    return out / np.linalg.norm(out)


def run_closed_loop(controller: Controller, reference: Callable[[float, float], ReferenceWindow],
                    model: VehicleModel, config: ClosedLoopConfig,
                    stage_params: Callable[[float, ReferenceWindow, float], np.ndarray],
                    progress: Callable[[float], None] | None = None) -> ClosedLoopLog:
    """Fly ``controller`` along ``reference(t_s, measured_size_m)``.

    ``stage_params(t_s, ref, measured_size_m)`` returns the controller's (N+1, N_PARAMS) stage
    parameters (frozen or morph-aware); the plant's truth comes from its own model.
    """
    rng = np.random.default_rng(config.noise.seed)
    ref0 = reference(0.0, config.initial_size_m or model.size_max_m)
    start = np.asarray(config.initial_pos_enu_m if config.initial_pos_enu_m is not None else ref0.pos_enu_m[0])
    size0 = config.initial_size_m if config.initial_size_m is not None else float(ref0.size_m[0])
    plant = make_plant(config.profile, config.seed, config.plant, initial_size_m=size0, initial_pos_enu_m=start)
    x0 = np.zeros(13)
    x0[0:3] = start
    x0[3:6] = ref0.vel_enu_m_s[0] if config.initial_pos_enu_m is None else 0.0
    x0[6:10] = ref0.quat_wxyz[0] if config.initial_pos_enu_m is None else [1, 0, 0, 0]
    plant.reset_state(x0)
    # Start with the rotors at the hover thrusts so the first instant is not a free fall.
    plant.thrusts_n = np.clip(ref0.thrusts_n[0], 0.0, None)
    realistic = config.realistic
    if realistic:
        from sim.sensing import CommandDelay, SensorSuite

        plant.set_rotor_thrusts_n(np.clip(ref0.thrusts_n[0], 0.0, None))
        sensors = SensorSuite(config.profile.sensing, config.seed, config.plant.dt_s)
        sensors.prime(plant.state())
        delay = CommandDelay(config.profile.timing)
    substeps = int(round(config.control_period_s / config.plant.dt_s))
    n_steps = int(round(config.duration_s / config.control_period_s))
    rows = {k: [] for k in ("t", "p", "v", "q", "w", "rp", "rw", "u", "L", "Lr", "step", "solve", "T", "Lm")}
    status = []
    controller.reset()
    wall0 = time.perf_counter()
    n = config.noise
    for k in range(n_steps):
        t = k * config.control_period_s
        s = plant.state()
        if realistic:
            meas, size_meas = sensors.estimate(), float(sensors.size_m)
        else:
            meas = np.concatenate([
                s.pos_enu_m + rng.normal(0, n.pos_std_m, 3),
                s.vel_enu_m_s + rng.normal(0, n.vel_std_m_s, 3),
                _quat_noise(s.quat_wxyz, n.att_std_rad, rng),
                s.rate_flu_rad_s + rng.normal(0, n.rate_std_rad_s, 3),
            ])
            size_meas = s.size_m
        ref = reference(t, size_meas)
        t0 = time.perf_counter()
        params = stage_params(t, ref, size_meas)
        out = controller.step(t, meas, ref, params)
        step_ms = (time.perf_counter() - t0) * 1e3
        if out.status is ControllerStatus.FAILED or not np.all(np.isfinite(out.thrusts_n)):
            raise RuntimeError(f"{controller.name} failed at t={t:.2f} s (no fallback in the batch simulator)")
        plant.set_size_target_m(float(ref.size_m[0]))
        if realistic:
            delay.push(t, out.thrusts_n)
            for _ in range(substeps):
                due = delay.due(plant.t_s)
                if due is not None:
                    plant.set_thrust_command_n(due)
                sensors.observe(plant.step())
        else:
            plant.set_thrust_command_n(out.thrusts_n)
            for _ in range(substeps):
                plant.step()
        rows["t"].append(t)
        rows["p"].append(s.pos_enu_m)
        rows["v"].append(s.vel_enu_m_s)
        rows["q"].append(s.quat_wxyz)
        rows["w"].append(s.rate_flu_rad_s)
        rows["rp"].append(ref.pos_enu_m[0])
        rows["rw"].append(ref.rate_flu_rad_s[0])
        rows["u"].append(np.clip(out.thrusts_n, 0.0, None) if realistic else plant.thrust_cmd_n.copy())
        rows["T"].append(s.thrusts_n)
        rows["Lm"].append(size_meas)
        rows["L"].append(s.size_m)
        rows["Lr"].append(float(ref.size_m[0]))
        rows["step"].append(step_ms)
        rows["solve"].append(out.solve_ms)
        status.append(out.status.value)
        if plant.crashed:
            log.warning("%s crashed at t=%.2f s", controller.name, t)
            break
        if progress is not None and k % 50 == 0:
            progress(t / config.duration_s)
    wall = time.perf_counter() - wall0
    a = {k: np.asarray(v) for k, v in rows.items()}
    return ClosedLoopLog(a["t"], a["p"], a["v"], a["q"], a["w"], a["rp"], a["rw"], a["u"], a["L"], a["Lr"],
                         status, a["step"], a["solve"], plant.crashed, wall, a["T"], a["Lm"])

