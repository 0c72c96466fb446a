"""Loopback Zenoh fixtures: free ports, scouting off, every session closed in teardown."""
from __future__ import annotations

import contextlib
import signal
import threading
import time

import pytest

from onboard.comms import GroundStation, VehicleEndpoint, free_tcp_port, loopback_config
from onboard.interface import MissionReply


class FakeVehicle:
    """A VehicleEndpoint whose handler accepts every valid mission and records e-stops and
    ground-station loss/return. ``config(port)`` makes its ZenohConfig (default: loopback)."""

    def __init__(self, vehicle_id: str, port: int, handler=None, config=None, **kw):
        self.port = port
        self.missions, self.estops, self.gs_changes = [], [], []
        self.estopped = threading.Event()
        kw.setdefault("on_gs_lost", self.gs_changes.append)
        kw.setdefault("on_gs_back", self.gs_changes.append)
        self.endpoint = VehicleEndpoint(vehicle_id, (config or loopback_config)(port),
                                        handler or self.accept, self.on_estop, **kw)

    def accept(self, mission):
        self.missions.append(mission)
        return MissionReply(True, mission.mission_id, [], self.endpoint.vehicle_id)

    def on_estop(self, msg):
        self.estops.append(msg)
        self.estopped.set()

    def close(self):
        self.endpoint.close()


def closing_factory(build):
    """A fixture body: yields ``make(*args)`` = ``build(*args)``, each object closed at teardown."""
    with contextlib.ExitStack() as stack:
        def make(*args, **kw):
            obj = build(*args, **kw)
            stack.callback(obj.close)
            return obj
        yield make


@pytest.fixture
def vehicles():
    """Factory: ``vehicles("v1")`` -> a FakeVehicle listening on a fresh port."""
    yield from closing_factory(lambda vehicle_id, **kw: FakeVehicle(vehicle_id, free_tcp_port(), **kw))


@pytest.fixture
def stations():
    """Factory: ``stations(config, name=None)`` -> a GroundStation, closed in teardown."""
    yield from closing_factory(GroundStation)


@pytest.fixture
def station_for(stations):
    """Factory: ``station_for(v1, v2)`` -> a GroundStation peer connected to those vehicles."""
    def make(*vehicles) -> GroundStation:
        gs = stations(loopback_config(None, tuple(v.port for v in vehicles)))
        wait_for(lambda: set(gs.vehicles(0.5)) >= {v.endpoint.vehicle_id for v in vehicles})
        return gs
    return make


def wait_for(predicate, timeout_s: float = 5.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


@pytest.fixture(autouse=True)
def no_leaked_threads():
    """A test leaves no non-daemon Python thread behind; SIGTERM's handler is restored."""
    before = set(threading.enumerate())
    handler = signal.getsignal(signal.SIGTERM)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, handler)
    deadline = time.monotonic() + 2.0
    while True:
        left = [t for t in threading.enumerate()
                if t not in before and t.is_alive() and not t.daemon]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert not left, f"threads left running: {left}"
