"""The sim autopilot's firmware rules in-process (no sockets): parameters that change behaviour
(COM_OF_LOSS_T, COM_OBL_RC_ACT, GUID_OPTIONS, GUID_TIMEOUT), the px4-1.13 airframe mixer, the
parameter store's refusals."""
from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.errors import ConfigError
from onboard.mavlink.px4 import FlightMode
from sim.autopilot.autopilot import Autopilot, OffboardSetpoint, SetpointKind
from sim.autopilot.config import config_from_dict
from sim.autopilot.estimate import Estimate
from sim.truth_vehicle import load_truth_vehicle
from sim.autopilot.mixer import AirframeMixer
from sim.autopilot.server import MavlinkServer

MODEL = load_truth_vehicle()   # the airframe the sim's autopilot knows
HOVER = Estimate(0.0, np.array([0.0, 0.0, 1.0]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.zeros(3))


def autopilot(**tables) -> Autopilot:
    return Autopilot(config_from_dict({"schema_version": 1, **tables}), MODEL, [0.0, 0.0, 0.0])


def in_offboard(ap: Autopilot, sp_kind=SetpointKind.RATES) -> float:
    """Armed, in the air, in OFFBOARD with a stream up to t = 1.0 s; returns the last setpoint time."""
    ap.arm(0.0, HOVER)
    for i in range(11):
        ap.on_setpoint(OffboardSetpoint(sp_kind, 0.1 * i, rate_flu_rad_s=np.zeros(3), thrust_norm=0.6))
    ap.update(1.0, 0.002, HOVER, on_ground=False, crashed=False, size_m=0.414, battery_depleted=False)
    ap._update_land_detector(1.0, False)
    assert ap.request_mode(FlightMode.OFFBOARD, 1.0, HOVER).name == "ACCEPTED"
    return 1.0


def step(ap: Autopilot, t: float) -> None:
    ap.update(t, 0.002, HOVER, on_ground=False, crashed=False, size_m=0.414, battery_depleted=False)


@pytest.mark.parametrize("loss_s", [0.3, 2.0])
def test_that_com_of_loss_t_decides_when_the_offboard_failsafe_fires(loss_s):
    ap = autopilot()
    assert ap.params.get("COM_OF_LOSS_T") == 1.0      # the firmware default
    ap.params.set("COM_OF_LOSS_T", loss_s)            # what a PARAM_SET does
    t_last = in_offboard(ap)
    step(ap, t_last + 0.5)
    assert ap.mode is (FlightMode.AUTO_LOITER if loss_s < 0.5 else FlightMode.OFFBOARD)
    step(ap, t_last + 2.1)
    assert ap.mode is FlightMode.AUTO_LOITER


@pytest.mark.parametrize("action,mode,armed", [(0, FlightMode.AUTO_LOITER, True), (4, FlightMode.AUTO_LAND, True),
                                               (7, FlightMode.OFFBOARD, False)])
def test_that_com_obl_rc_act_picks_the_offboard_loss_action(action, mode, armed):
    ap = autopilot(params={"COM_OBL_RC_ACT": action, "COM_OF_LOSS_T": 0.5})
    step(ap, in_offboard(ap) + 0.6)
    assert ap.mode is mode and ap.armed is armed


def _attitude_target(server: MavlinkServer, thrust: float) -> OffboardSetpoint:
    enc = mavlink2.MAVLink(None, 1, 191)
    msg = enc.set_attitude_target_encode(0, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust)
    assert server._attitude_target(msg, 0.0)
    return server.ap.setpoint


def test_that_ardupilot_reads_thrust_as_a_climb_rate_unless_guid_options_bit_3():
    ap = autopilot(autopilot={"profile": "ardupilot-4.5"})
    server = MavlinkServer(ap.cfg, ap, {})
    assert _attitude_target(server, 0.5).climb_rate_m_s == 0.0
    assert _attitude_target(server, 1.0).climb_rate_m_s == pytest.approx(2.5)     # WPNAV_SPEED_UP 250 cm/s
    assert _attitude_target(server, 0.0).climb_rate_m_s == pytest.approx(-1.5)    # WPNAV_SPEED_DN 150 cm/s
    # thrust 0.5 as a climb rate holds height: about the weight, far from half the full thrust
    _attitude_target(server, 0.5)
    thrusts = ap._offboard_thrusts(HOVER, 0.414, 0.002)
    weight_n = MODEL.nominal_mass_properties(0.414)[0] * 9.81
    assert sum(thrusts) == pytest.approx(weight_n, rel=0.05)
    ap.params.set("GUID_OPTIONS", 8)
    sp = _attitude_target(server, 0.5)
    assert sp.climb_rate_m_s is None and sp.thrust_norm == 0.5
    assert sum(ap._offboard_thrusts(HOVER, 0.414, 0.002)) == pytest.approx(0.5 * ap.thrust_norm_full_scale_n, rel=0.01)


def test_that_ardupilot_levels_in_guided_after_guid_timeout_instead_of_leaving_the_mode():
    ap = autopilot(autopilot={"profile": "ardupilot-4.5"})
    t_last = in_offboard(ap)
    step(ap, t_last + 2.9)
    assert not ap._guided_timed_out
    step(ap, t_last + 3.1)
    assert ap.mode is FlightMode.OFFBOARD and ap._guided_timed_out and ap.armed


def test_that_px4_1_13_mixes_per_motor_commands_as_roll_pitch_yaw_thrust():
    mixer = AirframeMixer(MODEL)
    np.testing.assert_allclose(mixer.mix([0.0, 0.0, 0.0, 0.6]), 0.6)
    # four equal motor commands are full roll, pitch and yaw to the airframe mixer
    assert np.ptp(mixer.mix([0.6, 0.6, 0.6, 0.6])) > 0.9
    # positive roll (FRD: right side down) speeds up the rotors on the left (FLU y > 0)
    left = MODEL.motor_positions_m(MODEL.size_max_m)[:, 1] > 0
    out = mixer.mix([0.2, 0.0, 0.0, 0.5])
    assert np.all(out[left] > 0.5) and np.all(out[~left] < 0.5)


def test_that_unknown_or_out_of_range_boot_parameters_are_config_errors():
    with pytest.raises(ConfigError, match="no parameter 'GUID_OPTIONS'"):
        autopilot(params={"GUID_OPTIONS": 8})            # an ArduPilot name on PX4
    with pytest.raises(ConfigError, match="COM_OBL_RC_ACT"):
        autopilot(params={"COM_OBL_RC_ACT": 9})
    with pytest.raises(ConfigError, match="integer"):
        autopilot(params={"COM_RC_IN_MODE": 2.5})


@pytest.mark.parametrize("firmware,version,params,mode,mixer,refused", [
    ("px4", (1, 13, 3), {}, "motors", "passthrough", None),
    ("px4", (1, 13, 3), {}, "motors", "airframe", "px4_mixer"),
    ("px4", (1, 13, 3), {}, "rates", "airframe", None),
    ("px4", (1, 15, 4), {}, "motors", "passthrough", "removed in PX4 1.14"),
    ("px4", (1, 15, 4), {}, "rates", "airframe", None),
    ("ardupilot", (4, 5, 7), {"GUID_OPTIONS": 8}, "motors", "airframe", "no MAVLink motor-command"),
    ("ardupilot", (4, 5, 7), {"GUID_OPTIONS": 1}, "rates", "airframe", "GUID_OPTIONS = 9"),
    ("ardupilot", (4, 5, 7), {"GUID_OPTIONS": 9}, "rates", "airframe", None),
    ("unknown", None, {}, "rates", "airframe", "cannot tell"),
])
def test_that_the_offboard_verdict_follows_the_firmware_matrix(firmware, version, params, mode, mixer, refused):
    from onboard.mavlink.firmware import AutopilotInfo, offboard_verdict

    refusals, _ = offboard_verdict(AutopilotInfo(firmware, version, 0, params), mode, mixer)
    if refused is None:
        assert refusals == []
    else:
        assert len(refusals) == 1 and refused in refusals[0]


@pytest.mark.parametrize("tables,expected,delay_s", [
    ({}, {"pos_xy": False, "pos_z": False, "vel": False, "yaw": False}, 0.0),          # PX4 1.13 default: GPS
    ({"params": {"EKF2_AID_MASK": 24, "EKF2_HGT_MODE": 3, "EKF2_EV_DELAY": 20.0}},
     {"pos_xy": True, "pos_z": True, "vel": False, "yaw": True}, 0.020),
    ({"autopilot": {"profile": "px4-1.15"}}, {"pos_xy": True, "pos_z": False, "vel": True, "yaw": True}, 0.0),
    ({"autopilot": {"profile": "ardupilot-4.5"}, "params": {"VISO_TYPE": 1, "EK3_SRC1_POSXY": 6,
                                                           "EK3_SRC1_POSZ": 6, "EK3_SRC1_YAW": 6}},
     {"pos_xy": True, "pos_z": True, "vel": False, "yaw": True}, 0.010),              # VISO_DELAY_MS 10
])
def test_that_the_vision_parameters_decide_what_the_ekf_would_fuse(tables, expected, delay_s):
    ap = autopilot(**tables)
    assert ap.fw.vision_aiding() == expected
    assert ap.fw.ev_delay_s() == pytest.approx(delay_s)
