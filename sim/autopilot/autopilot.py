"""Flight logic of the simulated PX4-like autopilot: arming, modes, offboard rules, failsafes.

No MAVLink here: :mod:`sim.autopilot.server` decodes messages into the calls below and encodes
the results. Every method takes the sim time ``now_s`` (monotonic seconds since start).

PX4-like rules implemented (the firmware profile's differences, ArduPilot's GUIDED among them,
are in :mod:`sim.autopilot.firmware`):
- OFFBOARD is entered only while setpoints stream (≥ 2 in the last second, the newest younger
  than the loss timeout, parameter COM_OF_LOSS_T); otherwise the mode switch is DENIED.
- Offboard loss (no setpoint for the loss timeout): COM_OBL_RC_ACT; by default hold position
  (AUTO_LOITER), then after ``hold_time_s`` land (AUTO_LAND), then disarm on the ground. If the stream comes back during
  the hold (``resume_when_streaming``, PX4's failsafe clearing during COM_FAIL_ACT_T), OFFBOARD
  is resumed; once landing has started it is not.
- Kill (ARM_DISARM p1=0, p2=21196) stops the motors at once, even in flight; a plain disarm
  in flight is DENIED. Low battery in flight lands. A crash disarms.
"""
from __future__ import annotations

import collections
import enum
import logging
from dataclasses import dataclass

import numpy as np

from onboard.frames import yaw_from_quat
from onboard.mavlink.px4 import FlightMode, LandedState
from sim.autopilot.config import SimVehicleConfig
from sim.autopilot.control import Cascade
from sim.autopilot.estimate import Estimate
from sim.autopilot.firmware import OBL_DISARM, OBL_LAND, ClimbRateController, FirmwareRules, level_quat
from sim.truth_vehicle import TruthVehicle

log = logging.getLogger(__name__)

HOLD_MODES = {FlightMode.POSCTL, FlightMode.ALTCTL, FlightMode.MANUAL, FlightMode.STABILIZED,
              FlightMode.AUTO_LOITER}
SETTABLE_MODES = HOLD_MODES | {FlightMode.OFFBOARD, FlightMode.AUTO_TAKEOFF, FlightMode.AUTO_LAND}
# Modes that need a local position estimate (PX4 mode_req_local_position; the sim asks it of
# offboard whatever the setpoint type), and PX4's names for them (mode_util::nav_state_names).
NEEDS_LOCAL_POSITION = {FlightMode.POSCTL, FlightMode.OFFBOARD, FlightMode.AUTO_LOITER, FlightMode.AUTO_TAKEOFF}
PX4_MODE_NAMES = {FlightMode.POSCTL: "Position", FlightMode.OFFBOARD: "Offboard", FlightMode.AUTO_LOITER: "Hold",
                  FlightMode.AUTO_TAKEOFF: "Takeoff", FlightMode.AUTO_LAND: "Land", FlightMode.ALTCTL: "Altitude",
                  FlightMode.MANUAL: "Manual", FlightMode.STABILIZED: "Stabilized"}


