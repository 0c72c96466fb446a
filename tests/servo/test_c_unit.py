"""The C unit tests of the firmware core (ASan + UBSan build) must pass, and must have run."""
import json
import re
import subprocess

from sim.servo_board import core_lib

# 167 checks today (the shared test vectors, boot/target, watchdog, rejections, fuzz): fewer means
# checks were lost. Raise this when adding some.
MIN_CHECKS = 167
FUZZ_ITERATIONS = 100_000


def test_that_the_c_unit_tests_pass_under_asan_and_ubsan(firmware_build):
    exe = firmware_build / "host" / "test_core"
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120,
                         env={"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0", "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stdout + res.stderr
    m = re.search(r"^(\d+) checks, (\d+) failures \(fuzz iterations: (\d+)\)$", res.stdout, re.MULTILINE)
    assert m, res.stdout
    checks, failures, fuzz = map(int, m.groups())
    vectors = json.loads((core_lib.FIRMWARE_DIR / "test_vectors.json").read_text())
    n_vectors = sum(len(v) for k, v in vectors.items() if isinstance(v, list))
    assert failures == 0 and fuzz == FUZZ_ITERATIONS
    assert checks >= max(MIN_CHECKS, n_vectors), (checks, n_vectors)
