"""The world in the real-time sim vehicle: walls are solid, objects are captured and released."""
import time

import pytest

from onboard.mavlink.config import MavlinkLinkConfig
from onboard.mavlink.link import MavlinkLink
from onboard.mavlink.px4 import FlightMode
from onboard.servo.link import ServoLink, ServoLinkConfig, ServoLinkState
from onboard.servo.protocol import StateFlag
from .test_mavlink_link import HoverController, stream

pytestmark = pytest.mark.hil

MAV_CMD_DO_SET_ACTUATOR = 187
BOX_FOOTPRINT_M = 0.19            # express box, 0.19 x 0.12 x 0.35 m, 0.20 kg
RIM_WIDTH_M = 0.06


def test_that_flying_into_the_wall_is_a_collision_that_stops_the_motors_and_fails_the_run(sim_vehicle):
    sim = sim_vehicle({"sim": {"initial_pos_enu_m": [-0.45, 0.0, 0.0]},
                       "world": {"file": "gap_horizontal", "crash_on_collision": True}})
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        link.wait_connected(10.0)
        ctl = HoverController([0.5, 0.0, 0.35])        # through the wall, below the slot (z 0.7..1.3)
        link.arm(timeout_s=2.0)
        stream(link, ctl, "rates", 0.3)
        link.set_mode(FlightMode.OFFBOARD, timeout_s=2.0)
        deadline = time.monotonic() + 6.0
        while time.monotonic() < deadline and not sim.status()["world"]["collisions"]:
            stream(link, ctl, "rates", 0.2)
        st = sim.wait_status(lambda s: not s["armed"] and s["on_ground"], 3.0, "motors stopped, on the floor")
        w = st["world"]
        assert w["collisions"] >= 1 and w["collision_log"][0]["what"] == "gap slot"
        assert w["min_clearance_m"]["slot"] == 0.0
        hit_x = w["collision_log"][0]["pos_enu_m"][0]
        assert -0.25 < hit_x < -0.2                  # the rim (half size 0.207) meets the wall face at x = -0.02
        assert st["failed"] and st["crashed"] and st["pos_enu_m"][0] < 0.0
        link.wait_for(lambda s: any("collision: gap slot" in t for t in s.status_texts), 2.0, "STATUSTEXT")
    assert sim.process.stop() == 1                   # a failed run exits 1


@pytest.mark.parametrize("board", ["shared-lib", "none"])
def test_that_the_box_is_captured_carried_and_released_in_the_real_time_sim(sim_vehicle, board):
    """With a board the FIRMWARE's loop stalls on the obstruction (size driven over the pty by
    the onboard ServoLink); without one the plant's size model stalls (DO_SET_ACTUATOR)."""
    sim = sim_vehicle({"sim": {"initial_pos_enu_m": [1.0, 0.0, 0.0], "servo_board": board},
                       "world": {"file": "grasp_transport"}, "autopilot": {"takeoff_altitude_m": 0.84}})   # from its feet (z 0.06) to the box COG
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link, SizeDriver(sim, link, board) as drv:
        link.wait_connected(10.0)
        link.arm(timeout_s=2.0)
        link.takeoff(timeout_s=2.0)
        sim.wait_status(lambda s: s["mode"] == "AUTO_LOITER" and s["pos_enu_m"][2] > 0.85, 8.0, "hover around the box")
        st = sim.status()
        # the truth's own mass (1.665 kg; the realistic plant draws it per seed within 3 %)
        m0 = st["mass_kg"]
        assert st["world"]["objects"]["box"]["state"] == "placed" and m0 == pytest.approx(1.665, rel=0.03)
        drv.set_size(0.284)                               # close fully: the box is in the way
        st = sim.wait_status(lambda s: s["world"]["objects"]["box"]["captured"], 5.0, "capture")
        contact = BOX_FOOTPRINT_M + 2 * RIM_WIDTH_M
        # the ring stalls against the box (footprint + 0.12 m); servo lag under load can leave it ~2 mm wider
        assert st["world"]["objects"]["box"]["contact_size_m"] == pytest.approx(contact, abs=3e-3)
        offset_m = st["world"]["objects"]["box"]["pos_enu_m"][2] - st["pos_enu_m"][2]
        time.sleep(0.8)
        st = sim.status()
        assert st["size_m"] == pytest.approx(contact, abs=0.004)   # stalled at the box, not at 0.284
        if drv.servo is not None:                    # the firmware itself reports the stall
            board_state = drv.servo.latest_state().state
            assert board_state.size_um / 1e6 == pytest.approx(contact, abs=0.004)
            assert board_state.target_um == 284000 and not board_state.flags & StateFlag.AT_TARGET
        else:
            assert st["size_target_m"] == pytest.approx(0.284)
        assert st["world"]["payload"] == "box" and st["mass_kg"] == pytest.approx(m0 + 0.2, abs=1e-3)
        box_z = st["world"]["objects"]["box"]["pos_enu_m"][2]
        assert box_z - st["pos_enu_m"][2] == pytest.approx(offset_m, abs=0.005)   # carried along
        assert box_z < 0.9 - 0.02                     # ... down with the vehicle (the autopilot's hold sags)
        assert st["world"]["collisions"] == 0 and not st["failed"]
        drv.set_size(0.414)                               # open: it drops
        st = sim.wait_status(lambda s: s["world"]["objects"]["box"]["state"] == "resting", 5.0, "box on the floor")
        assert st["world"]["objects"]["box"]["pos_enu_m"][2] == pytest.approx(0.35 / 2)
        assert st["world"]["payload"] is None and st["mass_kg"] == pytest.approx(m0, abs=1e-3)
        assert not st["failed"] and st["armed"]
        texts = link.autopilot_status().status_texts
        assert any("box captured" in t for t in texts) and any("box released" in t for t in texts)


class SizeDriver:
    """``set_size(size_m)``: the servo board over its pty (onboard ServoLink), or DO_SET_ACTUATOR."""

    def __init__(self, sim, link, board: str):
        self.sim, self.link, self.board, self.servo = sim, link, board, None

    def __enter__(self) -> "SizeDriver":
        if self.board != "none":
            self.servo = ServoLink(ServoLinkConfig(self.sim.status()["servo_pty"])).start()
            self.servo.wait_for_state(ServoLinkState.CONNECTED, 5.0)
        return self

    def set_size(self, size_m: float) -> None:
        if self.servo is not None:
            self.servo.set_target_size_m(size_m, timeout_s=1.0)
        else:
            value = 2 * (size_m - 0.284) / (0.414 - 0.284) - 1
            assert self.link.command_long(MAV_CMD_DO_SET_ACTUATOR, (value,), timeout_s=2.0) == 0

    def __exit__(self, *exc) -> None:
        if self.servo is not None:
            self.servo.close()
