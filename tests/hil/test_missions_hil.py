"""The paper's experiments and the operator's commands end to end: ground station → Zenoh →
onboard service → MAVLink/pty → simulated vehicle with its world (sim/hil_demo.py, sim/hil.py)."""
from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from sim.hil import HilRig, RigConfig
from sim.hil_demo import EXPERIMENTS, run_experiment, sim_speed_note

pytestmark = pytest.mark.hil
BY_KEY = {e[0]: e for e in EXPERIMENTS}


@pytest.mark.simavr
@pytest.mark.parametrize("key", ["gap", "hole"])
def test_that_the_vehicle_crosses_the_paper_gaps_without_touching_them(key, tmp_path):
    _, _, mission, world, start = BY_KEY[key]
    res = run_experiment(key, mission, world, start, tmp_path, plots=False, servo_board="simavr")
    why = sim_speed_note(res)   # a sim behind real time flies another flight: said with any failure
    assert res["exit_code"] == 0, why + res["gs_output"]
    assert res["servo_board"] == "simavr"   # the sim's status file names the board that ran
    assert not res["crashed"] and res["collisions"] == 0, why
    clearance = min(res["min_clearance_m"].values())
    assert clearance > 0.01, (why, res["min_clearance_m"])


@pytest.mark.simavr
def test_that_the_express_box_is_grasped_carried_and_released_with_the_thrusts_rising_and_returning(tmp_path):
    _, _, mission, world, start = BY_KEY["grasp"]
    res = run_experiment("grasp", mission, world, start, tmp_path, plots=False, servo_board="simavr")
    why = sim_speed_note(res)
    assert res["exit_code"] == 0, why + res["gs_output"]
    assert res["servo_board"] == "simavr"   # the sim's status file names the board that ran
    assert not res["crashed"] and res["collisions"] == 0, why
    th = res["thrusts"]
    weight_box_n = 0.20 * 9.81
    assert th["carrying_n"] - th["before_n"] == pytest.approx(weight_box_n, rel=0.15)
    assert th["after_n"] == pytest.approx(th["before_n"], abs=0.15)
    box = res["objects"]["box"]
    # it rests on the floor of the unloading area around (-1.5, 1)
    assert box["state"] == "resting"
    assert np.hypot(box["pos_enu_m"][0] + 1.5, box["pos_enu_m"][1] - 1.0) < 0.4


