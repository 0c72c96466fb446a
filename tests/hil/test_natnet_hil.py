"""OptiTrack NatNet in HIL: the sim serves its truth pose as Motive does (NatNet 4.1, UDP unicast),
the service reads it with the ``natnet`` client (``[mocap] system = "natnet"``) and forwards
ODOMETRY; the sim autopilot (``--estimate ev``) knows where it is only from that."""
from __future__ import annotations

import pytest

from sim.hil import HilRig, RigConfig, toml_dump

from .conftest import wait_until

pytestmark = pytest.mark.hil

HOP = [{"type": "takeoff", "altitude_m": 1.0}, {"type": "hold", "duration_s": 3.0}, {"type": "land"}]


def test_that_the_service_flies_a_hop_on_natnet_mocap_alone_in_hil(tmp_path):
    mission = tmp_path / "hop.toml"
    mission.write_text(toml_dump({"schema_version": 1, "mission_id": "natnet-hop", "steps": HOP}))
    cfg = RigConfig(workdir=tmp_path / "rig", zenoh=False, servo_board="shared-lib", mission=str(mission),
                    exit_when_done=True, duration_s=150, sim={"mocap": {"protocol": "natnet"}})
    with HilRig(cfg) as rig:
        flying = wait_until(lambda: (s := rig.sim_status())["armed"] and s["mode"] == "OFFBOARD"
                            and s["pos_enu_m"][2] > 0.8 and s, 60, "the hop on the NatNet-fed estimate")
        final = wait_until(lambda: (s := rig.sim_status())["on_ground"] and not s["armed"] and s, 120, "landed")
        rig.service.wait(60)
        status = rig.service_status()
        described = rig.sim.output(20000)
    assert "mocap NatNet 4.1 udp 127.0.0.1:" in described
    assert status["mission"] == "completed"
    assert flying["estimate"]["aiding"] and flying["estimate"]["local_position_valid"]
    assert not final["crashed"] and final["mocap"]["protocol"] == "natnet"
    assert final["mocap"]["clients_accepted"] >= 1 and final["mocap"]["frames_sent"] > 300
    mocap, est = status["mocap"], final["estimate"]
    assert mocap["system"] == "natnet" and "NatNet 4.1" in mocap["server"], mocap
    assert mocap["forwarded"] > 300 and mocap["dropouts"] == 0 and mocap["jumps"] == 0, mocap
    assert est["source"] == "ev" and est["vision_samples"] > 300 and est["resets"] == 0, est
    assert est["pos_err_m"]["rms"] < 0.03, est
