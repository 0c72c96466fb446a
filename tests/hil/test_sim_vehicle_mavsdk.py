"""MAVSDK 4.x (ctypes, no mavsdk_server) against the simulated vehicle's ground-station link."""
import asyncio
import time

import pytest

pytestmark = pytest.mark.hil

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402


async def first(gen, timeout_s: float = 5.0):
    async def take():
        async for item in gen:
            return item
    return await asyncio.wait_for(take(), timeout_s)


async def until(gen, predicate, timeout_s: float):
    async def take():
        async for item in gen:
            if predicate(item):
                return item
    return await asyncio.wait_for(take(), timeout_s)


async def with_mavsdk(url, body):
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=10.0)
        return await body(TelemetryAsync(system), ActionAsync(system))


def test_that_mavsdk_reads_telemetry_arms_and_disarms(sim_vehicle):
    sim = sim_vehicle({"sim": {"initial_pos_enu_m": [2.0, 1.0, 0.0]}})

    async def body(tel, act):
        pv = await first(tel.subscribe_position_velocity_ned())
        assert pv.position.north_m == pytest.approx(1.0, abs=0.01)   # ENU y → NED north
        assert pv.position.east_m == pytest.approx(2.0, abs=0.01)
        q = await first(tel.subscribe_attitude_quaternion())
        assert abs(q.w) == pytest.approx(2 ** -0.5, abs=0.02)        # ENU yaw 0 = facing east = NED yaw 90°
        battery = await first(tel.subscribe_battery())
        assert 24.0 < battery.voltage_v < 25.3 and battery.remaining_percent > 95
        health = await until(tel.subscribe_health(), lambda h: h.is_armable, 5.0)
        assert health.is_local_position_ok and health.is_gyrometer_calibration_ok
        await act.arm()
        assert await until(tel.subscribe_armed(), bool, 3.0)
        await act.disarm()
        assert not await until(tel.subscribe_armed(), lambda a: not a, 3.0)

    asyncio.run(with_mavsdk(sim.gcs_url_mavsdk, body))
    assert sim.status()["commands_received"] >= 2


def test_that_mavsdk_kill_stops_the_motors_in_flight(sim_vehicle):
    sim = sim_vehicle({"autopilot": {"takeoff_altitude_m": 1.0}})

    async def body(tel, act):
        await until(tel.subscribe_health(), lambda h: h.is_armable, 5.0)
        await act.arm()
        await act.takeoff()
        await asyncio.to_thread(sim.wait_status, lambda s: s["pos_enu_m"][2] > 0.8, 8.0, "climb to 0.8 m")
        await act.kill()
        out = await until(tel.subscribe_actuator_output_status(), lambda a: max(a.actuator[:4]) == 0.0, 2.0)
        assert out.active == 4
        return time.monotonic()

    asyncio.run(with_mavsdk(sim.gcs_url_mavsdk, body))
    fallen = sim.wait_status(lambda s: s["on_ground"], 3.0, "the fall")
    assert not fallen["armed"] and fallen["kill_count"] == 1
    assert max(fallen["thrusts_n"]) < 0.05 and fallen["mode"] != "AUTO_LAND"   # fell, did not land
