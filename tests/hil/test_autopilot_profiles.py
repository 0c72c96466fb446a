"""The sim vehicle's firmware profiles (``--autopilot px4-1.13 | px4-1.15 | ardupilot-4.5``) against
real clients and the onboard service: AUTOPILOT_VERSION, the parameter protocol (pymavlink and
MAVSDK), each profile flown in its supported offboard mode, and ``check``/``run`` refusing a mode
the autopilot would ignore, naming what to change."""
from __future__ import annotations

import asyncio
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from onboard.mavlink.firmware import bytewise_to_int, int_to_bytewise

from .conftest import REPO_ROOT, to_toml, wait_until
from .test_service_flight import fly

pytestmark = pytest.mark.hil

# What docs/operations.md documents as each profile's version and defaults.
# check refuses (service [mavlink], words its reason must contain): one mode per profile it would ignore
REFUSALS = {
    "px4-1.13": ({"offboard_mode": "motors", "px4_mixer": "airframe"}, ["roll/pitch/yaw/thrust", 'px4_mixer = "passthrough"']),
    "px4-1.15": ({"offboard_mode": "motors"}, ["PX4 1.15.4 ignores SET_ACTUATOR_CONTROL_TARGET", '"rates"']),
    "ardupilot-4.5": ({"offboard_mode": "rates"}, ["climb rate", "GUID_OPTIONS = 8"]),
}
DOCUMENTED = {
    "px4-1.13": ((1, 13, 3), mavlink2.MAV_AUTOPILOT_PX4,
                 {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "COM_RC_IN_MODE": 3, "EKF2_EV_DELAY": 0.0,
                  "EKF2_AID_MASK": 1, "EKF2_HGT_MODE": 0}),
    "px4-1.15": ((1, 15, 4), mavlink2.MAV_AUTOPILOT_PX4,
                 {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0, "COM_RC_IN_MODE": 3, "EKF2_EV_DELAY": 0.0,
                  "EKF2_EV_CTRL": 15, "EKF2_HGT_REF": 1}),
    "ardupilot-4.5": ((4, 5, 7), mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                      {"GUID_OPTIONS": 0, "GUID_TIMEOUT": 3.0, "EK3_SRC1_POSXY": 3, "EK3_SRC1_VELXY": 3,
                       "EK3_SRC1_POSZ": 1, "EK3_SRC1_VELZ": 3, "EK3_SRC1_YAW": 1, "VISO_TYPE": 0}),
}


def _param_values(conn, bytewise: bool, timeout_s: float = 5.0) -> dict[str, tuple[float, int]]:
    conn.mav.param_request_list_send(1, 1)
    got, count = {}, None
    deadline = time.monotonic() + timeout_s
    while (count is None or len(got) < count) and time.monotonic() < deadline:
        m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m is None:
            continue
        count = m.param_count
        value = m.param_value
        if m.param_type != mavlink2.MAV_PARAM_TYPE_REAL32:
            value = bytewise_to_int(value) if bytewise else int(value)
        got[m.param_id] = (value, m.param_type)
    return got