class Result(enum.IntEnum):
    """Command outcome; the values are MAV_RESULT's."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class SetpointKind(enum.Enum):
    MOTORS = "motors"        # normalised motor commands in [0, 1]
    RATES = "rates"          # body rates (FLU) + normalised collective thrust
    ATTITUDE = "attitude"    # attitude (ENU/FLU) + optional body-rate feed-forward + thrust


@dataclass(frozen=True)
class OffboardSetpoint:
    kind: SetpointKind
    t_rx_s: float
    motor_cmd: np.ndarray | None = None      # (4,) in [0, 1]
    rate_flu_rad_s: np.ndarray | None = None
    quat_wxyz: np.ndarray | None = None
    thrust_norm: float = 0.0                 # T / autopilot.thrust_norm_full_scale_n, in [0, 1]
    climb_rate_m_s: float | None = None      # ArduPilot: the thrust field read as a climb rate


class Autopilot:
    """Not thread-safe: the sim loop owns it."""

    def __init__(self, config: SimVehicleConfig, vehicle: TruthVehicle, home_enu_m, home_yaw_rad: float = 0.0):
        """``vehicle``: the airframe as the autopilot's parameters describe it (the sim's own
        description, sim/truth_vehicle.toml): geometry, allocation, thrust curve."""
        self.cfg = config
        self.vehicle = vehicle
        self.cascade = Cascade(vehicle, config.autopilot.gains)
        self.fw = FirmwareRules(config, vehicle)
        self.params = self.fw.params
        self._climb = ClimbRateController()
        self._guided_timed_out = False
        self.thrust_norm_full_scale_n = config.autopilot.thrust_norm_full_scale_n
        self.home_enu_m = np.asarray(home_enu_m, dtype=float).copy()
        self.armed = False
        self.mode = FlightMode.POSCTL
        self.landed = True
        self.has_flown = False
        self.crashed = False
        self.setpoint: OffboardSetpoint | None = None
        self._sp_times: collections.deque[float] = collections.deque(maxlen=8)
        self._target_enu_m = self.home_enu_m.copy()
        self._target_yaw_rad = home_yaw_rad
        self._ground_since_s: float | None = 0.0
        self._landed_since_s = 0.0
        self._armed_since_s = 0.0
        self._failsafe_since_s: float | None = None
        self._takeoff_goal_z_m = 0.0
        self.events: list[tuple[int, str]] = []   # (MAV_SEVERITY, text), drained by the server
        self.kill_count = 0
        self.local_position_valid = True   # set every step by the vehicle (False: no vision, --estimate ev)

    # --------------------------------------------------------------- helpers
    def report(self, severity: int, text: str) -> None:
        """A STATUSTEXT (MAV_SEVERITY, text) for the ground; the server drains ``events``."""
        log.info("autopilot: %s", text)
        self.events.append((severity, text))

    @property
    def in_failsafe(self) -> bool:
        """Holding after an offboard loss (the failsafe's timer runs)."""
        return self._failsafe_since_s is not None

    def _set_mode(self, mode: FlightMode, now_s: float, est: Estimate | None) -> None:
        if mode != self.mode:
            self.report(6, f"mode {self.mode.name} -> {mode.name}")
        self.mode = mode
        self.cascade.reset()
        self._guided_timed_out = False
        if est is not None:
            self._target_enu_m = est.pos_enu_m.copy()
            self._target_yaw_rad = yaw_from_quat(est.quat_wxyz)
        if mode == FlightMode.AUTO_TAKEOFF and est is not None:
            self._target_enu_m[2] = est.pos_enu_m[2]
        self._failsafe_since_s = None   # the failsafe path sets it again after switching

    def setpoint_streaming(self, now_s: float) -> bool:
        recent = [t for t in self._sp_times if now_s - t <= 1.0]
        return len(recent) >= 2 and now_s - recent[-1] <= self.fw.loss_timeout_s

    @property
    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode == FlightMode.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == FlightMode.AUTO_LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    # --------------------------------------------------------------- inputs
    def on_setpoint(self, sp: OffboardSetpoint) -> None:
        self.setpoint = sp
        self._sp_times.append(sp.t_rx_s)
        if self._guided_timed_out:
            self._guided_timed_out = False
            self.report(5, "guided: attitude targets back")

    def _mode_needs_position(self, mode: FlightMode) -> bool:
        """PX4: the modes of NEEDS_LOCAL_POSITION; ArduCopter: its own (GUIDED_NOGPS, STABILIZE and
        ALT_HOLD arm and fly without a position estimate)."""
        if self.fw.ardupilot:
            from onboard.mavlink.ardupilot import copter_mode_for

            copter = self.fw.copter_mode or copter_mode_for(mode)
            return copter is not None and copter.name in ("GUIDED", "LOITER", "POSHOLD", "AUTO", "RTL", "BRAKE")
        return mode in NEEDS_LOCAL_POSITION

    def arm(self, now_s: float, est: Estimate | None) -> Result:
        if self.armed:
            return Result.ACCEPTED
        if self.crashed or not self.landed:
            return Result.DENIED
        if not self.local_position_valid and self._mode_needs_position(self.mode):
            if self.fw.ardupilot:   # AP_Arming_Copter::mandatory_gps_checks; arming answers FAILED
                self.report(2, "PreArm: Need Position Estimate")
                return Result.FAILED
            self.report(2, "Preflight Fail: No valid local position estimate")
            self.report(2, "Arming denied: Resolve system health failures first")
            return Result.TEMPORARILY_REJECTED
        self.armed = True
        self.has_flown = False
        self._armed_since_s = now_s
        if self.mode == FlightMode.AUTO_LAND:
            self._set_mode(FlightMode.AUTO_LOITER, now_s, est)
        self.cascade.reset()
        self.report(6, "armed")
        return Result.ACCEPTED

    def disarm(self, now_s: float, force: bool) -> Result:
        if force:
            self.kill_count += 1
            self._disarm("kill: motors stopped")
            return Result.ACCEPTED
        if self.armed and not self.landed:
            return Result.DENIED
        self._disarm("disarmed")
        return Result.ACCEPTED

    def terminate(self, why: str) -> None:
        """Flight termination (e.g. a collision in the world): motors off, no re-arming."""
        if not self.crashed:
            self.crashed = True
            self.report(2, why)
        self._disarm(why)

    def _disarm(self, why: str) -> None:
        if self.armed:
            self.report(4 if "kill" in why else 6, why)
        self.armed = False

    def request_mode(self, mode: FlightMode, now_s: float, est: Estimate | None) -> Result:
        if mode not in SETTABLE_MODES:
            return Result.UNSUPPORTED
        if not self.local_position_valid and not self.fw.ardupilot and mode in NEEDS_LOCAL_POSITION:
            # (ArduCopter's own rule and text are in MavlinkServer._copter_mode)
            self.report(2, f"Switching to {PX4_MODE_NAMES[mode]} is currently not available")
            return Result.TEMPORARILY_REJECTED
        if mode == FlightMode.OFFBOARD and self.fw.stream_needed_to_enter_offboard \
                and not self.setpoint_streaming(now_s):
            self.report(4, "offboard denied: no setpoint stream")
            return Result.DENIED
        if mode == FlightMode.AUTO_TAKEOFF:
            return self.takeoff(None, now_s, est)
        if mode == self.mode:
            return Result.ACCEPTED
        self._set_mode(mode, now_s, est)
        return Result.ACCEPTED

    def takeoff(self, altitude_up_m: float | None, now_s: float, est: Estimate | None) -> Result:
        if not self.armed or self.crashed:
            return Result.DENIED
        base_z = self.home_enu_m[2] if est is None else float(est.pos_enu_m[2])
        up = self.cfg.autopilot.takeoff_altitude_m if altitude_up_m is None else altitude_up_m
        self._set_mode(FlightMode.AUTO_TAKEOFF, now_s, est)
        self._takeoff_goal_z_m = (base_z if self.landed else self.home_enu_m[2]) + max(up, 0.2)
        return Result.ACCEPTED

    def land(self, now_s: float, est: Estimate | None) -> Result:
        if self.crashed:
            return Result.DENIED
        self._set_mode(FlightMode.AUTO_LAND, now_s, est)
        return Result.ACCEPTED

    # ----------------------------------------------------------------- update
    def update(self, now_s: float, dt_s: float, est: Estimate, on_ground: bool, crashed: bool, size_m: float,
               battery_depleted: bool) -> np.ndarray:
        """Advance the logic one physics step; return the four rotor thrust commands (N)."""
        self._update_land_detector(now_s, on_ground)
        if crashed and not self.crashed:
            self.crashed = True
            self.report(2, "crash detected")
            self._disarm("disarmed after crash")
        self._update_failsafes(now_s, est, battery_depleted)
        if not self.armed:
            return np.zeros(4)
        if self.mode == FlightMode.OFFBOARD and (self.setpoint is not None or self._guided_timed_out):
            if self._guided_timed_out and self.landed:
                return np.full(4, self.cfg.autopilot.idle_thrust_n)
            return self._offboard_thrusts(est, size_m, dt_s)
        if self.landed and self.mode != FlightMode.AUTO_TAKEOFF:
            self.cascade.reset()
            return np.full(4, self.cfg.autopilot.idle_thrust_n)
        pos_ref, vel_ref = self._auto_reference(now_s, dt_s, est)
        return self.cascade.position(pos_ref, vel_ref, self._target_yaw_rad, est.pos_enu_m, est.vel_enu_m_s,
                                     est.quat_wxyz, est.rate_flu_rad_s, size_m, dt_s)

    def _update_land_detector(self, now_s: float, on_ground: bool) -> None:
        if not on_ground:
            self._ground_since_s = None
            if self.landed:
                self.landed = False
                self.has_flown = self.has_flown or self.armed
            return
        if self._ground_since_s is None:
            self._ground_since_s = now_s
        if not self.landed and now_s - self._ground_since_s >= self.cfg.autopilot.land_detect_s:
            self.landed = True
            self._landed_since_s = now_s
            self.report(6, "landed")

    def _update_failsafes(self, now_s: float, est: Estimate, battery_depleted: bool) -> None:
        ap, ob = self.cfg.autopilot, self.cfg.offboard
        if not self.armed:
            return
        if self.mode == FlightMode.OFFBOARD:
            sp = self.setpoint
            if sp is None or now_s - sp.t_rx_s > self.fw.loss_timeout_s:
                self._offboard_lost(now_s, est)
        elif (self._failsafe_since_s is not None and self.mode == FlightMode.AUTO_LOITER
              and ob.resume_when_streaming and self.setpoint_streaming(now_s)):
            self.report(5, "failsafe cleared: offboard setpoints back")
            self._set_mode(FlightMode.OFFBOARD, now_s, est)
        if (self._failsafe_since_s is not None and self.mode == FlightMode.AUTO_LOITER
                and now_s - self._failsafe_since_s >= ob.hold_time_s):
            self.report(3, "failsafe: hold time over, landing")
            self._set_mode(FlightMode.AUTO_LAND, now_s, est)
        if (not self.local_position_valid and not self.landed and self.mode in NEEDS_LOCAL_POSITION
                and self.mode != FlightMode.OFFBOARD):
            self.report(2, "Failsafe: no local position, landing")
            self._set_mode(FlightMode.AUTO_LAND, now_s, est)
        if battery_depleted and ap.low_battery_land and not self.landed and self.mode != FlightMode.AUTO_LAND:
            self.report(2, "failsafe: battery depleted, landing")
            self._set_mode(FlightMode.AUTO_LAND, now_s, est)
        if self.landed:
            if self.has_flown and now_s - max(self._landed_since_s, self._armed_since_s) >= ap.auto_disarm_land_s \
                    and self.mode != FlightMode.OFFBOARD:
                self._disarm("auto-disarm after landing")
            elif not self.has_flown and now_s - self._armed_since_s >= ap.auto_disarm_preflight_s:
                self._disarm("auto-disarm: armed on the ground without take-off")

    def _offboard_lost(self, now_s: float, est: Estimate) -> None:
        if self.fw.ardupilot:   # GUIDED stays GUIDED: level, zero climb rate (mode_guided.cpp)
            if not self._guided_timed_out:
                self._guided_timed_out = True
                self._climb.reset()
                self.report(4, "guided: no attitude target for GUID_TIMEOUT, levelling")
            return
        action = self.fw.offboard_loss_action()
        if action == OBL_DISARM:
            self.report(2, "failsafe: offboard lost, COM_OBL_RC_ACT: motors off")
            self._disarm("disarmed by the offboard-loss failsafe")
        elif action == OBL_LAND:
            self.report(3, "failsafe: offboard lost, landing")
            self._set_mode(FlightMode.AUTO_LAND, now_s, est)
        else:
            self.report(3, "failsafe: offboard lost, holding position")
            self._set_mode(FlightMode.AUTO_LOITER, now_s, est)
            self._failsafe_since_s = now_s

    def _auto_reference(self, now_s: float, dt_s: float, est: Estimate) -> tuple[np.ndarray, np.ndarray]:
        ap = self.cfg.autopilot
        vel_ref = np.zeros(3)
        if self.mode == FlightMode.AUTO_TAKEOFF:
            z = self._target_enu_m[2]
            if z < self._takeoff_goal_z_m:
                self._target_enu_m[2] = min(self._takeoff_goal_z_m, z + ap.climb_speed_m_s * dt_s)
                vel_ref[2] = ap.climb_speed_m_s
            elif abs(est.pos_enu_m[2] - self._takeoff_goal_z_m) < 0.1:
                self.report(6, "takeoff complete")
                self.mode = FlightMode.AUTO_LOITER
        elif self.mode == FlightMode.AUTO_LAND:
            floor = self.home_enu_m[2] - 1.0
            self._target_enu_m[2] = max(floor, min(self._target_enu_m[2], est.pos_enu_m[2] + 0.3)
                                        - ap.land_speed_m_s * dt_s)
            vel_ref[2] = -ap.land_speed_m_s
        return self._target_enu_m, vel_ref

    def _offboard_thrusts(self, est: Estimate, size_m: float, dt_s: float) -> np.ndarray:
        sp = self.setpoint
        if self._guided_timed_out:
            mass = self.cascade.params(size_m).mass_kg
            thrust_n = self._climb.thrust_n(0.0, float(est.vel_enu_m_s[2]), est.quat_wxyz, mass, dt_s)
            return self.cascade.attitude(level_quat(est.quat_wxyz), est.quat_wxyz, est.rate_flu_rad_s,
                                         thrust_n, size_m, dt_s)
        if sp.kind == SetpointKind.MOTORS:
            return self.vehicle.command_to_thrust_n(sp.motor_cmd)
        if sp.climb_rate_m_s is not None:
            mass = self.cascade.params(size_m).mass_kg
            thrust_n = self._climb.thrust_n(sp.climb_rate_m_s, float(est.vel_enu_m_s[2]), est.quat_wxyz, mass, dt_s)
        else:
            thrust_n = float(np.clip(sp.thrust_norm, 0.0, 1.0)) * self.thrust_norm_full_scale_n
        if sp.kind == SetpointKind.RATES:
            return self.cascade.rates(sp.rate_flu_rad_s, est.rate_flu_rad_s, thrust_n, size_m, dt_s)
        return self.cascade.attitude(sp.quat_wxyz, est.quat_wxyz, est.rate_flu_rad_s, thrust_n, size_m, dt_s,
                                     sp.rate_flu_rad_s)
