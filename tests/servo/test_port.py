"""ServoPortAdapter: the control loop's view of the servo link, against a shared-library board."""
from __future__ import annotations

import threading
import time

import pytest

from onboard.service.config import ServoSection
from onboard.servo.port import open_servo_port


def wait_until(predicate, timeout_s: float, what: str) -> float:
    """Seconds until predicate() held; fails the test after timeout_s."""
    t0 = time.monotonic()
    while not predicate():
        assert time.monotonic() - t0 < timeout_s, f"not {what} within {timeout_s} s"
        time.sleep(0.005)
    return time.monotonic() - t0


@pytest.fixture
def port(make_board):
    board = make_board()
    p = open_servo_port(ServoSection(url=board.pty_path, keepalive_hz=20.0, timeout_s=0.5))
    try:
        wait_until(p.available, 3.0, "available at start")
        yield board, p
    finally:
        p.close()


@pytest.mark.parametrize("board_kind", ["shared-lib"], indirect=True)
def test_that_set_target_never_blocks_the_loop_and_the_size_converges(port):
    board, p = port
    assert p.link.config.keepalive_period_s == pytest.approx(0.05) and p.link.config.baudrate == 115200
    durations = []
    for i in range(1000):  # a 1 kHz ramp from L towards 0.35 m: ten times the loop's rate
        target = 0.414 - (0.414 - 0.35) * (i + 1) / 1000
        t0 = time.perf_counter()
        p.set_target_size_m(target)
        durations.append(time.perf_counter() - t0)
        time.sleep(0.001)
    durations.sort()
    p99, worst = durations[989], durations[-1]
    print(f"\n[{board.kind}] set_target_size_m: p50 {durations[500] * 1e6:.1f} us, p99 {p99 * 1e6:.1f} us, "
          f"max {worst * 1e6:.0f} us over 1000 calls")
    assert p99 < 1e-3
    wait_until(lambda: abs((p.measured_size_m() or 0.0) - 0.35) < 0.001 and abs(board.size_m() - 0.35) < 0.001,
               3.0, "converged to 0.35 m")
    stats = p.stats()
    assert stats["last_acked_target_m"] == pytest.approx(0.35) and stats["port"]["targets_requested"] == 1000
    # every request accounted for: sent and acked, or replaced by a newer one before it went out;
    # a loaded machine may let one send time out (counted as failed; the next value goes out)
    c = stats["port"]
    assert c["targets_acked"] + c["targets_superseded"] + c["targets_failed"] + c["targets_rejected"] == 1000, c
    assert c["targets_rejected"] == 0 and c["targets_failed"] <= 2, c
    assert stats["available"] and stats["state"] == "connected" and stats["board"]["watchdog_trips"] == 0


@pytest.mark.parametrize("board_kind", ["shared-lib"], indirect=True)
def test_that_the_port_is_unavailable_while_unplugged_and_available_again_after(port):
    board, p = port
    stop, target_m = threading.Event(), [0.38]

    def loop():  # the control loop keeps commanding at 100 Hz throughout
        while not stop.wait(0.01):
            p.set_target_size_m(target_m[0])

    t = threading.Thread(target=loop)
    t.start()
    try:
        wait_until(lambda: abs(board.size_m() - 0.38) < 0.001, 3.0, "at 0.38 m")
        board.unplug()
        went_s = wait_until(lambda: not p.available(), 0.5, "unavailable after the unplug")
        wait_until(lambda: p.measured_size_m() is None, 0.5, "size reported as unknown")
        time.sleep(0.5)
        assert not p.available() and p.stats()["state"] == "reconnecting"
        board.replug()
        back_s = wait_until(p.available, 2.0, "available after the replug")
        target_m[0] = 0.36
        wait_until(lambda: abs((p.measured_size_m() or 0.0) - 0.36) < 0.001, 3.0, "at 0.36 m after the replug")
    finally:
        stop.set()
        t.join()
    s = p.stats()
    assert s["link"]["reconnects"] == 1 and s["port"]["targets_failed"] > 0 and s["board"]["watchdog_trips"] == 1
    print(f"\n[{board.kind}] available() false {went_s * 1e3:.0f} ms after unplug, true {back_s * 1e3:.0f} ms "
          f"after replug; failed sends while unplugged {s['port']['targets_failed']}")