def _check(cfg: dict, tmp_path) -> tuple[int, dict]:
    import json

    path = tmp_path / "onboard.toml"
    path.write_text(to_toml(cfg))
    proc = subprocess.run([sys.executable, "-m", "onboard.cli", "check", "--config", str(path), "--json"],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    report = json.loads(proc.stdout)
    return proc.returncode, {c["name"]: c for c in report["checks"]}


def _mavsdk_reads(sim, profile: str) -> None:
    """MAVSDK (ground-station link): connects, telemetry, AUTOPILOT_VERSION, one integer parameter."""
    mavsdk = pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio.plugins.info import InfoAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from .test_sim_vehicle_mavsdk import first

    version, _, defaults = DOCUMENTED[profile]
    int_name = "COM_RC_IN_MODE" if profile.startswith("px4") else "GUID_OPTIONS"

    async def body():
        cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        async with mavsdk.Mavsdk(cfg) as m:
            await m.add_any_connection(sim.gcs_url_mavsdk)
            system = await m.first_autopilot(timeout_s=10.0)
            tel, info, param = TelemetryAsync(system), InfoAsync(system), ParamAsync(system)
            pv = await first(tel.subscribe_position_velocity_ned())
            assert pv.position.north_m == pytest.approx(1.0, abs=0.01)   # ENU y → NED north
            assert (await first(tel.subscribe_battery())).remaining_percent > 95
            v = await info.get_version()
            assert (v.flight_sw_major, v.flight_sw_minor, v.flight_sw_patch) == version
            assert await param.get_param_int(int_name) == defaults[int_name]

    asyncio.run(body())


@pytest.mark.parametrize("profile", list(DOCUMENTED))
def test_that_check_refuses_what_each_profile_ignores_and_real_clients_read_its_version_and_parameters(
        profile, sim_vehicle, tmp_path):
    version, autopilot, defaults = DOCUMENTED[profile]
    sim = sim_vehicle({"sim": {"initial_pos_enu_m": [2.0, 1.0, 0.0]}}, extra_args=("--autopilot", profile))
    mavlink, words = REFUSALS[profile]
    rc, checks = _check({"schema_version": 1, "mavlink": {"url": sim.onboard_url, **mavlink},
                         "servo": {"enabled": False}, "control": {"controller": "lqr"},
                         "log": {"dir": str(tmp_path / "logs")}}, tmp_path)
    assert rc == 1 and checks["mavlink"]["result"] == "FAIL", checks["mavlink"]
    for word in words:
        assert word in checks["mavlink"]["reason"], checks["mavlink"]["reason"]
    _mavsdk_reads(sim, profile)
    conn = mavutil.mavlink_connection(sim.onboard_url, source_system=1, source_component=191, dialect="common")
    try:
        hb = conn.wait_heartbeat(timeout=5)
        assert hb is not None and hb.autopilot == autopilot
        conn.mav.command_long_send(1, 1, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0,
                                   mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        av = conn.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=3)
        sw = av.flight_sw_version
        assert (sw >> 24, sw >> 16 & 0xFF, sw >> 8 & 0xFF) == version
        bytewise = bool(av.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
        assert bytewise == profile.startswith("px4")
        assert bool(av.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST) != bytewise
        values = _param_values(conn, bytewise)
        for name, default in defaults.items():
            assert values[name][0] == pytest.approx(default), name
        # set an integer and a float parameter; the autopilot echoes the new values
        int_name, int_value = ("COM_RC_IN_MODE", 4) if bytewise else ("GUID_OPTIONS", 8)
        ptype = values[int_name][1]
        conn.mav.param_set_send(1, 1, int_name.encode(), int_to_bytewise(int_value) if bytewise else float(int_value),
                                ptype)
        echo = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        assert echo.param_id == int_name
        assert (bytewise_to_int(echo.param_value) if bytewise else echo.param_value) == int_value
        float_name = "COM_OF_LOSS_T" if bytewise else "GUID_TIMEOUT"
        conn.mav.param_set_send(1, 1, float_name.encode(), 0.5, mavlink2.MAV_PARAM_TYPE_REAL32)
        echo = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        assert echo.param_id == float_name and echo.param_value == pytest.approx(0.5)
        # a wrong type or an out-of-range value is refused: the current value comes back
        conn.mav.param_set_send(1, 1, float_name.encode(), 99.0, mavlink2.MAV_PARAM_TYPE_REAL32)
        echo = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        assert echo.param_value == pytest.approx(0.5)
        st = sim.wait_status(lambda s: s["autopilot"]["param_sets"]["refused"] >= 1, 3.0, "the refused set")
        assert st["autopilot"]["profile"] == profile
        assert st["autopilot"]["params"][int_name] == int_value
    finally:
        conn.close()


# px4-1.13 in motors mode (pass-through mixer) is what tests/hil/test_service_flight.py flies.
FLIGHTS = {   # profile: (offboard mode, sim config tables)
    "px4-1.15": ("rates", {}),
    "ardupilot-4.5": ("rates", {"params": {"GUID_OPTIONS": 8}}),
}
HOP = 'schema_version = 1\nmission_id = "hop"\n[[steps]]\ntype = "takeoff"\naltitude_m = 0.8\n[[steps]]\ntype = "land"\n'


@pytest.mark.parametrize("profile", list(FLIGHTS))
def test_that_the_service_flies_each_profile_in_its_supported_offboard_mode(profile, sim_vehicle, processes,
                                                                            tmp_path):
    from onboard.service.flightlog import read_flight_log

    mode, tables = FLIGHTS[profile]
    mission = tmp_path / "hop.toml"
    mission.write_text(HOP)
    sim, status, log_path = fly(sim_vehicle, processes, tmp_path, mission=str(mission), offboard_mode=mode,
                                board="shared-lib", sim_tables={"autopilot": {"profile": profile}, **tables},
                                mavlink={} if mode == "motors" else {"px4_mixer": "airframe"},
                                timeout_s=60.0)
    final = sim.status()
    assert status["mission"] == "completed" and not final["crashed"] and not final["armed"]
    assert final["autopilot"]["ignored_actuator_messages"] == 0
    log = read_flight_log(log_path)
    z = log["/state"].array("pos_enu_m")[:, 2]
    assert z.max() > 0.6
    assert {m.get("mode") for m in log["/commands"].messages} == {mode}


def test_that_run_refuses_at_start_what_check_refuses(sim_vehicle, processes, tmp_path):
    sim = sim_vehicle({}, extra_args=("--autopilot", "px4-1.15"))
    cfg = {"schema_version": 1, "mavlink": {"url": sim.onboard_url, "offboard_mode": "motors"},
           "servo": {"enabled": False}, "control": {"controller": "lqr"}, "log": {"dir": str(tmp_path / "logs")}}
    path = tmp_path / "onboard.toml"
    path.write_text(to_toml(cfg))
    svc = processes("onboard", [sys.executable, "-m", "onboard.cli", "run", "--config", str(path),
                                "--autostart", "builtin"])
    wait_until(lambda: not svc.alive(), 30.0, "the service to refuse")
    assert svc.proc.returncode == 2
    assert "refusing offboard_mode 'motors'" in svc.output() and "PX4 1.15.4 ignores" in svc.output()
    st = sim.status()
    assert not st["armed"] and st["commands_received"] <= 2   # version request only; never armed
