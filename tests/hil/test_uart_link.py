"""The onboard link over the wire the real vehicle has: the sim autopilot serves MAVLink on a pty
shaped to 921600 baud (sim/autopilot/uart.py) and the service connects with a serial URL, as on
the Jetson; it flies the built-in sequence. The link's load and queueing latency are measured."""
from __future__ import annotations

import time

import numpy as np
import pytest

from sim.hil import HilRig, RigConfig

pytestmark = pytest.mark.hil

BAUD = 921600


def test_that_the_service_flies_the_builtin_sequence_over_a_921600_baud_serial_link(tmp_path):
    from onboard.service.flightlog import read_flight_log

    # The LQR keeps the service's CPU low on a shared 2-core machine: a starved reader thread lets
    # the 4 KB tty buffer overflow, as on the Jetson (bytes lost at the receiver, counted).
    cfg = RigConfig(workdir=tmp_path / "rig", zenoh=False, servo_board="shared-lib", autostart="builtin",
                    controller="lqr", exit_when_done=True, duration_s=150, serial_baud=BAUD)
    with HilRig(cfg) as rig:
        loads = []
        while rig.service.alive():
            uart = rig.sim_status()["links"]["onboard"]["uart"]
            if uart["load"]["tx_pct"] is not None and rig.sim_status()["armed"]:
                loads.append((uart["load"]["tx_pct"], uart["load"]["rx_pct"]))
            time.sleep(0.5)
        assert rig.service.proc.returncode == 0, rig.service.output()
        final = rig.sim_status()
    assert "serial:" in rig.service.output(None) and f":{BAUD}" in rig.service.output(None)
    uart = final["links"]["onboard"]["uart"]
    assert uart["baud"] == BAUD and uart["tx_dropped_full"] == 0
    assert final["links"]["onboard"]["peer"] is not None and not final["crashed"] and final["on_ground"]
    tx, rx = np.array(loads).T
    print(f"921600 baud: load autopilot->onboard median {np.median(tx):.1f} % (max {tx.max():.1f}), "
          f"onboard->autopilot median {np.median(rx):.1f} %; TX latency {uart['tx_latency_ms']}")
    # the streams (ODOMETRY asked at 100 Hz, position 30, attitude 50, IMU 50 Hz, status) fit with room.
    # Onboard -> autopilot: the 100 Hz mocap forwarded as ODOMETRY (244 B: 26.5 % at 921600 baud)
    # plus the 100 Hz commands (53 B: 5.8 %) = 32 %; measured median 30.3 %.
    assert 20.0 < np.median(tx) < 70.0 and 15.0 < np.median(rx) < 45.0
    assert uart["tx_latency_ms"]["p99"] < 15.0
    print(f"bytes lost at the receiver (tty buffer full): {uart['lost_at_receiver_bytes']} of {uart['tx_bytes']}")
    # The service's reader thread keeps the 4 KB tty buffer from overflowing: 0 B lost at load
    # average ~10, 3.6 % at ~13 (a starved reader; the mission still completes). Bound: 10 %.
    assert uart["lost_at_receiver_bytes"] < 0.10 * uart["tx_bytes"]
    service = rig.service_status()
    # completed: no state dropout lasted long enough to land (short ones come with a loaded machine)
    assert service["mission"] == "completed", service
    print(f"state dropouts (> state_timeout_s): {service['state_dropouts']}")
    log = read_flight_log(rig.flight_logs()[-1])
    flying = np.array([m.get("phase") == "flying" for m in log["/commands"].messages])
    err = np.linalg.norm(log["/state"].array("pos_enu_m") - log["/reference"].array("pos_enu_m"), axis=1)[flying]
    # A loose bound: on a loaded machine the sim falls behind real time and the reference runs
    # ahead of it (tests/hil/test_service_flight.py holds the tight tracking bounds).
    assert flying.sum() > 2000 and np.mean(err) < 0.5 and np.max(err) < 1.5, (np.mean(err), np.max(err))


@pytest.mark.parametrize("baud", [57600, 921600])
def test_that_the_shaped_pty_paces_bytes_at_baud_over_10_and_drops_whole_messages_when_full(baud):
    """In-process: 2 s of sim time at the default onboard streams with a reader that keeps up.
    At 57 600 baud the streams (~37 kB/s) cannot fit: the line runs full and the bounded TX buffer
    drops whole messages; at 921 600 everything goes through at ~35 % load (ODOMETRY 100 Hz as the
    service asks, LOCAL_POSITION_NED 30 Hz, ATTITUDE_QUATERNION 50 Hz, HIGHRES_IMU 50 Hz, status)."""
    import os

    import msgspec
    from pymavlink.dialects.v20 import common as mavlink2

    from sim.autopilot.config import load_config
    from sim.vehicle import SimVehicle

    cfg = load_config(None)
    # the streams the service runs with: PX4's companion-link defaults, ODOMETRY asked at 100 Hz
    streams = {**cfg.mavlink.onboard_streams, "ODOMETRY": 100.0}
    cfg = msgspec.structs.replace(cfg, sim=msgspec.structs.replace(cfg.sim, servo_board="none"),
                                  estimate=msgspec.structs.replace(cfg.estimate, source="truth"),
                                  mavlink=msgspec.structs.replace(cfg.mavlink, onboard_serial_baud=baud,
                                                                  onboard_streams=streams))
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    got, received = [], 0
    with SimVehicle(cfg) as v:
        ep = v.endpoints["onboard"]
        fd = os.open(ep.pty_path, os.O_RDWR | os.O_NONBLOCK)
        try:
            for _ in range(1000):       # 2 s of sim time, as fast as it runs
                v.tick()
                try:
                    data = os.read(fd, 65536)
                except BlockingIOError:
                    continue
                received += len(data)
                got += [m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        finally:
            os.close(fd)
        uart = ep.uart_status()
    assert received == uart["tx_bytes"]
    # the bytes on the wire never exceed what baud/10 carries in 2 s (plus one step of slack)
    assert received <= baud / 10 * (2.0 + 0.01)
    if baud == 57600:
        assert uart["tx_dropped_full"] > 0 and received > 0.9 * baud / 10 * 2.0   # full line, then drops
    else:
        print(f"\n921600 baud, in-process: load {uart['load']['tx_pct']:.1f} %")
        # 41 % with LOCAL_POSITION_NED and ATTITUDE_QUATERNION at 100 Hz; PX4's 30/50 Hz take ~6 % off
        assert uart["tx_dropped_full"] == 0 and 28.0 < uart["load"]["tx_pct"] < 42.0
    assert {m.get_type() for m in got} >= {"HEARTBEAT", "ODOMETRY"}   # whole frames, none cut by a drop
