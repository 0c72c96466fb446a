"""The small interfaces the control loop talks to. The real links implement them; the logic
above never knows whether it flies real hardware or the simulated vehicle."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class StateEstimate:
    """The vehicle's state estimate in the project's frames (converted once at the MAVLink
    boundary). The one type for it: the MAVLink link publishes it, the port hands it on."""

    t_rx_s: float                 # time.monotonic() at reception
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    quat_wxyz: np.ndarray         # body FLU → world ENU
    rate_flu_rad_s: np.ndarray
    t_autopilot_s: float = math.nan   # the autopilot's timestamp (boot time); nan: not known
    source: str = ""              # "odometry" or "local_position" (MAVLink); "" elsewhere

    def vector(self) -> np.ndarray:
        """(13,) [pos, vel, quat, rate] as the controllers take it."""
        return np.concatenate([self.pos_enu_m, self.vel_enu_m_s, self.quat_wxyz, self.rate_flu_rad_s])


@dataclass
class VehicleSnapshot:
    """What the loop knows about the vehicle this period (ENU/FLU, SI): the mission executor's
    input. Lives here, beside the ports, so the service and the missions share it without
    importing each other."""

    t_s: float
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    quat_wxyz: np.ndarray
    rate_flu_rad_s: np.ndarray
    size_m: float                     # measured
    size_target_m: float              # last commanded
    servo_ok: bool = True             # morphing available
    on_ground: bool = False
    thrusts_n: np.ndarray = field(default_factory=lambda: np.zeros(4))  # commanded
    battery_remaining_frac: float = float("nan")
    mass_kg_model: float = float("nan")  # what the controller currently assumes
    ready_to_fly: bool = True         # False while arming / switching to offboard: segment clocks wait
    size_age_s: float = 0.0           # age of size_m (the board's newest telemetry; inf: none yet)


class AutopilotPort(Protocol):
    def latest_state(self) -> StateEstimate | None: ...
    def wait_state(self, newer_than_s: float, timeout_s: float) -> StateEstimate | None:
        """The newest state once one received after ``newer_than_s`` is there (at once if it
        already is); None after ``timeout_s`` without one."""
        ...
    def is_armed(self) -> bool: ...
    def is_offboard(self) -> bool: ...
    def on_ground(self) -> bool: ...
    def crash_reason(self) -> str | None: ...   # None while the vehicle has not crashed
    def battery_remaining_frac(self) -> float: ...
    def arm(self, timeout_s: float) -> None: ...
    def disarm(self, timeout_s: float) -> None: ...
    def kill(self, timeout_s: float) -> None: ...
    def land(self, timeout_s: float) -> None: ...
    def set_offboard(self, timeout_s: float) -> None: ...
    def send_motor_commands(self, command: np.ndarray) -> None: ...
    def send_rate_setpoint(self, rate_flu_rad_s: np.ndarray, thrust_norm: float) -> None: ...
    def stats(self) -> dict: ...
    def close(self) -> None: ...


class ServoPort(Protocol):
    def set_target_size_m(self, size_m: float) -> None: ...
    def measured_size_m(self) -> float | None: ...
    def telemetry_age_s(self) -> float | None:
        """Seconds since the board's newest telemetry (None: none yet)."""
        ...
    def available(self) -> bool: ...
    def stats(self) -> dict: ...
    def close(self) -> None: ...
