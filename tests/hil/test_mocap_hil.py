"""Motion capture in HIL: the sim serves its truth pose over the Qualisys RT protocol, the service
reads it with qtm-rt and forwards ODOMETRY; the sim autopilot (``--estimate ev``) fuses it with its
own IMU and knows nothing else about where it is."""
from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time

import pytest

from sim.hil import HilRig, RigConfig, toml_dump

from .conftest import REPO_ROOT, to_toml, wait_until

pytestmark = pytest.mark.hil

HOVER = [{"type": "takeoff", "altitude_m": 1.0}, {"type": "hold", "duration_s": 60.0}, {"type": "land"}]


def _mission(tmp_path, name: str, steps: list[dict]) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(toml_dump({"schema_version": 1, "mission_id": name, "steps": steps}))
    return str(path)


def test_that_stopping_the_mocap_mid_flight_degrades_the_autopilot_estimate_and_the_service_lands(tmp_path):
    from onboard.service.flightlog import read_flight_log

    cfg = RigConfig(workdir=tmp_path / "rig", zenoh=False, servo_board="shared-lib",
                    mission=_mission(tmp_path, "hover", HOVER), exit_when_done=True, duration_s=180,
                    sim={"faults": [{"kind": "mocap_dropout", "start_s": 10.0, "duration_s": 1000.0}],
                         "estimate": {"ev": {"no_aid_timeout_s": 3.0}}, "offboard": {"hold_time_s": 2.0}})
    with HilRig(cfg) as rig:
        flying = wait_until(lambda: (s := rig.sim_status())["armed"] and s["mode"] == "OFFBOARD"
                            and s["pos_enu_m"][2] > 0.8 and s, 40, "the hover on the mocap-fed estimate")
        assert flying["estimate"]["aiding"] and flying["estimate"]["local_position_valid"]
        assert flying["t_s"] < 10.0, "the mocap fault started before the vehicle flew"
        # (generous wall-clock bounds: the sim's clock is what the fault follows, and it runs slower
        # than real time on a loaded machine)
        lost = wait_until(lambda: (s := rig.sim_status())["mode"] != "OFFBOARD" and s, 90,
                          "the service to stop streaming when the mocap is lost")
        assert lost["t_s"] >= 10.0, "the vehicle left offboard before the mocap was lost"
        assert lost["mode"] in ("AUTO_LOITER", "AUTO_LAND") and not lost["estimate"]["aiding"]
        invalid = wait_until(lambda: not (s := rig.sim_status())["estimate"]["local_position_valid"] and s, 60,
                             "the autopilot's dead reckoning to time out")
        final = wait_until(lambda: (s := rig.sim_status())["on_ground"] and not s["armed"] and s, 90, "landed")
        rig.service.wait(120)
        status = rig.service_status()
    assert not final["crashed"]
    assert final["mocap"]["frames_untracked"] > 100
    assert invalid["estimate"]["last_vision_age_s"] > 3.0
    mocap = status["mocap"]
    assert mocap["dropouts"] >= 1 and mocap["untracked_frames"] > 100 and mocap["health"] == "lost"
    assert mocap["forwarded"] > 500
    messages = [m["message"] for m in read_flight_log(rig.flight_logs()[-1])["/events"].messages]
    assert any("state estimate lost" in m for m in messages), messages


def test_that_without_vision_arming_and_offboard_are_refused_with_px4s_status_texts(sim_vehicle):
    from onboard.mavlink.config import MavlinkLinkConfig
    from onboard.mavlink.link import CommandRejected, MavlinkLink
    from onboard.mavlink.px4 import FlightMode

    sim = sim_vehicle(estimate="ev")
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        link.wait_connected(10.0)
        with pytest.raises(CommandRejected) as arm:
            link.arm(3.0)
        for _ in range(20):      # a setpoint stream, so that only the missing position can refuse offboard
            link.send_rate_setpoint([0.0, 0.0, 0.0], 0.0)
            time.sleep(0.05)
        with pytest.raises(CommandRejected) as mode:
            link.set_mode(FlightMode.OFFBOARD, 3.0)
        texts = wait_until(lambda: (t := link.autopilot_status().status_texts)
                           and "Switching to Offboard is currently not available" in t and t, 3.0, "the texts")
        assert link.state_estimate() is None          # no vision: no local position is streamed
    assert arm.value.result == mode.value.result == 1   # MAV_RESULT_TEMPORARILY_REJECTED
    assert "Preflight Fail: No valid local position estimate" in texts
    assert "Arming denied: Resolve system health failures first" in texts   # 51 chars: two chunks
    st = sim.status()
    assert not st["armed"] and st["estimate"]["source"] == "ev" and not st["estimate"]["local_position_valid"]


