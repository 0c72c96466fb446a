"""Failsafes in HIL: the onboard service, the simulated vehicle and the ground station as real
processes (sim/hil.py). See docs/safety.md for the table of faults and behaviours."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from sim.hil import REPO_ROOT, HilRig, RigConfig, toml_dump

from .conftest import wait_until as _wait

pytestmark = pytest.mark.hil


def _mission(tmp_path, name: str, steps: list[dict]) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(toml_dump({"schema_version": 1, "mission_id": name, "steps": steps}))
    return str(path)


def _flying(st: dict) -> bool:
    return st.get("armed") and st.get("mode") == "OFFBOARD" and st["pos_enu_m"][2] > 0.8


def test_that_a_forced_nmpc_failure_hands_over_to_the_fallback_in_the_same_period(tmp_path):
    from onboard.service.flightlog import read_flight_log

    mission = _mission(tmp_path, "hover-morph", [
        {"type": "takeoff", "altitude_m": 1.0}, {"type": "hold", "duration_s": 4.0},
        {"type": "morph", "size_m": 0.30}, {"type": "hold", "duration_s": 2.0}, {"type": "land"}])
    cfg = RigConfig(workdir=tmp_path / "rig", zenoh=False, servo_board="shared-lib", mission=mission,
                    exit_when_done=True, duration_s=90,
                    service={"faults": {"nmpc_failure_after_s": 4.0, "nmpc_failure_steps": 50}})
    with HilRig(cfg) as rig:
        assert rig.service.wait(120) == 0, rig.service.output()
        final = rig.sim_status()
    assert not final["crashed"] and final["on_ground"]
    log = read_flight_log(rig.flight_logs()[-1])
    solver = log["/solver"].messages
    controllers = [m["controller"] for m in solver]
    first_fb = controllers.index("lqr")
    # the NMPC degraded (shifted previous solution) for a few steps, then the fallback took over
    statuses = [m["status"] for m in solver[first_fb - 5:first_fb]]
    assert statuses[-3:] == ["degraded"] * 3, statuses
    assert all(c == "lqr" for c in controllers[first_fb:])
    # the setpoint stream never paused at the hand-over: the commands of the steps around it
    # (the last NMPC ones, the first LQR ones) follow each other within 3 periods. (A host that
    # deschedules the service elsewhere in the flight is the loop's business, not the hand-over's.)
    t_cmd = log["/commands"].t_s
    t_switch = solver[first_fb]["t_s"]
    k = int(np.searchsorted(t_cmd, t_switch))
    around = t_cmd[max(0, k - 4):k + 5]
    assert around.size >= 8 and np.max(np.diff(around)) < 0.03, np.diff(around)
    events = [m["kind"] for m in log["/events"].messages]
    assert "fault_injected" in events and "fallback" in events


def test_that_killing_the_onboard_service_in_flight_makes_the_autopilot_hold_then_land(tmp_path):
    cfg = RigConfig(workdir=tmp_path / "rig", zenoh=False, servo_board="shared-lib", autostart="builtin",
                    sim={"offboard": {"loss_timeout_s": 0.5, "hold_time_s": 3.0}})
    with HilRig(cfg) as rig:
        _wait(lambda: _flying(rig.sim_status()), 30, "the vehicle to fly in offboard")
        time.sleep(1.0)
        os.killpg(rig.service.proc.pid, signal.SIGKILL)   # a crash: no goodbye, the stream just stops
        t_kill = time.monotonic()
        hold = _wait(lambda: (s := rig.sim_status())["mode"] == "AUTO_LOITER" and s, 3, "the failsafe hold")
        assert time.monotonic() - t_kill < 1.5
        pos_hold = np.array(hold["pos_enu_m"])
        time.sleep(1.5)
        st = rig.sim_status()
        assert st["mode"] == "AUTO_LOITER" and np.linalg.norm(np.array(st["pos_enu_m"]) - pos_hold) < 0.3
        _wait(lambda: rig.sim_status()["mode"] == "AUTO_LAND", 6, "the failsafe landing")
        final = _wait(lambda: (s := rig.sim_status())["on_ground"] and not s["armed"] and s, 25, "landed, disarmed")
        assert not final["crashed"]


def test_that_losing_the_ground_station_mid_mission_finishes_the_segment_then_holds(tmp_path):
    mission = _mission(tmp_path, "long-goto", [
        {"type": "takeoff", "altitude_m": 1.0},
        {"type": "goto", "pos_enu_m": [2.0, 0.0, 1.0], "speed_m_s": 0.4},
        {"type": "goto", "pos_enu_m": [0.0, 0.0, 1.0], "speed_m_s": 0.4},
        {"type": "land"}])
    cfg = RigConfig(workdir=tmp_path / "rig", servo_board="shared-lib",
                    service={"mission": {"gs_loss_timeout_s": 1.0}})
    with HilRig(cfg) as rig:
        gs = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "mission", "run", "rr1", mission,
                               "--zenoh-connect", rig.zenoh_endpoint, "--gs-name", "gs-test"], cwd=REPO_ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            # lose the ground station while the first goto is under way
            _wait(lambda: rig.sim_status()["pos_enu_m"][0] > 0.5, 40, "the first goto to be under way")
            os.killpg(gs.pid, signal.SIGKILL)
        finally:
            gs.wait(10)
        # the segment is finished (the vehicle reaches x = 2) and then it holds there: it neither
        # flies the next goto back nor lands
        _wait(lambda: rig.sim_status()["pos_enu_m"][0] > 1.9, 20, "the segment to be finished")
        time.sleep(6.0)
        st = rig.sim_status()
        assert st["armed"] and not st["on_ground"]
        assert abs(st["pos_enu_m"][0] - 2.0) < 0.15 and abs(st["pos_enu_m"][2] - 1.0) < 0.15
        rig.stop_service()
        status = rig.service_status()
    assert status["mission"] == "aborted"
    assert any(e["kind"] == "gs_lost" for e in status["events"])


HOVER_MISSION = [{"type": "takeoff", "altitude_m": 1.0}, {"type": "hold", "duration_s": 14.0}, {"type": "land"}]


def test_that_a_long_state_estimate_dropout_holds_then_lands_and_is_not_taken_back(tmp_path):
    from onboard.service.flightlog import read_flight_log

    mission = _mission(tmp_path, "hover", HOVER_MISSION)
    cfg = RigConfig(workdir=tmp_path / "rig", zenoh=False, servo_board="shared-lib", mission=mission,
                    exit_when_done=True, duration_s=90,
                    sim={"faults": [{"kind": "estimate_dropout", "start_s": 9.0, "duration_s": 6.0}],
                         # COM_OF_LOSS_T 0.5 s (PX4's default is 1.0 s, the service's own dropout
                         # landing): the autopilot's hold comes first, as this test is about
                         "offboard": {"hold_time_s": 2.0, "loss_timeout_s": 0.5}})
    with HilRig(cfg) as rig:
        _wait(lambda: rig.sim_status()["mode"] == "AUTO_LOITER", 30, "the hold when the estimate is lost")
        _wait(lambda: rig.sim_status()["mode"] == "AUTO_LAND", 5, "the landing")
        final = _wait(lambda: (s := rig.sim_status())["on_ground"] and not s["armed"] and s, 25, "landed")
        time.sleep(3.0)  # the estimate returns at 15 s: the vehicle stays on the ground
        after = rig.sim_status()
        rig.service.wait(30)
    assert not final["crashed"] and after["on_ground"] and not after["armed"]
    kinds = [m["message"] for m in read_flight_log(rig.flight_logs()[-1])["/events"].messages]
    assert any("state estimate lost for" in k for k in kinds), kinds


def test_that_low_battery_makes_the_vehicle_land(tmp_path):
    mission = _mission(tmp_path, "hover", HOVER_MISSION)
    cfg = RigConfig(workdir=tmp_path / "rig", zenoh=False, servo_board="shared-lib", mission=mission,
                    exit_when_done=True, duration_s=90,
                    service={"mission": {"low_battery_frac": 0.95}})   # ~6 s of hover uses 5 %
    with HilRig(cfg) as rig:
        t0 = time.monotonic()
        _wait(lambda: _flying(rig.sim_status()), 30, "the take-off")
        final = _wait(lambda: (s := rig.sim_status())["on_ground"] and not s["armed"] and s, 40, "the landing")
        flown_s = time.monotonic() - t0
        rig.service.wait(30)
        status = rig.service_status()
    assert not final["crashed"]
    assert flown_s < 25  # well before the 14 s hold had ended
    assert any("low battery" in e["message"] for e in status["events"])


def test_that_a_motor_losing_30_percent_is_reported_and_the_flight_goes_on(tmp_path):
    from onboard.service.flightlog import read_flight_log

    mission = _mission(tmp_path, "hover", HOVER_MISSION)
    cfg = RigConfig(workdir=tmp_path / "rig", zenoh=False, servo_board="shared-lib", mission=mission,
                    exit_when_done=True, duration_s=90,
                    sim={"faults": [{"kind": "motor_loss", "start_s": 9.0, "motor_index": 2,
                                     "thrust_lost_fraction": 0.3}]})
    with HilRig(cfg) as rig:
        assert rig.service.wait(90) == 0, rig.service.output()   # mission completed
        final = rig.sim_status()
    assert not final["crashed"] and final["on_ground"]
    log = read_flight_log(rig.flight_logs()[-1])
    reports = [m for m in log["/events"].messages if m["kind"] == "motor_degraded"]
    assert len(reports) == 1 and reports[0]["data"]["motor"] == 3, reports
    assert 0.2 < reports[0]["data"]["deficit_frac"] < 0.4
    # it held its position through the fault: the sim's TRUE position against the reference
    from sim.truth_log import tracking_error_m

    t = log["/reference"].t_s
    err = tracking_error_m(rig.truth(), t, log["/reference"].array("pos_enu_m"))
    t_fault = reports[0]["t_s"]
    window = (t > t_fault - 2) & (t < t_fault + 4)
    # The truth recording is NaN across a sim stall > 0.1 s (sim/truth_log.py): judge the rows it covers,
    # and require it to cover nearly all of the window.
    judged = err[window][np.isfinite(err[window])]
    assert window.sum() > 500 and judged.size > 0.9 * window.sum(), (window.sum(), judged.size)
    print(f"\n[motor loss] truth tracking error around the fault: max {np.max(judged) * 1e3:.1f} mm "
          f"({judged.size} of {window.sum()} steps judged)")
    assert np.max(judged) < 0.2


def test_that_the_service_flies_signed_and_never_logs_the_signing_key(tmp_path):
    import secrets

    key = secrets.token_hex(32)
    key_file = tmp_path / "mavlink.key"
    key_file.write_text(key + "\n")
    key_file.chmod(0o600)
    mission = _mission(tmp_path, "hop", [{"type": "takeoff", "altitude_m": 0.6}, {"type": "land"}])
    cfg = RigConfig(workdir=tmp_path / "rig", zenoh=False, servo_board="shared-lib", mission=mission,
                    exit_when_done=True, duration_s=60, sim={"signing": {"enabled": True, "key_hex": key}},
                    service={"mavlink": {"signing_key_file": str(key_file)}})
    with HilRig(cfg) as rig:
        assert rig.service.wait(60) == 0, rig.service.output()   # flew signed: every command got through
        st = rig.sim_status()
        out = rig.service.output(10**7) + rig.sim.output(10**7)
    assert st["counters"]["signing_unsigned_rejected"] == 0 and not st["crashed"]
    assert key not in out and key.upper() not in out
