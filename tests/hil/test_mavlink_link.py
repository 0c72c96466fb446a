"""The onboard MAVLink link against the simulated vehicle (a separate process, real UDP)."""
import math
import time

import numpy as np
import pytest

from onboard.errors import LinkTimeout
from onboard.mavlink.config import MavlinkLinkConfig
from onboard.mavlink.link import CommandRejected, MavlinkLink, MavlinkLinkState
from onboard.mavlink.px4 import FlightMode, LandedState
from onboard.model import GRAVITY_M_S2, VehicleModel
from onboard.model.allocation import thrust_to_motor_command, wrench_to_thrusts

pytestmark = pytest.mark.hil

START_ENU_M = [1.5, -2.0, 0.0]
START_YAW_ENU_RAD = math.radians(30.0)
FAST_FAILSAFE = {"offboard": {"loss_timeout_s": 0.5, "hold_time_s": 1.0},
                 "autopilot": {"auto_disarm_land_s": 0.5}}


def yaw_of(q):
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def tilt_of(q):
    return 2 * math.acos(min(1.0, math.sqrt(q[0] ** 2 + q[3] ** 2)))


class HoverController:
    """A deliberately simple hover controller for the test (the NMPC comes later)."""

    def __init__(self, target_enu_m, size_m=0.414):
        self.model = VehicleModel.default()
        self.p = self.model.at(size_m)
        self.target = np.asarray(target_enu_m, dtype=float)

    def rates_and_thrust(self, est):
        """(rate_cmd_flu, collective thrust N): position PD → tilt → attitude P."""
        err, vel = self.target - est.pos_enu_m, est.vel_enu_m_s
        acc = 1.2 * err + 1.8 * (-vel)
        acc[:2] = np.clip(acc[:2], -2.0, 2.0)
        yaw = yaw_of(est.quat_wxyz)
        c, s = math.cos(yaw), math.sin(yaw)
        ax_b, ay_b = c * acc[0] + s * acc[1], -s * acc[0] + c * acc[1]
        # tilt of the body in the yaw frame (small angles): q_tilt = q_yaw^-1 ⊗ q
        w, x, y, z = est.quat_wxyz
        hw, hz = math.cos(yaw / 2), math.sin(yaw / 2)
        tx, ty = hw * x + hz * y, hw * y - hz * x
        roll, pitch = 2 * tx, 2 * ty
        rate_cmd = np.array([4.0 * (-ay_b / GRAVITY_M_S2 - roll), 4.0 * (ax_b / GRAVITY_M_S2 - pitch), 0.0])
        thrust = self.p.mass_kg * (GRAVITY_M_S2 + acc[2]) / max(0.7, math.cos(tilt_of(est.quat_wxyz)))
        return rate_cmd, thrust

    def thrust_norm(self, thrust_n):
        return thrust_n / (4 * self.p.thrust_max_n)

    def motor_commands(self, est, rate_cmd, thrust_n):
        j = self.p.inertia_kg_m2
        torque = j @ (10.0 * (rate_cmd - est.rate_flu_rad_s))
        t = wrench_to_thrusts(self.p.allocation, thrust_n, torque, self.p.thrust_min_n, self.p.thrust_max_n).thrusts_n
        return thrust_to_motor_command(t, self.p.k_t_n_per_rpm2, self.model.motor_top_speed_rpm())


def stream(link, ctl, mode, duration_s):
    """100 Hz setpoint stream from the test's own loop (the link never re-sends on its own)."""
    t_end = time.monotonic() + duration_s
    next_t = time.monotonic()
    while time.monotonic() < t_end:
        est = link.state_estimate()
        rate_cmd, thrust = ctl.rates_and_thrust(est)
        if mode == "rates":
            link.send_rate_setpoint(rate_cmd, ctl.thrust_norm(thrust))
        else:
            link.send_motor_commands(ctl.motor_commands(est, rate_cmd, thrust))
        next_t += 0.01
        time.sleep(max(0.0, next_t - time.monotonic()))


def open_link(sim, **kw):
    link = MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url, **kw))
    link.open()
    return link


def fly_to_hover(sim, link, mode, target):
    ctl = HoverController(target)
    link.wait_connected(10.0)
    link.wait_for(lambda s: s.landed_state == LandedState.ON_GROUND, 3.0, "landed state")
    link.arm(timeout_s=2.0)
    stream(link, ctl, mode, 0.3)                       # stream BEFORE switching, as PX4 requires
    link.set_mode(FlightMode.OFFBOARD, timeout_s=2.0)  # keeps streaming: never block the loop on the mode
    stream(link, ctl, mode, 4.5)
    assert link.autopilot_status().mode == FlightMode.OFFBOARD
    return ctl


