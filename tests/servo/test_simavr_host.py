"""The simavr host program exits on SIGTERM, when its pipe closes and when its parent dies."""
import signal
import subprocess
import sys
import time

import psutil
import pytest

from sim.servo_board import core_lib
pytestmark = pytest.mark.simavr


@pytest.fixture
def host_cmd(firmware_build):
    return [str(core_lib.simavr_host_program()), str(core_lib.firmware_elf())]


def start(cmd):
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    assert proc.stdout.readline().startswith(b"P /dev/pts/")
    return proc


def test_that_the_simavr_host_exits_on_sigterm(host_cmd):
    proc = start(host_cmd)
    try:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=3) == 0
    finally:
        proc.kill()
        proc.wait()
        proc.stdin.close()
        proc.stdout.close()


def test_that_the_simavr_host_exits_when_its_pipe_closes(host_cmd):
    proc = start(host_cmd)
    try:
        proc.stdin.close()
        assert proc.wait(timeout=3) == 0
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()


def test_that_the_simavr_host_exits_when_its_parent_dies(host_cmd):
    # the parent is SIGKILLed without any cleanup: the host must notice (pipe EOF / new parent)
    code = ("import subprocess, sys, time\n"
            f"p = subprocess.Popen({host_cmd!r}, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,"
            " stderr=subprocess.DEVNULL)\n"
            "print(p.pid, flush=True)\n"
            "time.sleep(60)\n")
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        host = psutil.Process(int(parent.stdout.readline()))
        time.sleep(0.2)
        parent.kill()
        parent.wait()
        host.wait(timeout=3)  # raises psutil.TimeoutExpired if it is still running
    finally:
        parent.stdout.close()
        if parent.poll() is None:
            parent.kill()
            parent.wait()
