"""``natnet`` (a real NatNet client) behind the onboard NatNet source, against the simulator's
NatNet server (written from the protocol, not from the client), unicast over real UDP on 127.0.0.1."""
from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from onboard.frames import MocapAlignment, quat_multiply
from onboard.mocap.config import MocapSection
from onboard.mocap.monitor import MocapHealth, MocapMonitor
from onboard.mocap.natnet import NatNetSource, pose_from_natnet
from onboard.mocap.source import MocapState, open_source
from sim.mocap.config import MocapServerCfg
from sim.mocap.natnet_server import NatNetServer
from tests.mocap.servers import ServerThread, truth

S = math.sqrt(0.5)
Y_UP_LAB_TO_ENU = [S, S, 0.0, 0.0]      # Motive's default: lab x east, y up, z south (docs/mocap.md)
Y_UP_FLU_TO_BODY = [S, -S, 0.0, 0.0]    # a body defined in that frame with the vehicle's nose on lab x
LAB_ORIGIN = [1.0, -2.0, 0.0]


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return bool(predicate())


def _source_cfg(port: int, **extra) -> MocapSection:
    base = dict(enabled=True, system="natnet", host="127.0.0.1", local_host="127.0.0.1", port=port,
                lab_to_enu_wxyz=Y_UP_LAB_TO_ENU, lab_origin_enu_m=LAB_ORIGIN, flu_to_body_wxyz=Y_UP_FLU_TO_BODY,
                rate_hz=100.0, connect_timeout_s=1.0)
    return MocapSection(**{**base, **extra})


def _server_cfg(**extra) -> MocapServerCfg:
    return MocapServerCfg(protocol="natnet", lab_to_enu_wxyz=Y_UP_LAB_TO_ENU, lab_origin_enu_m=LAB_ORIGIN,
                          flu_to_body_wxyz=Y_UP_FLU_TO_BODY, **extra)


