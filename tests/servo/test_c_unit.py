"""The C unit tests of the firmware core (ASan + UBSan build) must pass."""
import subprocess


def test_that_the_c_unit_tests_pass_under_asan_and_ubsan(firmware_build):
    exe = firmware_build / "host" / "test_core"
    res = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120,
                         env={"ASAN_OPTIONS": "detect_leaks=1:abort_on_error=0", "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stdout + res.stderr
    assert " 0 failures" in res.stdout
