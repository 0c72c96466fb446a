"""VehicleEndpoint and GroundStation over real loopback Zenoh sessions."""
from __future__ import annotations

import math
import threading
import time

import msgspec
import pytest

from groundstation.cli import main as gs_main
from onboard.comms import GroundStation, NotDelivered, Presence, VehicleEndpoint, free_tcp_port, loopback_config
from onboard.comms.router import RouterProcess
from onboard.errors import LinkTimeout
from onboard.interface import (
    CrossGap, EventKind, Goto, Grasp, Land, Mission, MissionReply, MissionState,
    MissionStatus, Morph, Takeoff, Telemetry, Trajectory, encode,
)

from .conftest import wait_for

GOOD = Mission("good", [Takeoff(1.0), Goto((1.0, 0.0, 1.0)), Land()])


def _raw(mission: Mission, **changes) -> bytes:
    return msgspec.msgpack.encode({**msgspec.to_builtins(mission), **changes})


BAD_MISSIONS = {
    "bad size": (encode(Mission("m", [Morph(0.5)])), "size_m 0.5 m is outside"),
    "narrow gap": (encode(Mission("m", [Takeoff(1.0), CrossGap((1, 0, 1), (1, 0, 0), 0.30, 0.6, 1.0)])),
                   "narrower than S size"),
    "heavy payload": (encode(Mission("m", [Takeoff(1.0), Grasp(
        (1, 0, 1), dimensions_m=(0.19, 0.12, 0.3), mass_kg=1.0, inertia_kg_m2=(0.01,) * 3)])),
                      "exceeds the 0.371 kg"),
    "nan": (encode(Mission("m", [Takeoff(math.nan)])), "not a finite number: altitude_m"),
    "unknown field": (_raw(GOOD, priority="high"), "unknown field `priority`"),
    "schema version": (_raw(GOOD, schema_version=99), "unsupported schema_version 99"),
    "garbage": (b"\xc1\x00\xffnot a mission", "malformed Mission"),
    "oversized": (encode(Mission("m", [Takeoff(1.0), Trajectory([(0.0, 0.0, 1.0)] * 5000, 1.0)])),
                  "exceeds the 65536-byte limit"),
}


def test_that_a_valid_mission_is_accepted_and_reaches_the_handler(vehicles, station_for):
    v = vehicles("v1")
    gs = station_for(v)
    events = []
    gs.subscribe_events("v1", events.append)
    time.sleep(0.1)  # let the subscription reach the vehicle
    reply = gs.send_mission("v1", GOOD, timeout_s=2.0)
    assert reply == MissionReply(True, "good", [], "v1")
    assert v.missions == [GOOD]
    wait_for(lambda: any(e.kind == EventKind.MISSION_ACCEPTED for e in events), what="event")


@pytest.mark.parametrize("case", sorted(BAD_MISSIONS))
def test_that_a_bad_mission_is_rejected_with_its_reason(case, vehicles, station_for):
    v = vehicles("v1")
    gs = station_for(v)
    payload, needle = BAD_MISSIONS[case]
    reply = gs.send_mission_bytes("v1", payload, timeout_s=2.0)
    assert not reply.accepted
    assert any(needle in r for r in reply.reasons), reply.reasons
    assert v.missions == []
    assert gs.send_mission("v1", GOOD, timeout_s=2.0).accepted  # and it keeps serving


def test_that_zero_replies_are_a_not_delivered_error(vehicles, station_for):
    gs = station_for(vehicles("v1"))
    t0 = time.monotonic()
    with pytest.raises(NotDelivered, match="not delivered.*'ghost'"):
        gs.send_mission("ghost", GOOD, timeout_s=3.0)
    assert time.monotonic() - t0 < 2.0  # zero replies come back at once, not at the timeout