def test_that_the_link_reports_the_start_position_and_heading_in_enu(sim_vehicle):
    sim = sim_vehicle({"sim": {"initial_pos_enu_m": START_ENU_M, "initial_yaw_enu_rad": START_YAW_ENU_RAD}})
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        link.wait_connected(10.0)
        assert link.state == MavlinkLinkState.CONNECTED
        est = link.state_estimate() or (time.sleep(0.1) or link.state_estimate())
        assert est.source == "odometry"
        np.testing.assert_allclose(est.pos_enu_m, START_ENU_M, atol=0.01)
        assert yaw_of(est.quat_wxyz) == pytest.approx(START_YAW_ENU_RAD, abs=math.radians(2))
        assert time.monotonic() - est.t_rx_s < 0.1
        time.sleep(0.3)
        stats = link.stats()
        assert stats.rx_messages > 50 and stats.lost_messages == 0 and stats.bad_crc == 0
        assert stats.last_heard_age_s < 0.1


def test_that_offboard_is_denied_without_a_setpoint_stream(sim_vehicle):
    sim = sim_vehicle()
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        link.wait_connected(10.0)
        link.arm(timeout_s=2.0)
        link.wait_for(lambda s: s.armed, 2.0, "armed in the heartbeat")
        with pytest.raises(CommandRejected):
            link.set_mode(FlightMode.OFFBOARD, timeout_s=2.0)
        assert sim.status()["mode"] == "POSCTL"
        link.disarm(timeout_s=2.0)
        link.wait_for(lambda s: not s.armed, 2.0, "disarmed in the heartbeat")


def hover_in_offboard(sim, link, mode: str, target) -> None:
    """Fly to ``target`` streaming ``mode`` setpoints; the sim hovers there, level, in OFFBOARD."""
    fly_to_hover(sim, link, mode, target)
    st = sim.status()
    assert st["mode"] == "OFFBOARD" and st["offboard_setpoint"] == mode
    np.testing.assert_allclose(st["pos_enu_m"], target, atol=0.25)
    assert st["tilt_deg"] < 10


def test_that_rate_setpoints_lift_off_and_hover_then_their_loss_makes_the_sim_hold_land_and_disarm(sim_vehicle):
    sim = sim_vehicle(FAST_FAILSAFE)
    target = [0.0, 0.0, 1.0]
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        hover_in_offboard(sim, link, "rates", target)
        # The loop "dies": no more setpoints. Hold (AUTO_LOITER) near where it was, then land, then disarm.
        held = sim.wait_status(lambda s: s["mode"] == "AUTO_LOITER", 2.0, "failsafe hold")
        assert held["pos_enu_m"][2] > 0.7
        sim.wait_status(lambda s: s["mode"] == "AUTO_LAND", 3.0, "failsafe land")
        done = sim.wait_status(lambda s: not s["armed"], 8.0, "disarm after landing")
        assert done["on_ground"] and not done["crashed"]
        link.wait_for(lambda s: not s.armed and s.landed_state == LandedState.ON_GROUND, 2.0, "disarmed, on ground")
        assert any("offboard lost" in t for t in link.autopilot_status().status_texts)


def test_that_motor_commands_lift_off_and_hover(sim_vehicle):
    sim = sim_vehicle(FAST_FAILSAFE)
    target = [0.0, 0.0, 0.8]
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        hover_in_offboard(sim, link, "motors", target)
        link.kill(timeout_s=2.0)
        sim.wait_status(lambda s: not s["armed"] and max(s["motor_outputs"]) == 0.0, 2.0, "motors stopped")


def test_that_a_command_to_a_silent_port_times_out_instead_of_hanging(free_port):
    port = free_port()
    with MavlinkLink(MavlinkLinkConfig(url=f"udpout:127.0.0.1:{port}", command_timeout_s=0.1,
                                       command_retries=2)) as link:
        with pytest.raises(LinkTimeout):
            link.wait_connected(0.2)
        t0 = time.monotonic()
        with pytest.raises(LinkTimeout):
            link.arm()
        assert time.monotonic() - t0 < 1.0
    assert link.state == MavlinkLinkState.CLOSED
