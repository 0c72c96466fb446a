"""The MAVSDK safety link fails cleanly when no autopilot answers."""
from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("command", ["kill", "land"])
def test_that_a_safety_command_without_autopilot_fails_in_one_line_within_the_timeout(command):
    url = f"udpin://127.0.0.1:{_free_udp_port()}"
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "groundstation.cli", command, "--mavlink", url,
                          "--timeout-s", "1"], capture_output=True, text=True, timeout=30)
    elapsed = time.monotonic() - t0
    assert res.returncode == 2
    assert res.stdout == ""
    assert res.stderr.strip().splitlines() == [
        f"ringrotor-gs: error: no autopilot heard on {url} within 1 s"]
    assert elapsed < 8.0