def test_that_a_handler_slower_than_the_timeout_is_a_timeout(vehicles, station_for):
    def slow(mission):
        time.sleep(0.8)
        return MissionReply(True, mission.mission_id, [], "v1")

    gs = station_for(vehicles("v1", handler=slow))
    with pytest.raises(LinkTimeout, match="did not answer within 0.3 s"):
        gs.send_mission("v1", GOOD, timeout_s=0.3)


def test_that_a_global_estop_reaches_every_vehicle_and_a_targeted_one_only_its_own(
        vehicles, station_for):
    v1, v2, v3 = vehicles("v1"), vehicles("v2"), vehicles("v3")
    gs = station_for(v1, v2, v3)
    acked, expected = gs.estop_confirmed("v2", timeout_s=3.0)
    assert acked == expected == {"v2"}
    assert v2.estops and not v1.estops and not v3.estops
    acked, expected = gs.estop_confirmed(None, reason="test", timeout_s=3.0)
    assert acked == expected == {"v1", "v2", "v3"}
    for v in (v1, v2, v3):
        assert v.estopped.is_set() and v.estops[-1].reason == "test"


def test_that_an_undecodable_estop_still_stops_the_vehicle(vehicles, station_for):
    v = vehicles("v1")
    gs = station_for(v)
    pub = gs.session.declare_publisher("ringrotor/estop")
    try:
        wait_for(lambda: pub.matching_status.matching, what="matching subscriber")
        pub.put(b"\x00junk")
        assert v.estopped.wait(2.0)
    finally:
        pub.undeclare()


def test_that_the_fleet_shows_two_vehicles_and_sees_one_leave(vehicles, station_for):
    v1, v2 = vehicles("v1"), vehicles("v2")
    gs = station_for(v1, v2)
    changes = []
    fleet = gs.fleet(changes.append)
    wait_for(lambda: fleet.alive() == ["v1", "v2"], what="two vehicles")
    t0 = time.monotonic()
    v2.close()
    wait_for(lambda: fleet.snapshot()["v2"].presence is Presence.LOST, what="v2 lost")
    assert time.monotonic() - t0 < 2.0
    assert fleet.alive() == ["v1"] and gs.vehicles(0.5) == ["v1"]
    assert changes[-1].vehicle_id == "v2" and changes[-1].presence is Presence.LOST


def test_that_telemetry_is_published_at_the_configured_rate(vehicles, station_for):
    clock = [0.0]
    v = vehicles("v1", telemetry_rate_hz=50.0, clock=lambda: clock[0])
    gs = station_for(v)
    got = []
    gs.subscribe_telemetry("v1", got.append)
    time.sleep(0.2)
    published = 0
    for k in range(100):  # one second of a 100 Hz loop
        clock[0] = k * 0.01
        published += v.endpoint.publish_telemetry(Telemetry("v1", clock[0]))
    assert published == 50
    wait_for(lambda: len(got) == 50, what="50 samples")


def test_that_a_mission_goes_through_a_python_router():
    port = free_tcp_port()
    with RouterProcess(port):
        client = loopback_config(None, (port,), mode="client")
        with VehicleEndpoint("vr", client, lambda m: MissionReply(True, m.mission_id, [], "vr"),
                             lambda e: None), GroundStation(client) as gs:
            wait_for(lambda: gs.vehicles(0.5) == ["vr"], what="vehicle via router")
            assert gs.send_mission("vr", GOOD, timeout_s=2.0).accepted


