"""Fault-injection hooks: a timed onboard link outage and a state-estimate dropout."""
import time

import pytest

from onboard.mavlink.config import MavlinkLinkConfig
from onboard.mavlink.link import MavlinkLink, MavlinkLinkState

pytestmark = pytest.mark.hil


def test_that_a_timed_link_outage_is_seen_as_lost_then_recovers(sim_vehicle):
    sim = sim_vehicle({"faults": [{"kind": "link_down", "start_s": 2.0, "duration_s": 2.0, "link": "onboard"},
                                  {"kind": "estimate_dropout", "start_s": 5.0, "duration_s": 1.0}]})
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url, link_timeout_s=1.2)) as link:
        link.wait_connected(10.0)
        deadline = time.monotonic() + 8.0
        seen = set()
        stale_during_dropout = False
        while time.monotonic() < deadline and not ({MavlinkLinkState.LOST} <= seen and sim.status()["t_s"] > 6.2):
            seen.add(link.state)
            t = sim.status()["t_s"]
            est = link.state_estimate()
            if 5.4 < t < 5.9 and est is not None and time.monotonic() - est.t_rx_s > 0.3:
                stale_during_dropout = True
            time.sleep(0.05)
        assert MavlinkLinkState.LOST in seen
        assert link.state == MavlinkLinkState.CONNECTED
        assert stale_during_dropout
        assert sim.status()["counters"]["fault_dropped_tx"] > 100
