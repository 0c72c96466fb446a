"""Timed faults in the real-time sim vehicle (a separate process, real UDP): what the onboard link,
the autopilot and the plant do under packet loss, delay, reordering, outages, an estimate
dropout and a weak motor."""
import statistics
import time

import numpy as np
import pytest

from onboard.mavlink.config import MavlinkLinkConfig
from onboard.mavlink.link import MavlinkLink, MavlinkLinkState

from .conftest import wait_until
from .test_mavlink_link import fly_to_hover, stream

pytestmark = pytest.mark.hil


def sample_stats(link, sim, until_t_s: float, period_s: float = 0.02) -> list[tuple[float, object]]:
    """(sim time, link stats) pairs until the sim's clock reaches ``until_t_s``."""
    rows = []
    while (t := sim.status()["t_s"]) < until_t_s:
        rows.append((t, link.stats()))
        time.sleep(period_s)
    return rows


def test_that_with_20_percent_loss_state_still_flows_and_commands_succeed_through_retries(sim_vehicle):
    sim = sim_vehicle({"faults": [{"kind": "packet_loss", "start_s": 0.0, "probability": 0.2, "link": "onboard"}]})
    # 1 Hz heartbeats at 20 % loss: two in a row are lost 4 % of the time, so allow three
    cfg = MavlinkLinkConfig(url=sim.onboard_url, command_timeout_s=0.15, command_retries=8, link_timeout_s=3.5)
    with MavlinkLink(cfg) as link:
        link.wait_connected(10.0)
        for _ in range(5):
            link.arm()        # raises on a timeout: every one must get through
            link.disarm()
        time.sleep(1.0)
        stats = link.stats()
        lost_fraction = stats.lost_messages / (stats.lost_messages + stats.rx_messages)
        print(f"loss 20 %: lost fraction {lost_fraction:.3f}, state age {stats.state_age_s * 1000:.1f} ms")
        assert lost_fraction == pytest.approx(0.2, abs=0.04)
        assert stats.state_age_s < 0.1 and link.state == MavlinkLinkState.CONNECTED
    st = sim.status()
    # 10 commands, each sent until one copy AND its ACK get through (p = 0.64 per attempt)
    print(f"loss 20 %: 10 commands took {st['commands_received']} sends")
    assert st["commands_received"] >= 10
    assert st["counters"]["fault_dropped_rx"] > 0 and st["counters"]["fault_dropped_tx"] > 0


def test_that_a_50_ms_delay_raises_the_measured_state_latency_by_50_ms(sim_vehicle):
    sim = sim_vehicle({"faults": [{"kind": "packet_delay", "start_s": 3.0, "duration_s": 2.5, "delay_s": 0.05,
                                   "link": "onboard", "direction": "tx"}]})
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        link.wait_connected(10.0)
        rows = sample_stats(link, sim, 5.4)
    before = [s.state_delay_s for t, s in rows if 1.5 < t < 2.9]
    during = [s.state_delay_s for t, s in rows if 3.3 < t < 5.4]
    rise_s = statistics.median(during) - statistics.median(before)
    print(f"delay 50 ms: state delay rose by {rise_s * 1000:.1f} ms")
    assert rise_s == pytest.approx(0.05, abs=0.008)
    # still 100 Hz, only later: states keep coming every 10 ms. Judged on the 95th percentile of
    # the age, sampled in this (not real-time) test process, whose own pauses (a full GC of the
    # suite's heap) showed once as a 60 ms age in a clean CI run; a stall would still show.
    ages = sorted(s.state_age_s for t, s in rows if 3.4 < t < 5.3)
    assert len(ages) > 50 and ages[int(0.95 * len(ages))] < 0.03 and ages[-1] < 0.1, ages[-5:]


def test_that_reordered_packets_never_move_the_state_back_in_time(sim_vehicle):
    sim = sim_vehicle({"faults": [{"kind": "packet_reorder", "start_s": 1.0, "delay_s": 0.03, "link": "onboard",
                                   "direction": "tx"}]})
    stamps = []
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url), on_state=lambda e: stamps.append(e.t_autopilot_s)) as link:
        link.wait_connected(10.0)
        sample_stats(link, sim, 3.0, period_s=0.1)
        stats = link.stats()
    assert np.all(np.diff(stamps) > 0)
    assert stats.stale_states > 20 and stats.reordered_messages > 20
    assert stats.lost_messages < 0.02 * stats.rx_messages   # late is not lost


