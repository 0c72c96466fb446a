"""What the chosen firmware profile changes in the simulated autopilot's behaviour.

:class:`FirmwareRules` holds the profile, its live parameters and mixer, and answers the flight
logic's firmware-specific questions; every answer reads the parameters at the time of asking,
so a PARAM_SET acts at once:
- offboard-loss timeout: PX4 COM_OF_LOSS_T, ArduPilot GUID_TIMEOUT;
- offboard-loss action (PX4 COM_OBL_RC_ACT): hold (then land after ``offboard.hold_time_s``),
  land, or disarm; ArduPilot stays in GUIDED and levels with a zero climb rate;
- entering offboard: PX4 only with a live setpoint stream; ArduPilot GUIDED needs a position
  estimate, GUIDED_NOGPS does not;
- SET_ATTITUDE_TARGET thrust: ArduPilot reads it as a climb rate unless GUID_OPTIONS bit 3
  (climb = (t - 0.5) · 2 · WPNAV_SPEED_UP above 0.5, (0.5 - t) · 2 · -WPNAV_SPEED_DN below);
- SET_ACTUATOR_CONTROL_TARGET: PX4 1.13 mixes it (unless the pass-through mixer is loaded),
  the others ignore it.
- external vision (for the autopilot's estimator to fuse vision odometry, issue 11 §1):
  :meth:`FirmwareRules.ev_delay_s` (EKF2_EV_DELAY ms, ArduPilot VISO_DELAY_MS) and
  :meth:`FirmwareRules.vision_aiding` (what the parameters let the EKF take from vision:
  EKF2_AID_MASK + EKF2_HGT_MODE on 1.13, EKF2_EV_CTRL + EKF2_HGT_REF from 1.14, VISO_TYPE +
  EK3_SRC1_* on ArduPilot).
"""
from __future__ import annotations

import numpy as np

from onboard.frames import quat_from_yaw, yaw_from_quat
from onboard.mavlink.ardupilot import CopterMode, copter_mode_for, flight_mode_of
from onboard.mavlink.px4 import FlightMode
from sim.plant_types import GRAVITY_M_S2
from sim.autopilot.config import SimVehicleConfig
from sim.autopilot.mixer import AirframeMixer
from sim.autopilot.params import ParamStore
from sim.autopilot.profiles import GUID_OPTIONS_THRUST_AS_THRUST, profile
from sim.truth_vehicle import TruthVehicle

# PX4 COM_OBL_RC_ACT values → what the sim does (it has no RC, no Return and no Altitude mode
# of its own: Position, Altitude, Manual and Hold hold position; Return lands in place).
OBL_HOLD, OBL_LAND, OBL_DISARM = "hold", "land", "disarm"
_OBL_ACTIONS = {0: OBL_HOLD, 1: OBL_HOLD, 2: OBL_HOLD, 3: OBL_LAND, 4: OBL_LAND, 5: OBL_HOLD, 6: OBL_DISARM,
                7: OBL_DISARM}