def test_that_a_y_up_motive_pose_lands_in_enu_with_the_documented_alignment():
    align = MocapAlignment(Y_UP_LAB_TO_ENU, [0, 0, 0], Y_UP_FLU_TO_BODY)
    # Motive (Y up): 1 m along lab x (east), 2 m up, 3 m along lab z (south); the body as defined
    pos, quat = pose_from_natnet((1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0), align)
    np.testing.assert_allclose(pos, [1.0, -3.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(np.abs(quat), [1, 0, 0, 0], atol=1e-12)      # level, nose east
    # yawed 90° left: Motive rotates the body +90° about its up axis (lab y) → nose north
    pos, quat = pose_from_natnet((0, 0, 0), (0.0, S, 0.0, S), align)
    np.testing.assert_allclose(quat * np.sign(quat[0]), [S, 0, 0, S], atol=1e-12)
    assert pose_from_natnet((0, 0, 0), (0, 0, 0, 0), align) is None           # not a rotation


@pytest.mark.parametrize("version", ["3.0", "4.1"])
def test_that_natnet_frames_arrive_at_the_rate_and_latency_with_the_pose_in_enu_when_motive_streams_y_up(version):
    latency_s = 0.02
    with ServerThread(_server_cfg(rate_hz=100.0, natnet_version=version, latency_s=latency_s),
                      lambda t: (*truth(t), True, False), NatNetServer) as srv:
        samples, src = [], open_source(_source_cfg(srv.server.port))
        assert isinstance(src, NatNetSource)
        src.start(samples.append)
        try:
            assert _wait(lambda: len(samples) >= 5, 3.0), src.stats()
            first = len(samples)
            time.sleep(1.0)
            rate = len(samples) - first
            stats = src.stats()
        finally:
            src.close()
        server = srv.server.status()
    assert stats["state"] == "streaming" and stats["connects"] == 1 and stats["body_id"] == 1, stats
    assert f"NatNet {version}" in stats["server"]
    assert 80 <= rate <= 110, rate
    numbers = [s.frame_number for s in samples]
    assert all(b - a == 1 for a, b in zip(numbers, numbers[1:]))
    for s in samples:
        assert s.tracked
        pos, quat = truth(s.t_mocap_s)
        assert np.linalg.norm(s.pos_enu_m - pos) < 0.002, (s.pos_enu_m, pos)
        err = quat_multiply(quat * np.array([1, -1, -1, -1]), s.quat_wxyz)
        assert 2 * np.degrees(np.arccos(min(1.0, abs(err[0])))) < 0.5
    assert server["clients_dropped"] == 1          # the source said NAT_DISCONNECT when it closed
    delays = sorted(s.t_rx_s - (srv.t0 + s.t_mocap_s) for s in samples)   # capture → arrival
    print(f"\nNatNet {version}: {rate} frames/s, capture → arrival min {delays[0] * 1e3:.1f} ms, median {delays[len(delays) // 2] * 1e3:.1f} ms")
    assert latency_s - 0.001 < delays[0] and delays[len(delays) // 2] < latency_s + 0.03, delays[::20]


def test_that_a_dropout_and_a_frozen_natnet_stream_are_detected_and_counted():
    def pose(t):
        return (*truth(t), not (0.4 <= t < 0.6), 1.0 <= t < 1.2)

    with ServerThread(_server_cfg(rate_hz=100.0), pose, NatNetServer) as srv:
        cfg = _source_cfg(srv.server.port)
        monitor, health, untracked = MocapMonitor(cfg), set(), []

        def on_sample(s):
            monitor.check(s)
            health.add(monitor.health(s.t_rx_s))
            if not s.tracked:
                untracked.append(s)

        src = NatNetSource(cfg)
        src.start(on_sample)
        try:
            time.sleep(1.5)
        finally:
            src.close()
    c = monitor.counters
    assert c.dropouts == 1 and 15 <= c.untracked_frames <= 25, c
    assert c.freezes == 1 and c.frozen_frames >= 10, c
    assert c.jumps == 0, c
    assert {MocapHealth.OK, MocapHealth.LOST, MocapHealth.FROZEN} <= health
    assert all(s.pos_enu_m is None for s in untracked)


def test_that_connecting_where_no_natnet_server_listens_times_out_with_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]        # free again once closed: nothing answers there
    src = NatNetSource(_source_cfg(port, connect_timeout_s=0.5, reconnect_period_s=0.2))
    src.start(lambda s: None)
    try:
        assert _wait(lambda: src.error is not None, 2.0)
        assert src.state is MocapState.CONNECTING and src.connects == 0
        assert f"no NatNet server answered at 127.0.0.1:{port} within 0.5 s" in src.error, src.error
    finally:
        t0 = time.monotonic()
        src.close()
        assert time.monotonic() - t0 < 1.0          # the connect attempt stops at once


def test_that_an_unknown_rigid_body_is_an_error_naming_the_bodies_motive_has():
    with ServerThread(_server_cfg(body_name="other"), lambda t: (*truth(t), True, False), NatNetServer) as srv:
        src = NatNetSource(_source_cfg(srv.server.port, body="ringrotor"))
        src.start(lambda s: None)
        try:
            assert _wait(lambda: src.state is MocapState.ERROR, 3.0), src.stats()
            assert "'ringrotor'" in src.error and "other" in src.error
        finally:
            src.close()


def test_that_the_mocap_check_passes_on_the_natnet_body_and_names_motive():
    from types import SimpleNamespace

    from onboard.mocap.check import check_mocap
    from onboard.service.check import Verdict

    with ServerThread(_server_cfg(rate_hz=100.0), lambda t: (*truth(t), True, False), NatNetServer) as srv:
        cfg = _source_cfg(srv.server.port, lost_after_s=0.5)
        verdict, text = check_mocap(SimpleNamespace(cfg=SimpleNamespace(mocap=cfg), timeout_s=1.0))
    assert verdict in (Verdict.PASS, Verdict.WARN), text
    assert text.startswith(f"natnet 127.0.0.1:{srv.server.port} Motive (ringrotor-sim)"), text
    assert "'ringrotor' at" in text and "0 dropouts" in text, text


def test_that_the_source_reconnects_and_its_frames_are_taken_when_motive_restarts():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = _source_cfg(port, connect_timeout_s=0.5, reconnect_period_s=0.2)
    monitor, src = MocapMonitor(cfg), NatNetSource(cfg)
    src.start(monitor.check)
    try:
        for _ in range(2):               # Motive runs, stops, starts again (frame numbers from 1)
            good = monitor.counters.good_frames
            with ServerThread(_server_cfg(port=port), lambda t: (*truth(t), True, False), NatNetServer):
                assert _wait(lambda: monitor.counters.good_frames >= good + 100, 5.0), (src.stats(), monitor.counters)
        stats = src.stats()
    finally:
        src.close()
    assert stats["connects"] == 2 and stats["disconnects"] == 1, stats
    assert monitor.counters.restarts == 1 and monitor.counters.stale_frames == 0, monitor.counters
