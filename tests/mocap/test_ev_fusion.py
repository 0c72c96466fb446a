"""The simulated autopilot's own estimate (IMU + vision), and the TIMESYNC offset estimate."""
from __future__ import annotations

import math

import msgspec
import numpy as np

from onboard.mavlink.timesync import Timesync
from sim.autopilot.config import EvCfg
from sim.mocap.ev_fusion import EvFusion, VisionSample
from sim.plant import PlantState

DT = 0.002
W = 1.0      # rad/s on a 1 m circle at 1 m height, yawing with the path


def truth(t: float) -> PlantState:
    pos = np.array([math.cos(W * t), math.sin(W * t), 1.0])
    vel = np.array([-math.sin(W * t), math.cos(W * t), 0.0]) * W
    acc = -np.array([math.cos(W * t), math.sin(W * t), 0.0]) * W * W
    yaw = W * t + math.pi / 2
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    return PlantState(t, pos, vel, quat, np.array([0.0, 0.0, W]), acc, np.zeros(4), 0.4, False, False)


def fly(cfg: EvCfg, latency_s: float, vision_until_s: float, t_end_s: float, rate_hz: float = 100.0):
    f = EvFusion(cfg, seed=3)
    errs, valid, next_ev = [], [], 0.0
    for k in range(int(t_end_s / DT)):
        t = k * DT
        est = f.push(truth(t), DT)
        if t + 1e-9 >= next_ev and t < vision_until_s and t >= latency_s:
            next_ev += 1.0 / rate_hz
            m = truth(t - latency_s)      # captured latency_s ago, stamped at its arrival (as the service does)
            f.on_vision(VisionSample(t, t, m.pos_enu_m, m.quat_wxyz))
        errs.append(np.linalg.norm(est.pos_enu_m - truth(t).pos_enu_m))
        valid.append(f.local_position_valid(t))
    return np.array(errs), np.array(valid), f


def test_that_the_ev_fusion_tracks_the_truth_from_vision_and_imu_and_the_ev_delay_parameter_matters():
    cfg = EvCfg()
    matched, _, _ = fly(msgspec.structs.replace(cfg, ev_delay_s=0.03), 0.03, 1e9, 3.0)
    unmatched, _, _ = fly(msgspec.structs.replace(cfg, ev_delay_s=0.0), 0.03, 1e9, 3.0)
    steady = slice(int(1.5 / DT), None)
    assert np.sqrt(np.mean(matched[steady] ** 2)) < 0.005, np.sqrt(np.mean(matched[steady] ** 2))
    # fusing a 30 ms old sample as if it were current lags behind by ~v·30 ms
    assert np.mean(unmatched[steady]) > 3 * np.mean(matched[steady])


def test_that_the_estimate_degrades_without_vision_and_the_local_position_goes_invalid_after_the_timeout():
    cfg = msgspec.structs.replace(EvCfg(), no_aid_timeout_s=1.0, acc_bias_m_s2=0.1)
    errs, valid, f = fly(cfg, 0.0, 2.0, 3.3)
    before = errs[int(1.5 / DT):int(2.0 / DT)].max()
    after = errs[int(2.9 / DT):].max()
    assert before < 0.01 and after > 5 * before, (before, after)
    assert valid[int(1.9 / DT)] and valid[int(2.9 / DT)] and not valid[int(3.1 / DT)]
    assert not f.aiding(3.0)


def test_that_no_local_position_is_valid_before_the_first_vision_sample():
    errs, valid, f = fly(EvCfg(), 0.0, 0.0, 1.0)
    assert not valid.any() and not f.initialised


def test_that_timesync_finds_the_autopilot_clock_offset_and_resets_when_the_autopilot_reboots():
    ts, offset = Timesync(), 1234.5
    now = 10.0
    for _ in range(20):
        sent = now
        now += 0.002                                 # 2 ms round trip, symmetric
        assert ts.on_reply(int((sent + 0.001 + offset) * 1e9), int(sent * 1e9), now)
        now += 1.0
    assert abs(ts.autopilot_time_s(now) - (now + offset)) < 1e-4
    assert not ts.on_reply(int((now + offset) * 1e9), int((now - 0.2) * 1e9), now)   # 200 ms RTT: refused
    sent = now
    assert ts.on_reply(int((sent + 0.001 + 3.0) * 1e9), int(sent * 1e9), sent + 0.002)  # rebooted: new offset
    assert ts.resets == 1 and abs(ts.offset_s - 3.0) < 1e-3