class FirmwareRules:
    def __init__(self, config: SimVehicleConfig, vehicle: TruthVehicle):
        self.profile = profile(config.autopilot.profile)
        boot = dict(config.params)
        if config.offboard.loss_timeout_s is not None:
            boot.setdefault(self.profile.loss_param, config.offboard.loss_timeout_s)
        self.params = ParamStore(self.profile, boot)
        self.mixer_name = config.autopilot.mixer if self.profile.actuator_control_target else None
        self.mixer = AirframeMixer(vehicle) if self.mixer_name == "airframe" else None
        self.copter_mode: CopterMode | None = None      # ArduPilot: the mode asked for last
        self.ignored_actuator_messages = 0

    @property
    def ardupilot(self) -> bool:
        return self.profile.firmware == "ardupilot"

    def describe(self) -> str:
        text = f"autopilot {self.profile.name}"
        if self.mixer_name is not None:
            text += f" (mixer {self.mixer_name})"
        return text

    # ------------------------------------------------------------------ offboard rules
    @property
    def loss_timeout_s(self) -> float:
        return self.params.get(self.profile.loss_param)

    @property
    def stream_needed_to_enter_offboard(self) -> bool:
        return not self.ardupilot

    def offboard_loss_action(self) -> str:
        return _OBL_ACTIONS.get(self.params.get_int("COM_OBL_RC_ACT"), OBL_HOLD)

    def thrust_is_climb_rate(self) -> bool:
        return self.ardupilot and not self.params.get_int("GUID_OPTIONS") & GUID_OPTIONS_THRUST_AS_THRUST

    def climb_rate_m_s(self, thrust: float) -> float:
        t = min(max(float(thrust), 0.0), 1.0)
        if t >= 0.5:
            return (t - 0.5) * 2.0 * self.params.get("WPNAV_SPEED_UP") / 100.0
        return (0.5 - t) * 2.0 * -abs(self.params.get("WPNAV_SPEED_DN")) / 100.0

    # ------------------------------------------------------------------ external vision
    def ev_delay_s(self) -> float:
        name = "VISO_DELAY_MS" if self.ardupilot else "EKF2_EV_DELAY"
        return self.params.get(name) / 1000.0

    def vision_aiding(self) -> dict[str, bool]:
        """Which parts of a vision odometry message the EKF would fuse, per the parameters:
        {"pos_xy", "pos_z", "vel", "yaw"} → bool; the height *reference* is vision only when
        ``pos_z`` is true here (vision is the height source/reference)."""
        p = self.params
        if self.ardupilot:
            ext, on = 6, p.get_int("VISO_TYPE") != 0
            return {"pos_xy": on and p.get_int("EK3_SRC1_POSXY") == ext, "pos_z": on and p.get_int("EK3_SRC1_POSZ") == ext,
                    "vel": on and (p.get_int("EK3_SRC1_VELXY") == ext or p.get_int("EK3_SRC1_VELZ") == ext),
                    "yaw": on and p.get_int("EK3_SRC1_YAW") == ext}
        if "EKF2_AID_MASK" in p:   # PX4 <= 1.13: bit 3 vision position, 4 vision yaw, 8 vision velocity
            mask = p.get_int("EKF2_AID_MASK")
            return {"pos_xy": bool(mask & 8), "pos_z": bool(mask & 8) and p.get_int("EKF2_HGT_MODE") == 3,
                    "vel": bool(mask & 256), "yaw": bool(mask & 16)}
        ctrl = p.get_int("EKF2_EV_CTRL")   # PX4 >= 1.14: bit 0 hpos, 1 vpos, 2 vel, 3 yaw
        return {"pos_xy": bool(ctrl & 1), "pos_z": bool(ctrl & 2) and p.get_int("EKF2_HGT_REF") == 3,
                "vel": bool(ctrl & 4), "yaw": bool(ctrl & 8)}

    # ------------------------------------------------------------------ modes on the wire
    def custom_mode(self, mode: FlightMode) -> int:
        if not self.ardupilot:
            return mode.custom_mode
        if self.copter_mode is not None and flight_mode_of(self.copter_mode) == mode:
            return int(self.copter_mode)
        return int(copter_mode_for(mode) or CopterMode.STABILIZE)

    def requested_mode(self, main: int, sub: int) -> tuple[FlightMode, CopterMode | None]:
        """DO_SET_MODE param2/param3 → (FlightMode, Copter mode or None on PX4)."""
        if not self.ardupilot:
            return FlightMode.from_main_sub(main, sub), None
        try:
            copter = CopterMode(main)
        except ValueError:
            return FlightMode.UNKNOWN, None
        return flight_mode_of(copter), copter


class ClimbRateController:
    """ArduPilot's altitude-hold style vertical loop for GUIDED attitude targets whose thrust is a
    climb rate: collective thrust from the vertical-velocity error (PI), tilt-compensated."""

    def __init__(self, k_v_1_s: float = 3.0, k_i_1_s2: float = 1.0):
        self.k_v, self.k_i = k_v_1_s, k_i_1_s2
        self.integral_m_s = 0.0

    def reset(self) -> None:
        self.integral_m_s = 0.0

    def thrust_n(self, climb_rate_m_s: float, vel_up_m_s: float, quat_wxyz: np.ndarray, mass_kg: float,
                 dt_s: float) -> float:
        err = climb_rate_m_s - vel_up_m_s
        self.integral_m_s = min(max(self.integral_m_s + err * dt_s, -2.0), 2.0)
        w, x, y, _ = quat_wxyz
        cos_tilt = max(1.0 - 2.0 * (x * x + y * y), 0.5)
        return mass_kg * (GRAVITY_M_S2 + self.k_v * err + self.k_i * self.integral_m_s) / cos_tilt


def level_quat(quat_wxyz: np.ndarray) -> np.ndarray:
    """The attitude with the same yaw and no tilt."""
    return quat_from_yaw(yaw_from_quat(quat_wxyz))
