"""MAVLink 2 signing between the onboard link and the sim: unsigned and forged messages are
dropped and counted (a forged kill does NOT stop the motors); correctly signed ones work."""
import os
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from onboard.mavlink.config import MavlinkLinkConfig
from onboard.mavlink.link import MavlinkLink
from onboard.mavlink.px4 import KILL_MAGIC

pytestmark = pytest.mark.hil

KEY = bytes(range(32))
WRONG_KEY = bytes(reversed(range(32)))


def send_raw(port: int, sysid: int, compid: int, command: int, params, key: bytes | None = None):
    """A separate MAVLink sender (its own socket), optionally signing with ``key``."""
    import socket

    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    p = list(params) + [float("nan")] * (7 - len(params))
    msg = mav.command_long_encode(1, 1, command, 0, *p)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(3):
            s.sendto(msg.pack(mav), ("127.0.0.1", port))
            mav.seq = (mav.seq + 1) % 256
            time.sleep(0.02)


def test_that_signing_drops_and_counts_unsigned_and_forged_messages_and_signed_ones_work(sim_vehicle):
    sim = sim_vehicle({"signing": {"enabled": True, "key_hex": KEY.hex()}})
    log_text = lambda: sim.process.output()  # noqa: E731
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url, signing_key_hex=KEY.hex())) as link:
        link.wait_connected(10.0)
        link.arm(timeout_s=2.0)                                  # signed: works
        sim.wait_status(lambda s: s["armed"] and max(s["motor_outputs"]) > 0, 2.0, "armed, motors idling")
        port = sim.bind_port("onboard")

        send_raw(port, 1, 191, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [0, KILL_MAGIC], key=WRONG_KEY)
        send_raw(port, 7, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [0, KILL_MAGIC])          # unsigned, not allowed
        send_raw(port, 245, 190, mavlink2.MAV_CMD_NAV_TAKEOFF, [])                            # unsigned, kind not allowed
        st = sim.wait_status(lambda s: s["counters"]["signing_forged_rejected"] >= 3
                             and s["counters"]["signing_unsigned_rejected"] >= 6, 3.0, "rejection counters")
        assert st["armed"] and st["kill_count"] == 0 and max(st["motor_outputs"]) > 0   # forged kill ignored
        assert st["mode"] == "POSCTL"
        time.sleep(1.2)   # the counters also reach the link as NAMED_VALUE_INT
        assert link.stats().named_values.get("sig_forged", 0) >= 3

        link.kill(timeout_s=2.0)                                 # signed kill: works
        sim.wait_status(lambda s: not s["armed"] and s["kill_count"] == 1, 2.0, "signed kill")
        assert link.stats().signing_rejected == 0
    assert KEY.hex() not in log_text()


def test_that_the_unsigned_policy_lets_the_ground_station_kill(sim_vehicle):
    sim = sim_vehicle({"signing": {"enabled": True, "key_hex": KEY.hex(),
                                   "allow_unsigned": [{"sysid": 245, "allow": ["kill"]}]}})
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url, signing_key_hex=KEY.hex())) as link:
        link.wait_connected(10.0)
        link.arm(timeout_s=2.0)
        sim.wait_status(lambda s: s["armed"], 2.0, "armed")
        send_raw(sim.bind_port("gcs"), 245, 190, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, [0, KILL_MAGIC])
        st = sim.wait_status(lambda s: not s["armed"], 2.0, "unsigned kill from sysid 245")
        assert st["kill_count"] >= 1 and st["counters"]["signing_unsigned_accepted"] >= 1


def test_that_a_link_with_the_wrong_key_never_connects(sim_vehicle):
    sim = sim_vehicle({"signing": {"enabled": True, "key_hex": KEY.hex()}})
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url, signing_key_hex=os.urandom(32).hex())) as link:
        with pytest.raises(Exception):
            link.wait_connected(1.5)
        assert link.stats().signing_bad_signature > 10
