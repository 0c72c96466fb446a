"""Both simulated boards (real firmware under simavr, C core as a shared library), over the pty."""
from __future__ import annotations

import os
import queue
import statistics
import time

import pytest

from onboard.errors import LinkError
from onboard.servo import protocol as p
from onboard.servo.link import ServoLinkState
from sim.servo_board import core_lib
from sim.servo_board.mechanics import MechanicsParams
from .fit import tail_time_constant_s

SIGMA_S = p.BoardConfig().sigma_s
LINEAR_ERR_M = 0.4 * SIGMA_S * MechanicsParams().size_rate_max_m_s  # well inside the unsaturated band


def collect(q: queue.Queue, duration_s: float) -> list[p.State]:
    out, deadline = [], time.monotonic() + duration_s
    while (left := deadline - time.monotonic()) > 0:
        try:
            out.append(q.get(timeout=left).state)
        except queue.Empty:
            break
    return out


def test_that_commanding_0_30_m_converges_like_a_first_order_system_with_sigma(board, link, record_property):
    q = link.subscribe(maxsize=1000)
    link.set_target_size_m(0.30)
    states = collect(q, 2.6)
    t = [s.uptime_s for s in states]
    size = [s.size_m for s in states]
    assert abs(size[-1] - 0.30) < 0.001 and abs(board.size_m() - 0.30) < 0.001
    tau = tail_time_constant_s(t, size, 0.30, err_hi_m=LINEAR_ERR_M, err_lo_m=0.0006)
    record_property("tau_s", tau)
    print(f"\n[{board.kind}] measured time constant {tau * 1e3:.1f} ms (sigma {SIGMA_S * 1e3:.0f} ms)")
    assert abs(tau - SIGMA_S) / SIGMA_S < 0.2


def test_that_an_out_of_range_target_gets_an_error_reply_and_nothing_moves(board, link):
    before = link.wait_state().state
    for bad_m in (0.50, 0.2839, 0.4141):
        with pytest.raises(p.ServoErrorReply) as err:
            link.set_target_size_m(bad_m)
        assert err.value.code == p.ErrorCode.OUT_OF_RANGE
    time.sleep(0.4)
    after = link.wait_state().state
    assert after.target_um == before.target_um
    assert abs(after.size_um - before.size_um) <= 200  # one ADC count
    assert abs(board.size_m() - 0.414) < 1e-4
    assert after.rx_rejected - before.rx_rejected == 3
    assert link.counters().error_replies == 3


def test_that_the_watchdog_holds_the_size_and_resumes_when_frames_return(board, make_link):
    link = make_link(keepalive_period_s=None)
    link.set_target_size_m(0.30)
    held = link.wait_state(1.0, predicate=lambda s: s.watchdog_hold).state
    assert held.watchdog_trips == 1
    assert 0.36 < held.target_m < 0.41  # it had started to move, then held where it was
    time.sleep(0.6)
    later = link.wait_state().state
    assert later.watchdog_hold and later.target_um == held.target_um
    # stopped from full speed: at most the overshoot below the hold, never above it (no opening)
    assert -2000 < later.size_um - held.target_um <= 200, (later.size_um, held.target_um)
    assert board.size_m() < 0.414 - 0.003  # never opened on its own
    link.ping()
    resumed = link.wait_state(predicate=lambda s: not s.watchdog_hold).state
    assert resumed.target_um == held.target_um  # keeps holding until a new target arrives
    link.set_target_size_m(0.35)
    assert link.wait_state().state.target_um == 350_000


def test_that_the_reported_firmware_version_matches_the_build(board, link):
    v = link.get_version()
    assert v.protocol_version == p.PROTOCOL_VERSION
    assert v.firmware_version == core_lib.firmware_version()
    if board.kind == "simavr":
        assert core_lib.firmware_version().encode() in core_lib.firmware_elf().read_bytes()


def test_that_config_round_trips_and_an_invalid_config_is_rejected(board, link):
    cfg = link.get_config()
    assert cfg == p.BoardConfig()
    new = p.BoardConfig(sigma_ms=300, size_min_um=290_000)
    assert link.set_config(new) == new
    assert link.get_config() == new
    with pytest.raises(p.ServoErrorReply) as err:
        link.set_config(p.BoardConfig(sigma_ms=5))
    assert err.value.code == p.ErrorCode.BAD_CONFIG
    with pytest.raises(p.ServoErrorReply):
        link.set_target_size_m(0.285)  # below the narrowed limit
    assert link.get_config() == new


def test_that_the_link_reconnects_after_the_pty_disappears_and_returns(board, link):
    board.unplug(0.5)
    link.wait_for_state(ServoLinkState.RECONNECTING, 2.0)
    assert not os.path.exists(board.pty_path)
    with pytest.raises(LinkError):
        link.ping(timeout_s=0.2)
    link.wait_for_state(ServoLinkState.CONNECTED, 3.0)
    assert os.path.realpath(board.pty_path).startswith("/dev/pts/")
    assert link.ping() < 0.1
    link.set_target_size_m(0.40)
    assert link.wait_state().state.target_um == 400_000
    assert link.counters().reconnects == 1


def test_that_the_ping_round_trip_is_short(board, link, record_property):
    rtts = sorted(link.ping() for _ in range(200))
    median, p99 = statistics.median(rtts), rtts[int(0.99 * len(rtts)) - 1]
    record_property("ping_median_ms", median * 1e3)
    record_property("ping_p99_ms", p99 * 1e3)
    print(f"\n[{board.kind}] ping round trip over the pty: median {median * 1e3:.2f} ms, "
          f"p99 {p99 * 1e3:.2f} ms")
    assert median < 0.010 and p99 < 0.050
    assert link.counters().timeouts == 0
