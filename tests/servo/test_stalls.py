"""A loaded machine: the simavr host program descheduled for a while, a port that opens but never
talks. Regression tests for the HIL start where the servo link stayed CONNECTING: one stall of
the host program > 20 ms froze the firmware for good (its pacing slipped the wrong way)."""
from __future__ import annotations

import os
import select
import signal
import subprocess
import termios
import time
import tty

import pytest

from onboard.servo.link import ServoLink, ServoLinkConfig, ServoLinkState
from sim.servo_board import core_lib
from sim.servo_board.board import SimavrServoBoard
from sim.servo_board.wire import publish_symlink


@pytest.fixture
def host_cmd(firmware_build):
    return [str(core_lib.simavr_host_program()), str(core_lib.firmware_elf())]


def sim_time_s(proc: subprocess.Popen, wall_s: float, buf: bytearray) -> float | None:
    """Read the host's "S <sim_us> <pulse_ns>" reports for wall_s; the newest simulated time."""
    deadline, last = time.monotonic() + wall_s, None
    fd = proc.stdout.fileno()
    while (remaining := deadline - time.monotonic()) > 0:
        if select.select([fd], [], [], remaining)[0]:
            buf += os.read(fd, 65536)
        *lines, rest = buf.split(b"\n")
        buf[:] = rest
        for line in lines:
            parts = line.split()
            if len(parts) == 3 and parts[0] == b"S":
                last = int(parts[1]) * 1e-6
    return last


def stop_for(pid: int, pause_s: float) -> None:
    """Deschedule a process for pause_s, as a loaded machine does."""
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(pause_s)
    finally:
        os.kill(pid, signal.SIGCONT)


@pytest.mark.simavr
def test_that_the_simavr_host_resumes_real_time_after_being_descheduled(host_cmd):
    proc = subprocess.Popen(host_cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            bufsize=0)
    try:
        buf = bytearray()
        before_s = sim_time_s(proc, 0.3, buf)
        stop_for(proc.pid, 0.3)
        sim_time_s(proc, 0.05, buf)  # what it emitted before the stop
        t0_s = sim_time_s(proc, 0.05, buf)
        t1_s = sim_time_s(proc, 1.0, buf)
        assert before_s is not None and t0_s is not None, "no simulated-time reports"
        assert t1_s is not None, "the firmware froze after the stall"
        # it slips (no sprint to catch up the 0.3 s it lost) and goes on at 1x
        assert 0.6 < t1_s - t0_s < 1.15, f"{t1_s - t0_s:.3f} s of simulated time in 1 s of wall time"
    finally:
        proc.kill()
        proc.wait()
        proc.stdin.close()
        proc.stdout.close()


@pytest.mark.simavr
def test_that_the_link_gets_telemetry_again_after_the_simavr_host_was_descheduled(firmware_build, no_leaks):
    with SimavrServoBoard() as board, ServoLink(ServoLinkConfig(board.pty_path)) as link:
        link.wait_state(1.0)
        stop_for(board.host_pid, 1.2)  # longer than the link's 0.5 s silence timeout and the board's 1 s
        assert link.state is ServoLinkState.CONNECTING
        link.wait_for_state(ServoLinkState.CONNECTED, 1.0)
        q = link.subscribe()
        time.sleep(1.0)
        assert q.qsize() >= 30, f"{q.qsize()} STATE frames in 1 s (50 Hz expected)"
        assert board.uart_silences == 1
        assert link.counters().silent_reopens == 0  # the board came back by itself


def test_that_a_link_on_a_port_that_never_talks_reopens_it_and_follows_the_symlink(board, tmp_path):
    """The stale-target case: the link opened a pty that exists but has no board behind it."""
    path = str(tmp_path / "ringservo")
    master, slave = os.openpty()
    tty.setraw(slave, termios.TCSANOW)
    link = ServoLink(ServoLinkConfig(path, reopen_after_silence_s=0.3))
    try:
        publish_symlink(os.ttyname(slave), path)
        link.start()
        deadline = time.monotonic() + 3.0
        while link.counters().silent_reopens < 2:
            assert time.monotonic() < deadline, "the silent port was not re-opened"
            time.sleep(0.02)
        assert link.state is ServoLinkState.CONNECTING
        publish_symlink(os.path.realpath(board.pty_path), path)  # the board appears behind the same path
        link.wait_for_state(ServoLinkState.CONNECTED, 2.0)
        link.wait_state(1.0)
        c = link.counters()
        assert c.silent_reopens >= 2 and c.frames_rx >= 1
    finally:
        link.close()
        os.close(master)
        os.close(slave)
