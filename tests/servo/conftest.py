"""Fixtures for the servo board tests: the firmware build, both simulated boards, a link."""
from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import psutil
import pytest

from onboard.servo.link import ServoLink, ServoLinkConfig
from sim.servo_board import core_lib
from sim.servo_board.board import SimavrServoBoard, open_board

FIRMWARE = Path(core_lib.FIRMWARE_DIR)
BOARD_KINDS = ["simavr", "shared-lib"]


@pytest.fixture(scope="session")
def firmware_build() -> Path:
    """`make all host` (incremental: a no-op when nothing changed)."""
    subprocess.run(["make", "-s", "-C", str(FIRMWARE), "all", "host"], check=True,
                   stdout=subprocess.DEVNULL, timeout=300)
    return core_lib.build_dir()


@pytest.fixture
def no_leaks():
    """Fail if the test leaves threads or child processes behind."""
    threads = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        extra = [t for t in threading.enumerate() if t not in threads and t.is_alive()]
        children = psutil.Process().children(recursive=True)
        if not extra and not children:
            return
        time.sleep(0.05)
    pytest.fail(f"leaked threads {extra} / processes {children}")


@pytest.fixture(params=BOARD_KINDS)
def board(request, firmware_build, no_leaks):
    kind = request.param
    if kind == "simavr" and not SimavrServoBoard.available():
        pytest.skip("simavr host program not built (simavr missing)")
    b = open_board(kind)
    b.start()
    try:
        yield b
    finally:
        b.stop()


@pytest.fixture
def make_link(board):
    """Factory: open a link to the board with config overrides; closed at teardown."""
    links = []

    def make(**overrides) -> ServoLink:
        lk = ServoLink(ServoLinkConfig(board.pty_path, **overrides))
        links.append(lk)
        return lk.open(timeout_s=3.0)

    try:
        yield make
    finally:
        for lk in links:
            lk.close()


@pytest.fixture
def link(make_link):
    return make_link()
