"""`ringrotor-sim servo-board` serves a board on a pty until SIGTERM."""
import signal
import subprocess
import sys
import time

from onboard.servo.link import ServoLink, ServoLinkConfig
from sim.servo_board import core_lib


def test_that_the_servo_board_command_prints_a_pty_and_stops_on_sigterm(firmware_build, tmp_path, no_leaks):
    link_path = tmp_path / "ringservo"
    faults = tmp_path / "faults.toml"
    faults.write_text("[faults.serial]\ncorrupt_byte_prob = 0.02\n")
    proc = subprocess.Popen([sys.executable, "-m", "sim.cli", "servo-board", "--kind", "shared-lib",
                             "--link", str(link_path), "--faults", str(faults)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == str(link_path)
        with ServoLink(ServoLinkConfig(str(link_path))) as link:
            assert link.get_version().firmware_version == core_lib.firmware_version()
            deadline = time.monotonic() + 2.0  # the faults apply: corrupt telemetry arrives
            while link.counters().resyncs == 0:
                assert time.monotonic() < deadline
                time.sleep(0.02)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
        assert not link_path.exists()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