def test_that_without_vision_arducopter_refuses_arming_and_guided_with_its_own_texts(sim_vehicle):
    from onboard.mavlink.ardupilot import CopterMode
    from onboard.mavlink.config import MavlinkLinkConfig
    from onboard.mavlink.link import CommandRejected, MavlinkLink
    from onboard.mavlink.px4 import FlightMode

    sim = sim_vehicle(estimate="ev", extra_args=("--autopilot", "ardupilot-4.5"))
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        link.wait_connected(10.0)
        with pytest.raises(CommandRejected) as mode:      # GUIDED needs a position estimate
            link._command_ok(176, (1, int(CopterMode.GUIDED), 0), 3.0)
        with pytest.raises(CommandRejected) as arm:       # in POSHOLD (the sim's start mode) too
            link.arm(3.0)
        link.set_mode(FlightMode.OFFBOARD, 3.0)           # GUIDED_NOGPS: no position needed, accepted
        texts = wait_until(lambda: (t := link.autopilot_status().status_texts)
                           and "PreArm: Need Position Estimate" in t and t, 3.0, "the texts")
    assert (arm.value.result, mode.value.result) == (4, 2)   # MAV_RESULT_FAILED, MAV_RESULT_DENIED
    assert "Mode change to GUIDED failed: requires position" in texts
    assert not any("Preflight Fail" in t or "Arming denied" in t for t in texts), texts   # no PX4 texts
    assert not sim.status()["armed"]


def test_that_mavsdk_connects_and_reads_telemetry_from_the_sim_waiting_for_vision(sim_vehicle):
    pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from .test_sim_vehicle_mavsdk import first

    sim = sim_vehicle(estimate="ev")

    async def body():
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(sim.gcs_url_mavsdk)
            tel = TelemetryAsync(await m.first_autopilot(timeout_s=10.0))
            q = await first(tel.subscribe_attitude_quaternion())       # the IMU's attitude is there
            battery = await first(tel.subscribe_battery())
            health = await first(tel.subscribe_health())
            return q, battery, health

    q, battery, health = asyncio.run(body())
    assert abs(q.w) == pytest.approx(2 ** -0.5, abs=0.05)               # facing east (ENU yaw 0 = NED 90°)
    assert battery.remaining_percent > 95
    assert not health.is_local_position_ok and not health.is_armable


