"""qtm-rt (the real Qualisys client) against the simulator's QTM RT server, over real TCP."""
from __future__ import annotations

import time

import numpy as np
import pytest

from onboard.frames import quat_from_qtm_euler_deg, quat_multiply
from onboard.mocap.config import MocapSection
from onboard.mocap.monitor import MocapHealth, MocapMonitor, Verdict
from onboard.mocap.qualisys import QualisysSource
from onboard.mocap.source import MocapState
from sim.mocap.config import MocapServerCfg
from tests.mocap.servers import ServerThread, truth as _truth

LAB_TO_ENU = quat_from_qtm_euler_deg(0, 0, 90).tolist()   # the lab's x axis points north
LAB_ORIGIN = [1.0, -2.0, 0.0]


def _collect(port: int, component: str, seconds: float, body: str = "ringrotor", **extra):
    cfg = MocapSection(enabled=True, host="127.0.0.1", port=port, body=body, component=component,
                       lab_to_enu_wxyz=LAB_TO_ENU, lab_origin_enu_m=LAB_ORIGIN, rate_hz=100.0, **extra)
    samples, src = [], QualisysSource(cfg)
    src.start(samples.append)
    try:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            time.sleep(0.02)
        return cfg, samples, src.stats()
    finally:
        src.close()


@pytest.mark.parametrize("component", ["6d", "6deuler"])
def test_that_qtm_rt_reads_the_sim_pose_in_enu_when_the_lab_frame_is_rotated_and_offset(component):
    t_start = time.monotonic()
    server_cfg = MocapServerCfg(lab_to_enu_wxyz=LAB_TO_ENU, lab_origin_enu_m=LAB_ORIGIN, rate_hz=200.0,
                                latency_s=0.006)
    with ServerThread(server_cfg, lambda t: (*_truth(t), True, False)) as srv:
        _, samples, stats = _collect(srv.server.port, component, 1.0)
    assert stats["state"] == "streaming" and stats["connects"] == 1
    assert 80 <= len(samples) <= 110, len(samples)          # frequency:100 of a 200 Hz capture
    frame_numbers = [s.frame_number for s in samples]
    assert all(b - a == 2 for a, b in zip(frame_numbers, frame_numbers[1:]))
    for s in samples[5:]:
        pos, quat = _truth(s.t_mocap_s)
        assert np.linalg.norm(s.pos_enu_m - pos) < 0.002, (s.pos_enu_m, pos)
        err = quat_multiply(quat * np.array([1, -1, -1, -1]), s.quat_wxyz)
        assert 2 * np.degrees(np.arccos(min(1.0, abs(err[0])))) < 0.5
    # the frame reaches the client about latency_s after its capture
    assert time.monotonic() - t_start > 1.0


def test_that_the_monitor_counts_dropouts_frozen_frames_and_jumps_injected_by_the_server():
    def pose(t):
        pos, quat = _truth(t)
        if 0.8 <= t < 1.0:
            pos = pos + np.array([0.5, 0.0, 0.0])        # the body teleports: two jumps (out and back)
        return pos, quat, not (0.4 <= t < 0.6), 1.2 <= t < 1.4

    with ServerThread(MocapServerCfg(rate_hz=100.0), pose) as srv:
        cfg = MocapSection(enabled=True, port=srv.server.port)
        monitor = MocapMonitor(cfg)
        verdicts, health = [], set()

        def on_sample(s):
            verdicts.append(monitor.check(s))
            health.add(monitor.health(s.t_rx_s))

        src = QualisysSource(cfg)
        src.start(on_sample)
        try:
            time.sleep(1.8)
        finally:
            src.close()
    c = monitor.counters
    assert c.dropouts == 1 and 15 <= c.untracked_frames <= 25, c
    assert c.jumps == 2 and c.reset_counter == 2, c
    assert c.freezes == 1 and c.frozen_frames >= 10, c
    assert verdicts.count(Verdict.RESET) == 2
    assert {MocapHealth.OK, MocapHealth.LOST, MocapHealth.FROZEN} <= health


def test_that_an_unknown_rigid_body_is_an_error_naming_the_bodies_qtm_has():
    with ServerThread(MocapServerCfg(body_name="other"), lambda t: (*_truth(t), True, False)) as srv:
        cfg = MocapSection(enabled=True, port=srv.server.port, body="ringrotor")
        src = QualisysSource(cfg)
        src.start(lambda s: None)
        try:
            deadline = time.monotonic() + 3.0
            while src.state is not MocapState.ERROR and time.monotonic() < deadline:
                time.sleep(0.02)
            assert src.state is MocapState.ERROR
            assert "'ringrotor'" in src.error and "other" in src.error
        finally:
            src.close()


def test_that_the_source_reconnects_when_qtm_comes_back():
    from tests.hil.conftest import free_tcp_port

    port = free_tcp_port()
    cfg = MocapSection(enabled=True, port=port, reconnect_period_s=0.2, connect_timeout_s=0.5)
    samples, src = [], QualisysSource(cfg)
    src.start(samples.append)
    try:
        time.sleep(0.5)
        assert src.state is MocapState.CONNECTING and not samples
        with ServerThread(MocapServerCfg(port=port), lambda t: (*_truth(t), True, False)):
            deadline = time.monotonic() + 3.0
            while len(samples) < 20 and time.monotonic() < deadline:
                time.sleep(0.02)
        assert len(samples) >= 20 and src.stats()["connects"] == 1
    finally:
        src.close()
