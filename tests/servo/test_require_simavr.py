"""``RINGROTOR_REQUIRE_SIMAVR=1`` (set by ``make test``) turns a simavr test whose board cannot run
into a failure; without it the test is skipped. Shown on a pytest run in a subprocess whose
servo build folder (RINGROTOR_SERVO_BUILD) has no simavr host program."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
# a plain simavr test and the simavr half of a test parametrised over both boards
NODES = ["tests/servo/test_simavr_host.py::test_that_the_simavr_host_exits_on_sigterm",
         "tests/servo/test_boards.py::test_that_the_reported_firmware_version_matches_the_build[simavr]"]


def run_pytest(tmp_path: Path, require: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "RINGROTOR_SERVO_BUILD": str(tmp_path / "no-build"), "RINGROTOR_REQUIRE_SIMAVR": require}
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "-rfs", *NODES],
                          cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=120)


def test_that_a_simavr_test_fails_when_simavr_is_required_and_the_host_program_is_missing(tmp_path):
    res = run_pytest(tmp_path, "1")   # a setup error: the run fails (exit 1)
    out = res.stdout + res.stderr
    assert res.returncode == 1, out
    assert "2 errors" in out and "RINGROTOR_REQUIRE_SIMAVR=1" in out and "servo_simavr_host is missing" in out, out


def test_that_a_simavr_test_is_skipped_when_simavr_is_not_required_and_the_host_program_is_missing(tmp_path):
    res = run_pytest(tmp_path, "0")
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert "2 skipped" in out and "needs the simavr servo board" in out, out