class _FlyingVehicle:
    """Accepts a mission, then runs it on a thread: telemetry at 50 Hz, events at each step."""

    def __init__(self, vehicles, outcome: MissionState):
        self.outcome = outcome
        self.stop = threading.Event()
        self.fake = vehicles("fly", handler=self.on_mission)
        self.ep = self.fake.endpoint
        self.status = MissionStatus()
        self.thread = threading.Thread(target=self._telemetry)
        self.thread.start()

    def on_mission(self, mission):
        threading.Thread(target=self._fly, args=(mission,), daemon=True).start()
        return MissionReply(True, mission.mission_id, [], "fly")

    def _fly(self, mission):
        self.ep.publish_event(EventKind.MISSION_STARTED, mission_id=mission.mission_id)
        for i, step in enumerate(mission.steps):
            self.status = MissionStatus(mission.mission_id, MissionState.RUNNING, i,
                                        type(step).__name__.lower(), i / len(mission.steps))
            time.sleep(0.05)
            self.ep.publish_event(EventKind.STEP_DONE, mission_id=mission.mission_id)
        self.status = MissionStatus(mission.mission_id, self.outcome, len(mission.steps), "", 1.0)
        kind = {MissionState.COMPLETED: EventKind.MISSION_COMPLETED,
                MissionState.FAILED: EventKind.MISSION_FAILED}[self.outcome]
        self.ep.publish_event(kind, "done", mission.mission_id)

    def _telemetry(self):
        while not self.stop.wait(0.02):
            self.ep.publish_telemetry(Telemetry("fly", time.monotonic(), mission=self.status))

    def close(self):
        self.stop.set()
        self.thread.join()


@pytest.mark.parametrize("outcome,code", [(MissionState.COMPLETED, 0), (MissionState.FAILED, 1)])
def test_that_mission_run_follows_to_the_end_with_its_exit_code(outcome, code, vehicles, capsys):
    fly = _FlyingVehicle(vehicles, outcome)
    try:
        rc = gs_main(["mission", "run", "fly", "missions/gap_horizontal.toml",
                      "--zenoh-connect", f"tcp/127.0.0.1:{fly.fake.port}", "--timeout-s", "2",
                      "--finish-timeout-s", "10"])
    finally:
        fly.close()
    assert rc == code
    out = capsys.readouterr().out
    assert ("completed" if code == 0 else "failed") in out


def test_that_cli_rejection_and_unreachable_vehicle_give_exit_codes(vehicles, capsys, tmp_path):
    v = vehicles("v1", validator=lambda m: ["vehicle says no"])
    connect = ["--zenoh-connect", f"tcp/127.0.0.1:{v.port}", "--timeout-s", "1"]
    assert gs_main(["morph", "v1", "0.30", *connect]) == 1
    assert "vehicle says no" in capsys.readouterr().out
    assert gs_main(["abort", "nobody", *connect]) == 2
    assert "not delivered" in capsys.readouterr().err
    port = free_tcp_port()  # nothing listens there
    assert gs_main(["fleet", "--zenoh-connect", f"tcp/127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ringrotor-gs: error: zenoh: cannot open")


def test_that_estop_fleet_and_watch_commands_work_end_to_end(vehicles, capsys, tmp_path):
    v1, v2 = vehicles("v1"), vehicles("v2")
    cfg = tmp_path / "gs.toml"  # a peer: the ground station connects to both vehicles
    cfg.write_text('schema_version = 1\n[zenoh]\nmode = "peer"\nlease_ms = 1000\n')
    common = ["--config", str(cfg), "--timeout-s", "3"]
    for v in (v1, v2):
        common += ["--zenoh-connect", f"tcp/127.0.0.1:{v.port}"]
    assert gs_main(["fleet", *common]) == 0
    out = capsys.readouterr().out
    assert "v1" in out and "v2" in out
    assert gs_main(["estop", *common]) == 0
    assert "acknowledged by: v1, v2" in capsys.readouterr().out
    assert v1.estopped.is_set() and v2.estopped.is_set()
    stop = threading.Event()

    def publish():
        while not stop.wait(0.02):
            v1.endpoint.publish_telemetry(Telemetry("v1", 1.0, size_m=0.3))

    t = threading.Thread(target=publish)
    t.start()
    try:
        assert gs_main(["watch", "v1", "--once", *common]) == 0
        assert gs_main(["watch", "--duration-s", "0.3", *common]) == 0
    finally:
        stop.set()
        t.join()
    out = capsys.readouterr().out
    assert "size (m)" in out and "0.300" in out
