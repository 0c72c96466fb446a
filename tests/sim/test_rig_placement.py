"""The HIL rig's placement (sim/hil.py Placement): the sim and its servo board get SCHED_RR where
the system permits, the board below the sim; refused or turned off, it is said and nothing half-set."""
from __future__ import annotations

import os
import subprocess
import time

import pytest

from sim.hil import SERVICE_RT_PRIORITY, SERVO_BOARD_RT_PRIORITY, SIM_RT_PRIORITY, Placement


def rr_permitted() -> bool:
    probe = subprocess.Popen(["sleep", "5"])
    try:
        os.sched_setscheduler(probe.pid, os.SCHED_RR, os.sched_param(1))
        return True
    except PermissionError:
        return False
    finally:
        probe.kill()
        probe.wait()


def policy_of(pid: int) -> tuple[int, int]:
    return os.sched_getscheduler(pid), os.sched_getparam(pid).sched_priority


@pytest.fixture
def fake_sim():
    """A process standing in for the sim, with one child standing in for its servo board."""
    proc = subprocess.Popen(["sh", "-c", "sleep 30 & wait"], start_new_session=True)
    try:
        yield proc
    finally:
        os.killpg(proc.pid, 9)
        proc.wait()


def child_of(pid: int, timeout_s: float = 5.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            kids = f.read().split()
        if kids:
            return int(kids[0])
        time.sleep(0.01)
    raise AssertionError("the stand-in sim started no child")


def test_that_the_sim_gets_sched_rr_and_its_servo_board_a_lower_priority(fake_sim, monkeypatch):
    monkeypatch.delenv("RINGROTOR_RIG_REALTIME", raising=False)
    if not rr_permitted():
        if os.environ.get("RINGROTOR_REQUIRE_REALTIME") == "1":
            pytest.fail("SCHED_RR refused here, and make test requires it")
        pytest.skip("SCHED_RR is not permitted on this machine")
    board = child_of(fake_sim.pid)
    place = Placement(pinned=False)
    place.place_sim(fake_sim.pid)
    assert place.realtime and place.report["refused"] is None
    assert policy_of(fake_sim.pid) == (os.SCHED_RR, SIM_RT_PRIORITY)
    place.settle_sim(fake_sim.pid)
    assert policy_of(board) == (os.SCHED_RR, SERVO_BOARD_RT_PRIORITY)
    assert policy_of(fake_sim.pid) == (os.SCHED_RR, SIM_RT_PRIORITY)
    assert place.service_table() == {"sched_policy": "rr", "sched_priority": SERVICE_RT_PRIORITY}
    assert SERVICE_RT_PRIORITY > SIM_RT_PRIORITY > SERVO_BOARD_RT_PRIORITY


def test_that_rig_realtime_0_leaves_the_processes_as_they_were(fake_sim, monkeypatch):
    monkeypatch.setenv("RINGROTOR_RIG_REALTIME", "0")
    place = Placement(pinned=False)
    place.place_sim(fake_sim.pid)
    place.settle_sim(fake_sim.pid)
    assert not place.realtime and place.report["asked"] is False
    assert policy_of(fake_sim.pid)[0] == os.SCHED_OTHER
    assert place.service_table() == {}


def test_that_a_refusal_is_reported_or_under_require_realtime_raised(fake_sim, monkeypatch):
    from onboard.errors import RingRotorError
    import sim.hil as hil

    def refuse(pid, priority, child_priority=None):
        return 0, f"SCHED_RR {priority}: Operation not permitted"

    monkeypatch.setattr(hil, "realtime_threads", refuse)
    monkeypatch.delenv("RINGROTOR_RIG_REALTIME", raising=False)
    monkeypatch.delenv("RINGROTOR_REQUIRE_REALTIME", raising=False)
    place = Placement(pinned=False)
    place.place_sim(fake_sim.pid)
    assert not place.realtime and "not permitted" in place.report["refused"]
    assert place.service_table() == {}
    monkeypatch.setenv("RINGROTOR_REQUIRE_REALTIME", "1")
    with pytest.raises(RingRotorError, match="RINGROTOR_REQUIRE_REALTIME"):
        Placement(pinned=False).place_sim(fake_sim.pid)


BOOST_PROBE = """
import os, threading
from onboard.service.realtime import boost_this_thread, set_this_thread_priority
print(boost_this_thread())                       # SCHED_OTHER: nothing to raise
os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(10))
ready, go = threading.Event(), threading.Event()
def helper():
    ready.set(); go.wait(5)
    print(os.sched_getparam(0).sched_priority)
t = threading.Thread(target=helper); t.start(); ready.wait(5)
print(boost_this_thread(5))
print(os.sched_getparam(0).sched_priority)
go.set(); t.join(5)
set_this_thread_priority(10)
print(os.sched_getparam(0).sched_priority)
"""


def test_that_a_loop_thread_raises_itself_above_its_process_threads_only_under_rr():
    import sys

    if not rr_permitted():
        if os.environ.get("RINGROTOR_REQUIRE_REALTIME") == "1":
            pytest.fail("SCHED_RR refused here, and make test requires it")
        pytest.skip("SCHED_RR is not permitted on this machine")
    out = subprocess.run([sys.executable, "-c", BOOST_PROBE], capture_output=True, text=True, timeout=60,
                         check=True).stdout.split()
    # not real-time: None; raised 10 -> 15 while the thread made before stays at 10; set back to 10
    assert out == ["None", "(10,", "15)", "15", "10", "10"], out


def test_that_a_rig_process_ends_when_the_process_that_started_it_is_killed(tmp_path):
    """A bench killed on a timeout (SIGKILL: no cleanup runs) must not leave its sim and service
    running at real-time priority: they get SIGTERM when their parent dies."""
    import signal
    import sys

    pid_file = tmp_path / "child.pid"
    starter = subprocess.Popen([sys.executable, "-c", (
        "import sys, time, pathlib\n"
        "from sim.hil import Proc\n"
        f"p = Proc('sleeper', [sys.executable, '-c', 'import time; time.sleep(60)'], pathlib.Path({str(tmp_path / 'log')!r}))\n"
        f"pathlib.Path({str(pid_file)!r}).write_text(str(p.pid))\n"
        "time.sleep(60)\n")])
    try:
        deadline = time.monotonic() + 20
        while not pid_file.exists() or not pid_file.read_text():
            assert time.monotonic() < deadline and starter.poll() is None, "the starter did not start its child"
            time.sleep(0.05)
        child = int(pid_file.read_text())
        os.kill(child, 0)                          # running
        starter.send_signal(signal.SIGKILL)
        starter.wait(5)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                break
            try:                                   # reap it if it became ours (it is not: init has it)
                os.waitpid(child, os.WNOHANG)
            except ChildProcessError:
                pass
            time.sleep(0.05)
        else:
            os.kill(child, signal.SIGKILL)
            pytest.fail("the child outlived its killed parent")
    finally:
        if starter.poll() is None:
            starter.kill()
            starter.wait(5)
