"""The controller's state with ``[mocap] state_source``: the onboard fusion, and the gate on the
autopilot's estimate while the mocap is lost."""
from __future__ import annotations

import numpy as np

from onboard.mocap.config import MocapSection
from onboard.mocap.forward import MocapForwarder
from onboard.mocap.runtime import MocapStatePort, OnboardFusion
from onboard.mocap.source import MocapSample
from onboard.service.ports import StateEstimate

Q0 = np.array([1.0, 0.0, 0.0, 0.0])


def sample(k: int, t: float, pos, tracked=True) -> MocapSample:
    return MocapSample(t, t, k, tracked, np.asarray(pos, float) if tracked else None, Q0 if tracked else None)


def test_that_the_onboard_fusion_gives_position_velocity_from_mocap_and_rates_from_the_autopilot_gyro():
    f = OnboardFusion(rate_hz=100.0)
    rng = np.random.default_rng(0)
    for k in range(300):                  # 1.5 m/s along x, 0.2 mm noise
        t = k * 0.01
        f.on_sample(sample(k, t, [1.5 * t + 2e-4 * rng.standard_normal(), 0.0, 1.0]))
    st = f.state(np.array([0.0, 0.0, 0.3]))
    assert abs(st.pos_enu_m[0] - 1.5 * 2.99) < 0.005
    assert abs(st.vel_enu_m_s[0] - 1.5) < 0.05 and abs(st.vel_enu_m_s[1]) < 0.05
    np.testing.assert_allclose(st.rate_flu_rad_s, [0.0, 0.0, 0.3])
    assert st.t_rx_s == 2.99                 # stamped with the newest mocap frame: it ages when mocap stops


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