def test_that_a_1_s_outage_in_offboard_holds_then_resumes_and_a_longer_one_lands(sim_vehicle):
    sim = sim_vehicle({"offboard": {"loss_timeout_s": 0.5, "hold_time_s": 2.0},
                       "faults": [{"kind": "link_down", "start_s": 8.0, "duration_s": 1.0, "link": "onboard"},
                                  {"kind": "link_down", "start_s": 12.0, "duration_s": 4.0, "link": "onboard"}]})
    target = [0.0, 0.0, 1.0]
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        ctl = fly_to_hover(sim, link, "rates", target)
        assert sim.status()["t_s"] < 7.5, "too slow to reach the hover before the first outage"
        modes, heights = [], []
        while (st := sim.status())["t_s"] < 16.5:
            stream(link, ctl, "rates", 0.05)         # the onboard loop keeps streaming all along
            modes.append((st["t_s"], st["mode"]))
            heights.append((st["t_s"], st["pos_enu_m"][2]))
    first = [m for t, m in modes if 8.0 <= t < 11.5]
    assert "AUTO_LOITER" in first and "AUTO_LAND" not in first
    assert [m for t, m in modes if 10.0 < t < 11.5] == ["OFFBOARD"] * len([t for t, _ in modes if 10.0 < t < 11.5])
    assert min(z for t, z in heights if 8.0 <= t < 11.5) > 0.8          # held its height
    second = [m for t, m in modes if 12.0 <= t]
    assert "AUTO_LOITER" in second and second[-1] == "AUTO_LAND"
    land_t = next(t for t, m in modes if t >= 12.0 and m == "AUTO_LAND")
    assert land_t == pytest.approx(12.0 + 0.5 + 2.0, abs=0.4)


def test_that_an_estimate_dropout_is_a_stale_state_on_the_onboard_link(sim_vehicle):
    sim = sim_vehicle({"faults": [{"kind": "estimate_dropout", "start_s": 3.0, "duration_s": 1.5}]})
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url, link_timeout_s=1.2)) as link:
        link.wait_connected(10.0)
        rows = sample_stats(link, sim, 5.5)
        during = [s.state_age_s for t, s in rows if 3.0 < t < 4.5]
        assert max(during) == pytest.approx(1.5, abs=0.15)          # the age grows through the dropout
        # before the dropout the state is fresh (100 Hz; 0.5 s leaves room for a descheduled sim on a
        # loaded 2-core machine, far below the dropout's 1.5 s)
        assert max(s.state_age_s for t, s in rows if 1.0 < t < 2.9) < 0.5
        assert rows[-1][1].state_age_s < 0.05                         # fresh again afterwards
        assert link.state == MavlinkLinkState.CONNECTED               # heartbeats went on
        assert any("estimate_dropout" in t for t in link.autopilot_status().status_texts)


def test_that_a_timed_link_outage_is_seen_as_lost_then_recovers(sim_vehicle):
    sim = sim_vehicle({"faults": [{"kind": "link_down", "start_s": 2.0, "duration_s": 2.0, "link": "onboard"}]})
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url, link_timeout_s=1.2)) as link:
        link.wait_connected(10.0)
        seen = set()
        while sim.status()["t_s"] < 4.6:
            seen.add(link.state)
            time.sleep(0.05)
        assert MavlinkLinkState.LOST in seen
        wait_until(lambda: link.state == MavlinkLinkState.CONNECTED, 2.0, "reconnected")
    assert sim.status()["counters"]["fault_dropped_tx"] > 100


def test_that_a_motor_losing_30_percent_of_its_thrust_is_compensated_by_the_autopilot(sim_vehicle):
    sim = sim_vehicle({"sim": {"status_period_s": 0.05}, "autopilot": {"takeoff_altitude_m": 1.0},
                       "faults": [{"kind": "motor_loss", "start_s": 5.0, "motor_index": 0,
                                   "thrust_lost_fraction": 0.3}]})

    def window(t0: float, t1: float) -> list[dict]:
        """Every distinct status between sim times t0 and t1."""
        sim.wait_status(lambda s: s["t_s"] >= t0, t0 + 5.0, f"sim time {t0} s")
        rows = []
        while (st := sim.status())["t_s"] < t1:
            if not rows or st["t_s"] != rows[-1]["t_s"]:
                rows.append(st)
            time.sleep(0.02)
        return rows

    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link:
        link.wait_connected(10.0)
        link.arm(timeout_s=2.0)
        link.takeoff(timeout_s=2.0)
        before = window(4.0, 5.0)
        transient = window(5.0, 8.0)
        after = window(8.0, 9.0)
    assert all(r["motor_scale"] == [0.7, 1.0, 1.0, 1.0] for r in after)
    for r in after:   # rotor 0 gives 70 % of what a healthy one would at the same command
        assert r["thrusts_n"][0] == pytest.approx(0.7 * r["thrusts_nominal_n"][0], abs=2e-4)
        assert r["thrusts_n"][1:] == r["thrusts_nominal_n"][1:]

    def mean(rows, key, i=None):
        return float(np.mean([r[key][i] if i is not None else sum(r[key]) for r in rows]))

    print(f"motor loss: rotor 0 nominal {mean(before, 'thrusts_nominal_n', 0):.2f} -> {mean(after, 'thrusts_nominal_n', 0):.2f} N, "
          f"total {mean(before, 'thrusts_n'):.2f} -> {mean(after, 'thrusts_n'):.2f} N, "
          f"max tilt {max(r['tilt_deg'] for r in transient + after):.1f} deg, "
          f"min z {min(r['pos_enu_m'][2] for r in transient + after):.2f} m")
    assert mean(after, "thrusts_nominal_n", 0) > 1.25 * mean(before, "thrusts_nominal_n", 0)   # asks rotor 0 for more
    assert mean(after, "thrusts_n") == pytest.approx(mean(before, "thrusts_n"), rel=0.05)      # total thrust kept
    assert max(r["tilt_deg"] for r in transient + after) < 10
    assert min(r["pos_enu_m"][2] for r in transient + after) > 0.5 and not after[-1]["crashed"]