def test_that_the_mocap_check_reports_the_sim_body_and_fails_on_a_missing_one(sim_vehicle, tmp_path):
    sim = sim_vehicle(estimate="ev")
    port = sim.wait_status(lambda s: s.get("mocap"), 10.0, "the mocap server")["mocap"]["port"]
    results = {}
    for body in ("ringrotor", "nobody"):
        path = tmp_path / f"onboard_{body}.toml"
        path.write_text(to_toml({"schema_version": 1, "mavlink": {"url": sim.onboard_url},
                                 "servo": {"enabled": False}, "log": {"dir": str(tmp_path / "logs")},
                                 "mocap": {"enabled": True, "port": port, "body": body}}))
        proc = subprocess.run([sys.executable, "-m", "onboard.cli", "check", "--config", str(path), "--json"],
                              cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
        report = json.loads(proc.stdout)
        results[body] = {c["name"]: c for c in report["checks"]}["mocap"]
    assert results["ringrotor"]["result"] in ("PASS", "WARN"), results
    assert "'ringrotor' at" in results["ringrotor"]["reason"] and "ringrotor-sim" in results["ringrotor"]["reason"]
    assert results["nobody"]["result"] == "FAIL" and "'nobody' is not defined" in results["nobody"]["reason"]


def test_that_forwarded_mocap_gives_the_sim_autopilot_its_position_and_mocap_ned_frames_are_not_fused(sim_vehicle):
    import math

    import numpy as np
    from pymavlink.dialects.v20 import common as mavlink2

    from onboard.mavlink.config import MavlinkLinkConfig
    from onboard.mavlink.link import MavlinkLink
    from onboard.mocap.config import MocapSection
    from onboard.mocap.forward import MocapForwarder

    start = [1.0, -0.5, 0.0]
    from sim.mocap.ev_params import vision_params

    sim = sim_vehicle({"sim": {"initial_pos_enu_m": start, "initial_yaw_enu_rad": 0.5},
                       "params": vision_params("px4-1.15")},      # EKF2_HGT_REF = 3: vision height
                      estimate="ev", extra_args=("--autopilot", "px4-1.15"))
    port = sim.wait_status(lambda s: s.get("mocap"), 10.0, "the mocap server")["mocap"]["port"]
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        link.wait_connected(10.0)
        time.sleep(0.5)
        assert link.state_estimate() is None
        fwd = MocapForwarder(MocapSection(enabled=True, port=port), link)
        fwd.start()
        try:
            est = wait_until(link.state_estimate, 10.0, "a local position from the autopilot's EV fusion")
            wait_until(lambda: fwd.forwarded > 100, 10.0, "100 forwarded frames")
            est = link.state_estimate()
            assert np.linalg.norm(est.pos_enu_m - start) < 0.01
            yaw = math.atan2(2 * (est.quat_wxyz[0] * est.quat_wxyz[3]), 1 - 2 * est.quat_wxyz[3] ** 2)
            assert abs(yaw - 0.5) < math.radians(1.0)
            link.arm(3.0)
            wait_until(lambda: link.autopilot_status().armed, 5.0, "armed")
            link.disarm(3.0)
            ignored = sim.status()["estimate"]["vision_ignored"]
            for _ in range(10):    # PX4 sends MOCAP_NED odometry to vehicle_mocap_odometry: EKF2 ignores it
                link._send(link._conn.mav.odometry_encode(int(time.monotonic() * 1e6), 14,   # MAV_FRAME_MOCAP_NED (deprecated)
                                                          mavlink2.MAV_FRAME_BODY_FRD, 5.0, 5.0, -5.0, [1, 0, 0, 0],
                                                          *[math.nan] * 6, [math.nan] * 21, [math.nan] * 21))
            st = sim.wait_status(lambda s: s["estimate"]["vision_ignored"] >= ignored + 10, 5.0, "10 ignored")
            stats = fwd.stats()
        finally:
            fwd.close()
    assert stats["timesync"]["synced"] and stats["not_synced"] < 50 and stats["health"] == "ok"
    assert st["estimate"]["aiding"] and st["estimate"]["resets"] == 0
    assert st["estimate"]["vision_latency_ms"]["median"] < 50


def test_that_px4_1_13_with_its_default_aid_mask_does_not_fuse_the_vision(sim_vehicle):
    from onboard.mavlink.config import MavlinkLinkConfig
    from onboard.mavlink.link import MavlinkLink
    from onboard.mocap.config import MocapSection
    from onboard.mocap.forward import MocapForwarder

    sim = sim_vehicle(estimate="ev", extra_args=("--autopilot", "px4-1.13"))   # EKF2_AID_MASK = 1 (GPS)
    port = sim.wait_status(lambda s: s.get("mocap"), 10.0, "the mocap server")["mocap"]["port"]
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        link.wait_connected(10.0)
        fwd = MocapForwarder(MocapSection(enabled=True, port=port), link)
        fwd.start()
        try:
            wait_until(lambda: fwd.forwarded > 50, 10.0, "50 forwarded frames")
            st = sim.wait_status(lambda s: s["estimate"]["vision_off_reason"], 5.0, "the reason")
            assert link.state_estimate() is None
        finally:
            fwd.close()
    assert "EKF2_AID_MASK bit 3" in st["estimate"]["vision_off_reason"]
    assert not st["estimate"]["local_position_valid"] and st["estimate"]["vision_samples"] == 0


# The morph hop flown on the onboard fusion (state_source = "onboard": mocap + the autopilot's
# gyro fused on the onboard computer, onboard/mocap/fusion.py), judged against the sim's truth.
# Bounds: 2x the worst of 3 runs measured by hand on the shared 2-core machine (2026-12-18, load
# 5-6, RINGROTOR_RIG_REALTIME=0, nice 15, the sim at 88-93 % of real time): 22.5 / 16.4 / 11.4 mm
# mean, 95.7 / 88.6 / 92.5 mm max (the max is the touchdown, where the reference ends below the
# floor; the autopilot's estimate in the same runs: 19.5-22.7 mm mean, 92.8-94.7 mm max). The
# first version of the fusion flew it at 221-724 mm mean, 0.62-2.7 m max. With the sim at ~50 %
# of real time both state sources degrade past these bounds (docs/mocap.md).
ONBOARD_HOP_MEAN_M, ONBOARD_HOP_MAX_M = 0.045, 0.19


def test_that_the_onboard_fusion_flies_the_morph_hop_tracking_like_the_autopilot_estimate(tmp_path):
    from sim.bench.state_source import fly_hop    # ringrotor-sim bench state-source flies both sources

    f = fly_hop(tmp_path, "onboard")
    print(f"\n[onboard fusion] morph hop: truth tracking mean {f['tracking_mean_m'] * 1e3:.1f} mm, "
          f"max {f['tracking_max_m'] * 1e3:.1f} mm; sim at {f['sim_speed']:.0%} of real time, truth log covers "
          f"{f['truth_coverage']:.1%} of the flight")
    assert f["mission"] == "completed" and not f["crashed"], f
    fusion = f["fusion"]
    assert fusion["updates"] > 500 and fusion["rejected"] < 10 and not fusion["imu_aided"], fusion
    assert f["truth_coverage"] > 0.97, "the truth log does not cover the flight (sim stalls over 0.1 s)"
    assert f["tracking_mean_m"] < ONBOARD_HOP_MEAN_M and f["tracking_max_m"] < ONBOARD_HOP_MAX_M, f
