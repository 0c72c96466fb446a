"""The control loop's view of the autopilot (onboard.service.ports.AutopilotPort) over MavlinkLink."""
from __future__ import annotations

import math
import threading
import time
from dataclasses import asdict

import numpy as np

from onboard.mavlink.link import MavlinkLink, mavlink2
from onboard.mavlink.px4 import FlightMode, LandedState
from onboard.service.ports import StateEstimate


class AutopilotPortAdapter:
    def __init__(self, link: MavlinkLink):
        self.link = link
        self._new_state = threading.Condition()
        link.add_state_listener(self._on_state)

    def _on_state(self, _est) -> None:       # the link's reader thread
        with self._new_state:
            self._new_state.notify_all()

    def latest_state(self) -> StateEstimate | None:
        return self.link.state_estimate()

    def wait_state(self, newer_than_s: float, timeout_s: float) -> StateEstimate | None:
        deadline = time.monotonic() + timeout_s
        with self._new_state:
            while True:
                est = self.link.state_estimate()
                if est is not None and est.t_rx_s > newer_than_s:
                    return est
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._new_state.wait(remaining)

    def is_armed(self) -> bool:
        return self.link.autopilot_status().armed

    def is_offboard(self) -> bool:
        return self.link.autopilot_status().mode is FlightMode.OFFBOARD

    def on_ground(self) -> bool:
        return self.link.autopilot_status().landed_state in (LandedState.ON_GROUND, LandedState.UNDEFINED)

    def crash_reason(self) -> str | None:
        """Why the vehicle crashed (heartbeat MAV_STATE_EMERGENCY; the newest critical
        STATUSTEXT), or None while it has not."""
        status = self.link.autopilot_status()
        if status.system_status != mavlink2.MAV_STATE_EMERGENCY:
            return None
        return status.critical_texts[-1] if status.critical_texts else "the autopilot reports an emergency"

    def battery_remaining_frac(self) -> float:
        value = self.link.autopilot_status().battery_remaining
        return 1.0 if not math.isfinite(value) else float(value)

    def arm(self, timeout_s: float) -> None:
        """Arm, and wait until the autopilot's heartbeat says so (the ACK alone leaves the 1 Hz
        armed flag stale, and the loop would take the vehicle for disarmed)."""
        self.link.arm(timeout_s)
        self.link.wait_for(lambda s: s.armed, max(timeout_s, 1.5), "armed in the heartbeat")

    def disarm(self, timeout_s: float) -> None:
        self.link.disarm(timeout_s)

    def kill(self, timeout_s: float) -> None:
        self.link.kill(timeout_s)

    def land(self, timeout_s: float) -> None:
        self.link.land(timeout_s)

    def set_offboard(self, timeout_s: float) -> None:
        self.link.set_mode(FlightMode.OFFBOARD, timeout_s)
        # The mode shows in the 1 Hz HEARTBEAT (PX4 sends no extra one on a mode change): give it
        # three heartbeats, however short the command timeout.
        self.link.wait_mode(FlightMode.OFFBOARD, max(timeout_s, 3.0))

    def send_motor_commands(self, command: np.ndarray) -> None:
        self.link.send_motor_commands(command)

    def send_rate_setpoint(self, rate_flu_rad_s: np.ndarray, thrust_norm: float) -> None:
        self.link.send_rate_setpoint(rate_flu_rad_s, thrust_norm)

    def stats(self) -> dict:
        s = asdict(self.link.stats())
        s["state"] = self.link.state.value
        status = self.link.autopilot_status()
        s["mode"] = status.mode.name
        s["armed"] = status.armed
        s["battery_voltage_v"] = status.battery_voltage_v
        s["battery_remaining"] = status.battery_remaining
        if not math.isfinite(s["last_heard_age_s"]):
            s["last_heard_age_s"] = None
        return s

    def close(self) -> None:
        self.link.close()
