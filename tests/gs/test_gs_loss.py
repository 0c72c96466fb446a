"""Ground-station loss: the vehicle watches the ``ringrotor/gs/<name>`` liveliness tokens and
calls on_gs_lost / on_gs_back after ``gs_loss_timeout_s`` with no ground station present."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from onboard.comms import GroundStation, GsLink, VehicleEndpoint, free_tcp_port, loopback_config
from onboard.comms.router import RouterProcess
from onboard.interface import MissionReply

from .conftest import wait_for

ROOT = Path(__file__).resolve().parents[2]
TIMEOUT_S = 0.3
LEASE = {"lease_ms": 500, "keep_alive": 5}  # on BOTH sides: a frozen peer is gone in ~0.5 s


def _states(v) -> list[GsLink]:
    return [s.state for s in v.gs_changes]


def _wait_change(v, n: int, what: str, timeout_s: float = 5.0) -> float:
    """Seconds until the vehicle has recorded ``n`` lost/back changes."""
    t0 = time.monotonic()
    wait_for(lambda: len(v.gs_changes) >= n, timeout_s, what)
    return time.monotonic() - t0


@pytest.fixture
def gs_process(tmp_path):
    """Factory: ``gs_process(port)`` -> a ``ringrotor-gs watch`` subprocess connected to port."""
    procs: list[subprocess.Popen] = []

    def start(port: int) -> subprocess.Popen:
        cfg = tmp_path / "gs.toml"
        cfg.write_text(f'schema_version = 1\n[zenoh]\nmode = "client"\nconnect = ["tcp/127.0.0.1:{port}"]\n'
                       f'lease_ms = {LEASE["lease_ms"]}\nkeep_alive = {LEASE["keep_alive"]}\n')
        proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "watch", "--config",
                                 str(cfg), "--duration-s", "60"], cwd=ROOT,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        procs.append(proc)
        return proc

    try:
        yield start
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
            p.wait(10)
            p.stderr.close()


def test_that_a_frozen_then_killed_ground_station_is_lost_and_back_when_one_returns(
        vehicles, gs_process):
    v = vehicles("v1", gs_loss_timeout_s=TIMEOUT_S, config=lambda p: loopback_config(p, **LEASE))
    proc = gs_process(v.port)
    wait_for(lambda: v.endpoint.gs_status().state is GsLink.PRESENT, 15.0, "the GS process")
    assert v.endpoint.gs_status().stations == ("ringrotor-gs",)
    proc.send_signal(signal.SIGSTOP)  # frozen: only the lease can tell
    frozen_s = _wait_change(v, 1, "loss of the frozen GS")
    assert _states(v) == [GsLink.LOST]
    print(f"frozen GS lost after {frozen_s:.3f} s")
    assert frozen_s < LEASE["lease_ms"] / 1000 + TIMEOUT_S + 0.5, frozen_s  # ≲ 1 s
    proc.send_signal(signal.SIGCONT)  # it notices its own lease expired and reconnects
    _wait_change(v, 2, "the GS back after SIGCONT")
    proc.kill()
    killed_s = _wait_change(v, 3, "loss of the killed GS")
    print(f"killed GS lost after {killed_s:.3f} s")
    assert killed_s < TIMEOUT_S + 0.5, killed_s  # the socket closes: no lease to wait for
    with GroundStation(loopback_config(None, (v.port,), **LEASE), name="gs2"):
        _wait_change(v, 4, "a new GS")
    assert _states(v) == [GsLink.LOST, GsLink.PRESENT, GsLink.LOST, GsLink.PRESENT]
    assert v.gs_changes[-1].stations == ("gs2",)
    assert proc.poll() is not None and v.endpoint.counters["gs_lost"] == 2


def test_that_a_router_outage_is_a_gs_loss_and_its_return_brings_the_gs_back():
    port = free_tcp_port()
    changes = []
    client = loopback_config(None, (port,), mode="client", **LEASE)
    router = RouterProcess(port)
    try:
        with VehicleEndpoint("v1", client, lambda m: MissionReply(True, m.mission_id, [], "v1"),
                             lambda e: None, on_gs_lost=changes.append, on_gs_back=changes.append,
                             gs_loss_timeout_s=TIMEOUT_S) as ep, GroundStation(client, name="gs1"):
            wait_for(lambda: ep.gs_status().stations == ("gs1",), what="GS via the router")
            router.close()  # the partition
            wait_for(lambda: len(changes) == 1, what="loss")
            assert changes[0].state is GsLink.LOST and changes[0].router_down
            router = RouterProcess(port)  # both clients reconnect by themselves
            wait_for(lambda: len(changes) == 2, 10.0, "back after the router returned")
            assert changes[1].state is GsLink.PRESENT and changes[1].stations == ("gs1",)
    finally:
        router.close()


def test_that_only_the_last_ground_station_leaving_for_longer_than_the_timeout_is_a_loss(
        vehicles):
    v = vehicles("v1", gs_loss_timeout_s=TIMEOUT_S)
    time.sleep(TIMEOUT_S + 0.2)
    assert v.gs_changes == [] and v.endpoint.gs_status().state is GsLink.NONE_YET  # none seen yet
    cfg = loopback_config(None, (v.port,), mode="client")  # opens at once (a peer waits 0.5 s)
    with GroundStation(cfg, name="gs1"):
        gs2 = GroundStation(cfg, name="gs2")
        try:
            wait_for(lambda: v.endpoint.gs_status().stations == ("gs1", "gs2"), what="two GSs")
        finally:
            gs2.close()
        wait_for(lambda: v.endpoint.gs_status().stations == ("gs1",), what="gs2 gone")
        time.sleep(TIMEOUT_S + 0.2)
        assert v.gs_changes == []  # gs1 is still there
    with GroundStation(cfg, name="gs1"):  # back within the timeout: a blip, not a loss
        time.sleep(TIMEOUT_S / 3)
    assert v.gs_changes == []
    _wait_change(v, 1, "loss after the last GS left")
    status = v.gs_changes[0]
    assert status.state is GsLink.LOST and status.stations == () and not status.router_down
    assert status.absent_s >= TIMEOUT_S
