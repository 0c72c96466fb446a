"""Fixtures for the servo board tests: the firmware build, both simulated boards, a link."""
from __future__ import annotations

import contextlib
import subprocess
import threading
import time
from pathlib import Path

import psutil
import pytest

from onboard.servo.link import ServoLink, ServoLinkConfig
from onboard.servo.port import ServoPortAdapter
from sim.servo_board import core_lib
from sim.servo_board.board import open_board

FIRMWARE = Path(core_lib.FIRMWARE_DIR)
# the simavr board only where it can run (tests/conftest.py: required under make test)
BOARD_KINDS = [pytest.param("simavr", marks=pytest.mark.simavr), "shared-lib"]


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
    # Children alive before the test (e.g. multiprocessing's resource tracker) are not its leaks.
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    yield
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        extra = [t for t in threading.enumerate() if t not in threads and t.is_alive()]
        children = [p for p in psutil.Process().children(recursive=True) if p.pid not in before]
        if not extra and not children:
            return
        time.sleep(0.05)
    pytest.fail(f"leaked threads {extra} / processes {children}")


@pytest.fixture(params=BOARD_KINDS)
def board_kind(request, firmware_build) -> str:
    return request.param


@pytest.fixture
def make_board(board_kind, no_leaks):
    """Factory: start a board of the parametrised kind (open_board keywords); stopped at teardown."""
    stack = contextlib.ExitStack()   # closes what make() opened, at teardown

    def make(**kw):
        b = open_board(board_kind, **kw)
        assert b.kind == board_kind   # the board that runs is the one the test is named for
        stack.callback(b.stop)
        return b.start()

    with stack:
        yield make


@pytest.fixture
def board(make_board):
    return make_board()


@pytest.fixture
def make_link(request, make_board):
    """Factory: open a link (to ``board``, default: the ``board`` fixture) with config overrides;
    closed at teardown, before the boards stop."""
    stack = contextlib.ExitStack()   # closes what make() opened, at teardown

    def make(board=None, **overrides) -> ServoLink:
        board = board or request.getfixturevalue("board")
        lk = ServoLink(ServoLinkConfig(board.pty_path, **overrides))
        stack.callback(lk.close)
        return lk.open(timeout_s=3.0)

    with stack:
        yield make


@pytest.fixture
def make_port(make_link):
    """Factory: a ServoPortAdapter over a new link to ``board``; closed at teardown."""
    stack = contextlib.ExitStack()   # closes what make() opened, at teardown

    def make(board=None, **link_overrides) -> ServoPortAdapter:
        port = ServoPortAdapter(make_link(board, **link_overrides))
        stack.callback(port.close)
        return port

    with stack:
        yield make


@pytest.fixture
def link(make_link):
    return make_link()