def test_that_a_bad_mission_is_rejected_by_the_vehicle_with_its_reasons(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('schema_version = 1\nmission_id = "bad"\n[[steps]]\ntype = "takeoff"\naltitude_m = 1.0\n'
                   '[[steps]]\ntype = "cross_gap"\ncentre_enu_m = [2.0, 0.0, 1.0]\nnormal_enu = [1.0, 0.0, 0.0]\n'
                   'width_m = 0.25\nheight_m = 0.5\nspeed_m_s = 1.0\n[[steps]]\ntype = "morph"\nsize_m = 0.5\n')
    with HilRig(RigConfig(workdir=tmp_path / "rig", servo_board="shared-lib")) as rig:
        res = rig.gs("mission", "run", "rr1", str(bad), "--timeout-s", "5")
        st = rig.sim_status()
    assert res.returncode != 0
    text = res.stdout + res.stderr
    assert "step 1" in text and "step 2" in text  # every reason, not just the first
    assert not st["armed"] and st["on_ground"]     # nothing half-applied: it never took off


def test_that_estop_kills_a_flying_vehicle_at_once(tmp_path):
    with HilRig(RigConfig(workdir=tmp_path / "rig", servo_board="shared-lib", autostart="builtin")) as rig:
        deadline = time.monotonic() + 30
        while not (st := rig.sim_status())["armed"] or st["pos_enu_m"][2] < 0.8:
            assert time.monotonic() < deadline, "never took off"
            time.sleep(0.05)
        t0 = time.monotonic()
        res = rig.gs("estop", "--reason", "test", "--timeout-s", "3")
        assert res.returncode == 0, res.stdout + res.stderr
        while rig.sim_status()["armed"]:
            assert time.monotonic() - t0 < 2.0, "the motors were not stopped"
            time.sleep(0.02)
        st = rig.sim_status()
        assert st["kill_count"] >= 1 and max(st["motor_outputs"]) == 0.0


def test_that_one_ground_station_sees_and_commands_two_vehicles(tmp_path):
    from onboard.comms.router import RouterProcess
    from onboard.service.flightlog import read_flight_log
    from sim.hil import free_port

    morph = tmp_path / "morph.toml"
    morph.write_text('schema_version = 1\nmission_id = "m"\n[[steps]]\ntype = "takeoff"\naltitude_m = 0.8\n'
                     '[[steps]]\ntype = "morph"\nsize_m = 0.30\n[[steps]]\ntype = "land"\n')
    # The deployment shape for a fleet: a Zenoh router; vehicles and the ground station connect to it.
    with RouterProcess(free_port(socket.SOCK_STREAM)) as router:
        via = {"zenoh": {"connect": [router.endpoint]}}
        gs = ("--zenoh-connect", router.endpoint)
        with HilRig(RigConfig(workdir=tmp_path / "a", vehicle_id="rr-a", servo_board="shared-lib", service=via)) as a, \
                HilRig(RigConfig(workdir=tmp_path / "b", vehicle_id="rr-b", servo_board="shared-lib",
                                 service=via)) as b:
            fleet = a.gs("fleet", *gs, "--timeout-s", "3")
            assert fleet.returncode == 0 and "rr-a" in fleet.stdout and "rr-b" in fleet.stdout, fleet.stdout
            res = a.gs("mission", "run", "rr-b", str(morph), *gs, "--timeout-s", "5")
            assert res.returncode == 0, res.stdout + res.stderr
            a.stop_service()
            b.stop_service()
    # separate namespaces: only rr-b flew
    z_a = read_flight_log(a.flight_logs()[-1])["/state"].array("pos_enu_m")[:, 2]
    z_b = read_flight_log(b.flight_logs()[-1])["/state"].array("pos_enu_m")[:, 2]
    assert z_b.max() > 0.7 and z_a.max() < 0.05


def test_that_the_mavsdk_safety_link_lands_and_kills_while_the_onboard_service_flies(tmp_path):
    with HilRig(RigConfig(workdir=tmp_path / "rig", servo_board="shared-lib", zenoh=False,
                          autostart="builtin")) as rig:
        url = f"udpin://127.0.0.1:{rig.gcs_port}"
        deadline = time.monotonic() + 30
        while not ((st := rig.sim_status())["armed"] and st["pos_enu_m"][2] > 0.8):
            assert time.monotonic() < deadline, "never took off"
            time.sleep(0.05)
        land = rig.gs("land", "--mavlink", url, "--timeout-s", "5")
        assert land.returncode == 0, land.stdout + land.stderr
        deadline = time.monotonic() + 3
        while rig.sim_status()["mode"] != "AUTO_LAND":
            assert time.monotonic() < deadline, "LAND not taken"
            time.sleep(0.05)
        time.sleep(1.5)
        # the onboard service saw the override and stopped streaming: the autopilot keeps landing
        assert rig.sim_status()["mode"] == "AUTO_LAND"
        kill = rig.gs("kill", "--mavlink", url, "--timeout-s", "5")
        assert kill.returncode == 0, kill.stdout + kill.stderr
        deadline = time.monotonic() + 1.0   # the status file is rewritten every 0.2 s
        while (st := rig.sim_status())["armed"]:
            assert time.monotonic() < deadline, "kill not taken"
            time.sleep(0.05)
        assert st["kill_count"] >= 1
        rig.stop_service()
        events = [e["kind"] for e in rig.service_status()["events"]]
    assert "override" in events


def test_that_flying_into_a_wall_crashes_the_vehicle_and_fails_the_mission_with_the_reason(tmp_path):
    # From the world's start (2 m before the wall), straight into the wall below the slot.
    into_wall = tmp_path / "into_wall.toml"
    into_wall.write_text('schema_version = 1\nmission_id = "into-wall"\n'
                         '[[steps]]\ntype = "takeoff"\naltitude_m = 0.5\n'
                         '[[steps]]\ntype = "goto"\npos_enu_m = [0.5, 0.0, 0.5]\nspeed_m_s = 1.0\n')
    with HilRig(RigConfig(workdir=tmp_path / "rig", world="gap_horizontal", servo_board="shared-lib")) as rig:
        res = rig.gs("mission", "run", "rr1", str(into_wall), "--timeout-s", "30")   # the sim may lag real time
        deadline = time.monotonic() + 10.0      # its status file is written periodically: let it catch up
        while True:
            st = rig.sim_status()
            if (st["crashed"] and not st["armed"]) or time.monotonic() > deadline:
                break
            time.sleep(0.2)
    text = res.stdout + res.stderr
    assert res.returncode == 1, text
    assert "failed (crashed: collision: gap slot (" in text, text   # (ring) or (prop N): pitched, the props lead
    assert st["crashed"] and "collision: gap slot" in st["crash_reason"] and not st["armed"]
    assert st["start_enu_m"][:2] == [-2.0, 0.0]          # the world's [start]
    first = st["world"]["collision_log"][0]
    assert first["what"] == "gap slot" and first["pos_enu_m"][0] < -0.2   # the front edge at the wall
