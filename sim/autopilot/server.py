"""MAVLink protocol of the simulated autopilot: commands and ACKs, offboard setpoints, streams.

One :class:`MavlinkServer` serves every endpoint (onboard 14540, ground station 14550). Frame
conversions go through :mod:`onboard.frames` only: the flight logic works in ENU/FLU, the wire
carries NED/FRD.

The firmware profile (``--autopilot``, :mod:`sim.autopilot.profiles`) sets the HEARTBEAT's
autopilot type and custom modes, AUTOPILOT_VERSION, the parameters (PARAM_* messages,
:mod:`sim.autopilot.params`) and what the offboard inputs do (:mod:`sim.autopilot.firmware`).

Offboard inputs:
- SET_ACTUATOR_CONTROL_TARGET (group 0), px4-1.13 only (the others ignore it, counted as
  ``ignored_actuator_messages``): with ``--mixer passthrough`` controls[0:4] are normalised
  motor commands in [0, 1], thrust t = t_full c² (the airframe's own thrust curve,
  :meth:`sim.truth_vehicle.TruthVehicle.command_to_thrust_n`), the "motors" mode; with the
  airframe mixer they are roll, pitch, yaw in [-1, 1] and thrust in [0, 1] (:mod:`sim.autopilot.mixer`).
- SET_ATTITUDE_TARGET: body rates in FRD (type_mask 128 = ignore attitude) or an attitude, with a
  normalised collective thrust thrust_norm = T / autopilot.thrust_norm_full_scale_n (26 N); on
  ArduPilot a climb rate unless GUID_OPTIONS bit 3, and body rates only all three or none.

Bad input: setpoints with NaN/inf, controls or thrust outside [0, 1] or rates beyond 50 rad/s
are dropped; commands whose needed parameters are NaN/inf/out of range get COMMAND_ACK DENIED,
unknown commands UNSUPPORTED (counted as ``commands_unsupported``). Refused values count as
``rx_rejected``; neither moves the endpoint's peer.
Replies (ACKs, requested messages) go to the sender's address.
"""
from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from onboard.frames import (
    enu_to_ned_vec, flu_to_frd_vec, frd_to_flu_vec, quat_enu_flu_to_ned_frd, quat_ned_frd_to_enu_flu,
    world_to_body_vec, yaw_enu_to_ned_rad, yaw_from_quat,
)
from onboard.mavlink.wire import finite
from onboard.mavlink.px4 import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED, FlightMode, KILL_MAGIC, param_or,
)
from sim.autopilot.autopilot import Autopilot, OffboardSetpoint, Result, SetpointKind
from sim.autopilot.config import STREAMABLE, SimVehicleConfig
from sim.autopilot.endpoint import UdpEndpoint
from sim.autopilot.estimate import Estimate
from sim.autopilot.params import PARAM_MESSAGES
from sim.battery import Battery
from sim.plant_types import PlantState

log = logging.getLogger(__name__)

EARTH_RADIUS_M = 6378137.0
_SENSORS = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink2.MAV_SYS_STATUS_SENSOR_GPS | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink2.MAV_SYS_STATUS_AHRS
            | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY | mavlink2.MAV_SYS_STATUS_PREARM_CHECK)
_ATT_IGNORE = 128
_CONTROL_TOL = 1e-3          # normalised controls/thrust outside [0, 1] by more: rejected
_MAX_RATE_RAD_S = 50.0       # body-rate setpoints beyond this are not a sane controller's
_MIN_INTERVAL_US = 1000.0    # SET_MESSAGE_INTERVAL faster than 1 kHz: DENIED
_MAX_TAKEOFF_M = 100.0       # NAV_TAKEOFF above home: refused beyond this
_THRUST_IGNORE = 64
_COUNTERS = (("sig_forged", "signing_forged_rejected"), ("sig_unsign", "signing_unsigned_rejected"),
             ("sig_unsok", "signing_unsigned_accepted"))


class _Verdict(enum.Enum):
    TAKEN = "taken"          # acted upon (or not ours): the sender becomes the endpoint's peer
    IGNORED = "ignored"      # an unsupported command
    REJECTED = "rejected"    # refused values: counted as rx_rejected


class _BadParams(ValueError):
    """A command parameter the command needs is missing (NaN) or out of range."""


