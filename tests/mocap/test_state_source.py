"""The controller's state with ``[mocap] state_source``: the onboard fusion, and the gate on the
autopilot's estimate while the mocap is lost."""
from __future__ import annotations

import numpy as np
import pytest

from onboard.mocap.config import MocapSection
from onboard.mocap.forward import MocapForwarder
from onboard.mocap.runtime import MocapStatePort
from onboard.mocap.source import MocapSample
from onboard.service.ports import StateEstimate

Q0 = np.array([1.0, 0.0, 0.0, 0.0])


def sample(k: int, t: float, pos, tracked=True) -> MocapSample:
    return MocapSample(t, t, k, tracked, np.asarray(pos, float) if tracked else None, Q0 if tracked else None)


LATENCY_S = 0.008     # capture → arrival


def _circle(t):
    """A 1 Hz circle of 0.5 m radius (3.1 m/s, 20 m/s²) in x-y while yawing at 2 rad/s."""
    w = 2 * np.pi
    pos = np.array([0.5 * np.cos(w * t), 0.5 * np.sin(w * t), 1.0])
    vel = np.array([-0.5 * w * np.sin(w * t), 0.5 * w * np.cos(w * t), 0.0])
    yaw = 2.0 * t
    return pos, vel, np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _fly_circle(filt, seconds=3.0, rate_hz=100.0, accel=False, seed=0):
    """Mocap frames of the circle (0.2 mm noise) reaching the filter LATENCY_S after capture, the
    gyro (and the accelerometer) every 5 ms; returns (arrival time, truth at arrival, output)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(seconds * 200)):
        t = k * 0.005
        p, v, q = _circle(t)
        if accel:
            w = 2 * np.pi
            a_enu = -w * w * (p - [0, 0, 1.0])
            from onboard.frames import world_to_body_vec
            filt.add_imu(t, world_to_body_vec(q, a_enu + [0, 0, 9.81]), [0.0, 0.0, 2.0])
        else:
            filt.add_gyro(t, [0.0, 0.0, 2.0])
        if k % int(200 / rate_hz) == 0 and t > LATENCY_S:
            tc = t - LATENCY_S
            pc, _, qc = _circle(tc)
            filt.add_mocap(tc, pc + 2e-4 * rng.standard_normal(3), qc)
            out.append((t, (p, v, q), filt.output(t)))
    return out


def test_that_the_onboard_filter_tracks_a_fast_circle_without_the_lag_of_the_mocap():
    from onboard.mocap.fusion import MocapImuFilter

    runs = _fly_circle(MocapImuFilter())[100:]                 # after 1 s
    pos_err = [np.linalg.norm(o.pos_enu_m - p) for _, (p, _, _), o in runs]
    vel_err = [np.linalg.norm(o.vel_enu_m_s - v) for _, (_, v, _), o in runs]
    att_err = [2 * np.arccos(min(1.0, abs(float(o.quat_wxyz @ q)))) for _, (_, _, q), o in runs]
    # predicted to the arrival: the 8 ms latency alone would be 25 mm at 3.1 m/s, 0.9° at 2 rad/s;
    # the former observer's 0.12 s velocity lag would be 2.3 m/s
    assert np.mean(pos_err) < 0.002 and np.max(pos_err) < 0.005, (np.mean(pos_err), np.max(pos_err))
    assert np.sqrt(np.mean(np.square(vel_err))) < 0.08 and np.max(vel_err) < 0.25, np.max(vel_err)
    assert np.degrees(np.max(att_err)) < 0.1
    assert not runs[-1][2].imu_aided
    np.testing.assert_allclose(runs[-1][2].rate_flu_rad_s, [0.0, 0.0, 2.0])


def test_that_the_accelerometer_input_cuts_the_velocity_noise_and_learns_its_bias():
    from onboard.mocap.fusion import FusionTuning, MocapImuFilter

    class Biased(MocapImuFilter):         # an accelerometer 0.3 m/s² off along body x
        def add_imu(self, t, f, w):
            super().add_imu(t, np.asarray(f) + [0.3, 0.0, 0.0], w)

    plain = _fly_circle(MocapImuFilter(), seconds=6.0)[300:]
    aided = _fly_circle(Biased(FusionTuning(use_accel=True)), seconds=6.0, accel=True)[300:]
    rms = [np.sqrt(np.mean([np.sum((o.vel_enu_m_s - v) ** 2) for _, (_, v, _), o in r])) for r in (plain, aided)]
    assert aided[-1][2].imu_aided and rms[1] < 0.5 * rms[0], rms


def test_that_the_frame_numbers_time_the_filter_when_the_frames_come_late_and_bunched():
    """A simulator behind real time: frames one capture period (10 ms) apart in the vehicle's time
    are stamped 20 ms apart on ours, with a 0.3 s stall; the vehicle flies 1 m/s along x."""
    from onboard.mocap.fusion import FrameClock, MocapImuFilter

    def fly(use_numbers: bool) -> list[float]:
        f, clock, t, vel = MocapImuFilter(), FrameClock(100.0), 0.0, []
        for n in range(1, 200):
            t += 0.3 if n == 100 else 0.02
            interval = clock.interval_s(n)
            f.add_mocap(t, [0.01 * n, 0.0, 1.0], Q0, interval if use_numbers else None)
            vel.append(f.output(t).vel_enu_m_s[0])
        return vel

    by_numbers, by_stamps = fly(True), fly(False)
    assert np.allclose(by_numbers[20:], 1.0, atol=0.01)
    assert abs(by_stamps[90] - 0.5) < 0.05 and min(by_stamps[95:110]) < 0.2    # what the stamps alone give
    clock = FrameClock(100.0)                       # every 2nd camera frame streamed (QTM frequency:100 at 200 Hz)
    assert [clock.interval_s(n) for n in (2, 4, 6, 10, 12)] == [None, 0.01, 0.01, 0.02, 0.01]
    assert clock.interval_s(3) is None              # the numbering went back: a restart


def test_that_the_onboard_filter_refuses_old_frames_and_restarts_after_a_gap():
    from onboard.mocap.fusion import MocapImuFilter

    f = MocapImuFilter()
    assert f.output(0.0) is None                                   # nothing yet
    for k in range(50):                                            # 1 m/s along x
        assert f.add_mocap(k * 0.01, [k * 0.01, 0.0, 1.0], Q0)
    assert not f.add_mocap(0.2, [5.0, 0.0, 1.0], Q0) and f.rejected == 1   # older than the newest
    assert not f.add_mocap(0.6, [np.nan, 0.0, 1.0], Q0)
    assert abs(f.output(0.49).vel_enu_m_s[0] - 1.0) < 0.02
    assert f.output(0.49 + 1.0).t_s == pytest.approx(0.49 + f.tuning.max_predict_s)   # never far ahead
    f.add_mocap(2.0, [3.0, 0.0, 1.0], Q0)                         # 1.5 s later: a new track
    assert f.restarts == 1 and f.output(2.0).vel_enu_m_s[0] == 0.0


def test_that_the_onboard_fusion_wakes_the_loop_on_each_frame_and_its_state_ages_without_mocap():
    import threading
    import time

    from onboard.mocap.runtime import OnboardFusion

    fusion = OnboardFusion()
    now = time.monotonic()
    assert fusion.state() is None and fusion.wait_state(0.0, 0.01) is None
    fusion.on_state(StateEstimate(now, np.zeros(3), np.zeros(3), Q0, np.array([0.0, 0.0, 0.3])))
    fusion.on_mocap(sample(1, now - 0.008, [0.0, 0.0, 1.0]), now - 0.008)
    first = fusion.state()
    assert first.t_rx_s == now - 0.008 and first.source == "onboard"
    np.testing.assert_allclose(first.rate_flu_rad_s, [0.0, 0.0, 0.3])   # the autopilot's gyro
    later = time.monotonic()
    threading.Timer(0.05, lambda: fusion.on_mocap(sample(2, later, [0.0, 0.0, 1.0]), later - 0.008)).start()
    t0 = time.monotonic()
    st = fusion.wait_state(first.t_rx_s, 2.0)
    assert st.t_rx_s == later and 0.04 < time.monotonic() - t0 < 1.0     # woken by the frame, not a poll
    assert fusion.wait_state(later, 0.05) is None                        # no frame: nothing newer
    assert fusion.state().t_rx_s == later                                # it ages: the loop's dropout


class _Port:
    """The inner autopilot port: a fresh estimate every call."""

    def __init__(self):
        self.t = 0.0

    def latest_state(self):
        return StateEstimate(self.t, np.zeros(3), np.zeros(3), Q0, np.zeros(3))

    def is_armed(self):
        return True


class _Link:
    class timesync:   # noqa: N801 - the link's attribute
        @staticmethod
        def autopilot_time_s(t):
            return None


class _Source:
    def start(self, cb): ...
    def stats(self): return {}
    def close(self, timeout_s=2.0): ...


def test_that_the_autopilot_estimate_counts_as_stale_while_the_mocap_is_lost():
    cfg = MocapSection(enabled=True, lost_after_s=0.3)
    fwd = MocapForwarder(cfg, _Link(), source=_Source())
    inner = _Port()
    port = MocapStatePort(inner, fwd, cfg, None)
    import time
    now = time.monotonic()
    fwd._on_sample(sample(1, now, [0, 0, 1]))
    inner.t = now
    assert port.latest_state().t_rx_s == now
    fwd._on_sample(sample(2, now + 0.01, [0, 0, 1], tracked=False))    # the body is lost
    inner.t = now + 0.02
    assert port.latest_state().t_rx_s == now                         # the last trusted one: it ages
    assert port.is_armed()                                           # everything else passes through
    gated_off = MocapStatePort(inner, fwd, MocapSection(enabled=True, gate_state=False), None)
    assert gated_off.latest_state().t_rx_s == now + 0.02


def test_that_the_parameters_that_keep_the_mocap_out_of_the_estimator_are_named():
    from onboard.mavlink.firmware import AutopilotInfo
    from onboard.mocap.forward import vision_fusion_problems

    px4_113 = AutopilotInfo("px4", (1, 13, 3), params={"EKF2_AID_MASK": 1.0, "EKF2_HGT_MODE": 0.0})
    assert "EKF2_AID_MASK 1 lacks bit 3" in vision_fusion_problems(px4_113)[0]
    assert vision_fusion_problems(AutopilotInfo("px4", (1, 15, 4), params={"EKF2_EV_CTRL": 15.0})) == []
    ardupilot = AutopilotInfo("ardupilot", (4, 5, 7), params={"VISO_TYPE": 0.0, "EK3_SRC1_POSXY": 3.0})
    assert [p.split()[0] for p in vision_fusion_problems(ardupilot)] == ["VISO_TYPE", "EK3_SRC1_POSXY"]


def test_that_wait_state_is_gated_too_while_the_mocap_is_lost():
    import time

    cfg = MocapSection(enabled=True, lost_after_s=0.3)
    fwd = MocapForwarder(cfg, _Link(), source=_Source())
    inner = _Port()
    inner.wait_state = lambda newer, timeout: inner.latest_state()      # always a fresh one
    port = MocapStatePort(inner, fwd, cfg, None)
    now = time.monotonic()
    fwd._on_sample(sample(1, now, [0, 0, 1]))
    inner.t = now
    assert port.wait_state(now - 1.0, 0.05).t_rx_s == now
    fwd._on_sample(sample(2, now + 0.01, [0, 0, 1], tracked=False))
    t0 = time.monotonic()
    assert port.wait_state(now, 0.05) is None and time.monotonic() - t0 >= 0.045   # waited, no busy loop