def _required(value: float, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if not (math.isfinite(value) and lo <= value <= hi):
        raise _BadParams(f"{what} = {value!r}")
    return float(value)


@dataclass
class Snapshot:
    """What the streams report, gathered once per physics step."""

    now_s: float
    est: Estimate
    est_valid: bool          # False during an injected estimate dropout (or no local position, --estimate ev)
    truth: PlantState
    battery: Battery
    tilt_rad: float
    thrust_cmd_n: np.ndarray   # the autopilot's motor command (what ACTUATOR_OUTPUT_STATUS reports)
    att_valid: bool | None = None   # attitude/IMU streams without a local position (None: as est_valid)


class _Link:
    def __init__(self, endpoint: UdpEndpoint, rates_hz: dict[str, float]):
        self.endpoint = endpoint
        self.default_rates_hz = dict(rates_hz)
        self.period_s: dict[str, float] = {}
        self.next_due_s: dict[str, float] = {}
        for name, hz in rates_hz.items():
            self.set_rate(name, hz, 0.0)

    def set_rate(self, name: str, hz: float, now_s: float) -> None:
        if hz <= 0:
            self.period_s.pop(name, None)
            self.next_due_s.pop(name, None)
        else:
            self.period_s[name] = 1.0 / hz
            self.next_due_s[name] = now_s


class MavlinkServer:
    def __init__(self, config: SimVehicleConfig, autopilot: Autopilot, endpoints: dict[str, UdpEndpoint],
                 set_size=None):
        """``set_size(normalised -1..1) -> size_m``: DO_SET_ACTUATOR's ring-size hook (None: DENIED)."""
        self.cfg = config
        self.ap = autopilot
        self.sysid = config.mavlink.system_id
        self.compid = config.mavlink.component_id
        rates = {"onboard": config.mavlink.onboard_streams, "gcs": config.mavlink.gcs_streams}
        self.links = {name: _Link(ep, rates.get(name, {})) for name, ep in endpoints.items()}
        self._enc = mavlink2.MAVLink(None, config.mavlink.system_id, config.mavlink.component_id)
        self._next_heartbeat_s = 0.0
        self._thrust_to_command = autopilot.vehicle.thrust_to_command   # the airframe's thrust curve
        self.commands_received = 0
        self.handler_errors = 0
        self.commands_unsupported = 0
        self._set_size = set_size
        self._snap: Snapshot | None = None
        self.on_vision = None          # --estimate ev: called with each fused vision sample (sim/mocap)
        self.clock = None              # the autopilot's boot clock for TIMESYNC (None: sim time)
        self.vision_ignored = 0

    # ------------------------------------------------------------------ loop
    def step(self, snap: Snapshot) -> None:
        self._snap = snap
        now = snap.now_s
        for link in self.links.values():
            for msg, addr in link.endpoint.poll(now):
                try:
                    verdict = self._dispatch(link, msg, addr, snap)
                except Exception:  # a malformed field must not stop the vehicle
                    self.handler_errors += 1
                    log.exception("error handling %s", msg.get_type())
                    verdict = _Verdict.REJECTED
                if verdict is _Verdict.TAKEN:
                    link.endpoint.accept_peer(addr)
                elif verdict is _Verdict.REJECTED:
                    link.endpoint.stats.rx_rejected += 1
        events, self.ap.events = self.ap.events, []
        for severity, text in events:
            for msg in self._statustexts(severity, text):
                self._broadcast(msg, now)
        # 1 Hz of the autopilot's own clock (wall time, as a flight controller's timer): an
        # overloaded host slows the physics, not the heartbeat a ground station times out on
        hb_now = self.clock() if self.clock is not None else now
        if hb_now >= self._next_heartbeat_s:
            self._next_heartbeat_s = hb_now + 1.0
            self._broadcast(self.heartbeat(), now)
        for link in self.links.values():
            for name, due in link.next_due_s.items():
                if now + 1e-9 >= due:
                    link.next_due_s[name] = max(due + link.period_s[name], now)
                    for msg in self.build(name, snap):
                        link.endpoint.send(msg, now)

    def _statustexts(self, severity: int, text: str) -> list:
        """One STATUSTEXT, or chunks (MAVLink 2 id + chunk_seq) for texts over 50 characters."""
        data = text.encode()[:200]
        if len(data) <= 50:
            return [self._enc.statustext_encode(severity, data)]
        self._statustext_id = getattr(self, "_statustext_id", 0) % 65535 + 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)]
        if len(chunks[-1]) == 50:
            chunks.append(b"")     # a full last chunk: an empty one ends the text
        return [self._enc.statustext_encode(severity, c, self._statustext_id, i) for i, c in enumerate(chunks)]

    def _broadcast(self, msg, now_s: float) -> None:
        for link in self.links.values():
            link.endpoint.send(msg, now_s)

    # -------------------------------------------------------------- incoming
    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        if target_system not in (0, self.sysid):
            return False
        return target_component is None or target_component in (0, self.compid)

    def _dispatch(self, link: _Link, msg, addr, snap: Snapshot) -> "_Verdict":
        """Act on one message. REJECTED: its values were refused; IGNORED: an unsupported
        command. Messages for another system and types the sim does not handle are TAKEN."""
        mtype = msg.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(msg.target_system, msg.target_component):
                return _Verdict.TAKEN
            self.commands_received += 1
            if mtype == "COMMAND_LONG":
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            else:
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
            try:
                if any(math.isinf(v) for v in params):
                    raise _BadParams("infinite parameter")
                result, valid = self._command(link, addr, msg.command, params, snap), True
            except _BadParams as exc:
                log.info("%s: command %d refused: %s", link.endpoint.name, msg.command, exc)
                result, valid = Result.DENIED, False
            verdict = _Verdict.TAKEN if valid else _Verdict.REJECTED
            if result is Result.UNSUPPORTED:
                self.commands_unsupported += 1
                verdict = _Verdict.IGNORED
            ack = self._enc.command_ack_encode(msg.command, int(result), 0, 0, msg.get_srcSystem(),
                                               msg.get_srcComponent())
            link.endpoint.send(ack, snap.now_s, to=addr)   # the ACK goes to the sender
            return verdict
        if mtype in PARAM_MESSAGES:
            if not self._for_us(msg.target_system, msg.target_component):
                return _Verdict.TAKEN
            replies, broadcast = self.ap.params.handle(self._enc, msg)
            for reply in replies:
                if broadcast:
                    self._broadcast(reply, snap.now_s)
                else:
                    link.endpoint.send(reply, snap.now_s, to=addr)
            return _Verdict.TAKEN
        if mtype == "SET_ACTUATOR_CONTROL_TARGET":
            if not self._for_us(msg.target_system) or msg.group_mlx != 0:
                return _Verdict.TAKEN
            fw = self.ap.fw
            if not fw.profile.actuator_control_target:
                fw.ignored_actuator_messages += 1   # PX4 >= 1.14 and ArduPilot have no handler
                return _Verdict.TAKEN
            cmd = msg.controls[:4]
            lo = -1.0 if fw.mixer is not None else 0.0   # roll/pitch/yaw are signed before the mixer
            if not (finite(cmd) and all(lo - _CONTROL_TOL <= c <= 1.0 + _CONTROL_TOL for c in cmd)
                    and cmd[3] >= -_CONTROL_TOL):
                return _Verdict.REJECTED
            motors = fw.mixer.mix(cmd) if fw.mixer is not None else np.clip(np.asarray(cmd, dtype=float), 0, 1)
            self.ap.on_setpoint(OffboardSetpoint(SetpointKind.MOTORS, snap.now_s, motor_cmd=motors))
            return _Verdict.TAKEN
        if mtype == "SET_ATTITUDE_TARGET":
            if not self._for_us(msg.target_system):
                return _Verdict.TAKEN
            return _Verdict.TAKEN if self._attitude_target(msg, snap.now_s) else _Verdict.REJECTED
        if mtype in ("ODOMETRY", "VISION_POSITION_ESTIMATE", "TIMESYNC"):
            return self._ev_message(link, msg, addr, snap.now_s)
        return _Verdict.TAKEN

    def _ev_message(self, link: _Link, msg, addr, now_s: float) -> "_Verdict":
        """External vision into the estimator (sim/mocap/ev_input.py), TIMESYNC answers."""
        from sim.mocap.ev_input import timesync_reply, vision_from_message

        if self.clock is not None:
            now_s = self.clock()
        if msg.get_type() == "TIMESYNC":
            reply = timesync_reply(self._enc, msg, now_s)
            if reply is not None:
                link.endpoint.send(reply, now_s, to=addr)
            return _Verdict.TAKEN
        if self.on_vision is None:
            return _Verdict.TAKEN        # --estimate truth: vision is not used
        sample, why = vision_from_message(msg, now_s)
        if sample is None or not self.on_vision(sample):
            self.vision_ignored += 1
            if why:
                log.debug("vision sample not fused: %s", why)
            return _Verdict.REJECTED if sample is None and "frame_id" not in why else _Verdict.TAKEN
        return _Verdict.TAKEN

    def _attitude_target(self, msg, now_s: float) -> bool:
        mask = msg.type_mask
        rates_frd = np.array([0.0 if mask & (1 << i) else v for i, v in
                              enumerate((msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate))])
        thrust = 0.0 if mask & _THRUST_IGNORE else msg.thrust
        if not (finite(rates_frd.tolist(), thrust) and np.all(np.abs(rates_frd) <= _MAX_RATE_RAD_S)
                and -_CONTROL_TOL <= thrust <= 1.0 + _CONTROL_TOL):
            return False
        rate_flu = frd_to_flu_vec(rates_frd)
        fw = self.ap.fw
        climb = None
        if fw.ardupilot:
            if mask & _THRUST_IGNORE or 0 < mask & 7 < 7:   # GCS_Mavlink.cpp: thrust needed; rates all or none
                return False
            if fw.thrust_is_climb_rate():
                climb = fw.climb_rate_m_s(thrust)
        if mask & _ATT_IGNORE:
            sp = OffboardSetpoint(SetpointKind.RATES, now_s, rate_flu_rad_s=rate_flu, thrust_norm=thrust,
                                  climb_rate_m_s=climb)
        else:
            try:
                q = quat_ned_frd_to_enu_flu(np.asarray(msg.q, dtype=float))
            except ValueError:
                return False
            sp = OffboardSetpoint(SetpointKind.ATTITUDE, now_s, rate_flu_rad_s=rate_flu, quat_wxyz=q,
                                  thrust_norm=thrust, climb_rate_m_s=climb)
        self.ap.on_setpoint(sp)
        return True

    def _command(self, link: _Link, addr, command: int, p: tuple, snap: Snapshot) -> Result:
        """MAV_RESULT of one command; :class:`_BadParams` when a needed parameter is NaN or
        out of range (unused parameters arrive as NaN: never ``int()`` them)."""
        now, est = snap.now_s, snap.est
        if command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            arm = _required(p[0], "param1 (arm)", 0.0, 1.0)
            if arm == 1.0:
                return self.ap.arm(now, est)
            if arm == 0.0:
                return self.ap.disarm(now, force=param_or(p[1], 0.0) == KILL_MAGIC)
            raise _BadParams(f"param1 (arm) = {arm!r}")
        if command == mavlink2.MAV_CMD_DO_SET_MODE:
            base = _required(p[0], "param1 (base mode)", 0.0, 255.0)
            if not int(base) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return Result.UNSUPPORTED
            main = _required(p[1], "param2 (main mode)", 0.0, 255.0)
            mode, copter = self.ap.fw.requested_mode(int(main), int(param_or(p[2], 0)) & 0xFF)
            if copter is not None:
                return self._copter_mode(copter, mode, snap)
            return self.ap.request_mode(mode, now, est)
        if command == mavlink2.MAV_CMD_NAV_TAKEOFF:
            amsl = param_or(p[6], math.nan)
            up = None if math.isnan(amsl) else amsl - self.cfg.sim.origin_alt_m - self.ap.home_enu_m[2]
            if up is not None and up > _MAX_TAKEOFF_M:
                raise _BadParams(f"param7 (altitude) = {amsl!r}")
            return self.ap.takeoff(up if up is None or up > 0.05 else None, now, est)
        if command == mavlink2.MAV_CMD_NAV_LAND:
            return self.ap.land(now, est)
        if command == mavlink2.MAV_CMD_DO_SET_ACTUATOR:
            if self._set_size is None:
                return Result.DENIED   # a servo board owns the size (the onboard side drives it over serial)
            size = self._set_size(_required(p[0], "param1 (size, -1 = S .. 1 = L)", -1.0, 1.0))
            self.ap.report(6, f"size target {size:.3f} m")
            return Result.ACCEPTED
        if command in (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                       mavlink2.MAV_CMD_GET_HOME_POSITION):
            msg_id = {mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                      mavlink2.MAV_CMD_GET_HOME_POSITION: mavlink2.MAVLINK_MSG_ID_HOME_POSITION}.get(command)
            if msg_id is None:
                msg_id = int(_required(p[0], "param1 (message id)", 0, 2 ** 24))
            name = _msg_name(msg_id)
            msgs = self.build(name, snap) if name else []
            for m in msgs:
                link.endpoint.send(m, now, to=addr)
            return Result.ACCEPTED if msgs else Result.DENIED
        if command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = _msg_name(int(_required(p[0], "param1 (message id)", 0, 2 ** 24)))
            interval_us = _required(p[1], "param2 (interval us)")
            if name is None or name not in STREAMABLE:
                return Result.UNSUPPORTED
            if interval_us < 0:
                link.set_rate(name, 0.0, now)
            elif interval_us == 0:
                link.set_rate(name, link.default_rates_hz.get(name, 0.0), now)
            elif interval_us < _MIN_INTERVAL_US:
                raise _BadParams(f"param2 (interval us) = {interval_us!r}")
            else:
                link.set_rate(name, 1e6 / interval_us, now)
            return Result.ACCEPTED
        return Result.UNSUPPORTED

    def _copter_mode(self, copter, mode: FlightMode, snap: Snapshot) -> Result:
        """ArduCopter mode change: GUIDED and LOITER need a position estimate; GUIDED_NOGPS not."""
        from onboard.mavlink.ardupilot import CopterMode

        if mode is FlightMode.UNKNOWN:
            return Result.UNSUPPORTED
        if copter in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.POSHOLD) and not snap.est_valid:
            self.ap.report(4, f"Mode change to {copter.name} failed: requires position")
            return Result.DENIED
        result = self.ap.request_mode(mode, snap.now_s, snap.est)
        if result is Result.ACCEPTED:
            self.ap.fw.copter_mode = copter
            self._next_heartbeat_s = 0.0          # Copter::set_mode sends a HEARTBEAT at once
        return result

    # -------------------------------------------------------------- outgoing
    def heartbeat(self):
        ap = self.ap
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if ap.armed else 0)
        if ap.crashed:
            status = mavlink2.MAV_STATE_EMERGENCY
        elif ap.in_failsafe:
            status = mavlink2.MAV_STATE_CRITICAL
        else:
            status = mavlink2.MAV_STATE_ACTIVE if ap.armed else mavlink2.MAV_STATE_STANDBY
        return self._enc.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, ap.fw.profile.mav_autopilot, base,
                                          ap.fw.custom_mode(ap.mode), status)

    def _geodetic(self, pos_enu_m: np.ndarray) -> tuple[int, int, int]:
        s = self.cfg.sim
        lat = s.origin_lat_deg + math.degrees(pos_enu_m[1] / EARTH_RADIUS_M)
        lon = s.origin_lon_deg + math.degrees(pos_enu_m[0] / (EARTH_RADIUS_M * math.cos(math.radians(s.origin_lat_deg))))
        return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((s.origin_alt_m + pos_enu_m[2]) * 1000))

    def motor_outputs(self, thrust_cmd_n: np.ndarray) -> np.ndarray:
        """Normalised motor outputs in [0, 1] of commanded thrusts (0 at once after a kill)."""
        return self._thrust_to_command(thrust_cmd_n)

    def build(self, name: str, snap: Snapshot) -> list:
        """Messages for one stream (or REQUEST_MESSAGE); [] when there is nothing to send."""
        enc, est = self._enc, snap.est
        t_ms, t_us = int(snap.now_s * 1000), int(snap.now_s * 1e6)
        if name in ("ODOMETRY", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT") and not snap.est_valid:
            return []
        if name in ("ATTITUDE_QUATERNION", "HIGHRES_IMU") and not (snap.est_valid if snap.att_valid is None
                                                                    else snap.att_valid):
            return []
        if name == "LOCAL_POSITION_NED":
            p, v = enu_to_ned_vec(est.pos_enu_m), enu_to_ned_vec(est.vel_enu_m_s)
            return [enc.local_position_ned_encode(t_ms, *p, *v)]
        if name == "ATTITUDE_QUATERNION":
            q, w = quat_enu_flu_to_ned_frd(est.quat_wxyz), flu_to_frd_vec(est.rate_flu_rad_s)
            return [enc.attitude_quaternion_encode(t_ms, *q, *w)]
        if name == "ODOMETRY":
            q = quat_enu_flu_to_ned_frd(est.quat_wxyz)
            v_frd = world_to_body_vec(q, enu_to_ned_vec(est.vel_enu_m_s))
            nan21 = [math.nan] * 21
            return [enc.odometry_encode(int(est.t_s * 1e6), mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD,
                                        *enu_to_ned_vec(est.pos_enu_m), q, *v_frd, *flu_to_frd_vec(est.rate_flu_rad_s),
                                        nan21, nan21, 0, mavlink2.MAV_ESTIMATOR_TYPE_MOCAP, 100)]
        if name == "HIGHRES_IMU":
            acc, gyro = flu_to_frd_vec(est.specific_force_flu_m_s2), flu_to_frd_vec(est.rate_flu_rad_s)
            return [enc.highres_imu_encode(t_us, *acc, *gyro, 0.21, 0.0, 0.42, 1013.25, 0.0,
                                           self.cfg.sim.origin_alt_m + est.pos_enu_m[2], 25.0, 0x1FFF)]
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = self._geodetic(est.pos_enu_m)
            # int16 cm/s on the wire: a diverged estimate must not stop the sim (struct.error)
            v_cm = np.clip(np.round(enu_to_ned_vec(est.vel_enu_m_s) * 100), -32767, 32767).astype(int)
            hdg = int(round(math.degrees(yaw_enu_to_ned_rad(yaw_from_quat(est.quat_wxyz))) % 360 * 100)) % 36000
            rel = int(round((est.pos_enu_m[2] - self.ap.home_enu_m[2]) * 1000))
            return [enc.global_position_int_encode(t_ms, lat, lon, alt, rel, *v_cm, hdg)]
        if name == "HOME_POSITION":
            lat, lon, alt = self._geodetic(self.ap.home_enu_m)
            return [enc.home_position_encode(lat, lon, alt, *enu_to_ned_vec(self.ap.home_enu_m), [1.0, 0, 0, 0],
                                             0.0, 0.0, 0.0, t_us)]
        if name == "SYS_STATUS":
            b = snap.battery
            health = _SENSORS
            if b.depleted:
                health &= ~mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
            if not snap.est_valid:
                health &= ~(mavlink2.MAV_SYS_STATUS_AHRS | mavlink2.MAV_SYS_STATUS_SENSOR_GPS)
            if self.ap.crashed or b.depleted or not snap.est_valid:
                health &= ~mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            return [enc.sys_status_encode(_SENSORS, _SENSORS, health, 200, int(b.voltage_v * 1000),
                                          int(b.current_a * 100), int(round(b.remaining_fraction * 100)),
                                          0, 0, 0, 0, 0, 0)]
        if name == "BATTERY_STATUS":
            b = snap.battery
            rem = b.remaining_fraction
            state = (mavlink2.MAV_BATTERY_CHARGE_STATE_CRITICAL if b.depleted else
                     mavlink2.MAV_BATTERY_CHARGE_STATE_LOW if rem < 0.2 else mavlink2.MAV_BATTERY_CHARGE_STATE_OK)
            cells = [min(int(b.voltage_v * 1000), 65534)] + [65535] * 9
            return [enc.battery_status_encode(0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO,
                                              32767, cells, int(b.current_a * 100), int(b.consumed_mah),
                                              int(b.energy_j / 100), int(round(rem * 100)), 0, state)]
        if name == "EXTENDED_SYS_STATE":
            return [enc.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_UNDEFINED, int(self.ap.landed_state))]
        if name == "ACTUATOR_OUTPUT_STATUS":
            out = [0.0] * 32
            out[:4] = self.motor_outputs(snap.thrust_cmd_n).tolist()
            return [enc.actuator_output_status_encode(t_us, 4, out)]
        if name == "NAMED_VALUE_INT":
            totals = self.counters()
            return [enc.named_value_int_encode(t_ms, label.encode(), totals[key]) for label, key in _COUNTERS]
        if name == "AUTOPILOT_VERSION":
            prof = self.ap.fw.profile
            return [enc.autopilot_version_encode(prof.capabilities, prof.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8,
                                               [0] * 8, 0, 0, 0x52494E47524F5452)]
        return []

    def counters(self) -> dict[str, int]:
        """Totals over all endpoints of the signing counters and the link statistics."""
        totals: dict[str, int] = {}
        for link in self.links.values():
            for key, value in vars(link.endpoint.stats).items():
                totals[key] = totals.get(key, 0) + value
        totals["handler_errors"] = self.handler_errors
        totals["commands_unsupported"] = self.commands_unsupported
        return totals


def _msg_name(msg_id: int) -> str | None:
    cls = mavlink2.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else None
