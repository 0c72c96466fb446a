"""Suite-wide rules.

Tests marked ``simavr`` need the real servo firmware under simavr (the simavr host program and
the firmware .elf, from ``make -C firmware_servo all host``). Where they are missing such a test
is skipped, unless the environment sets ``RINGROTOR_REQUIRE_SIMAVR=1`` (``make test`` and hence
``.ci/run`` do): then it FAILS, so the suite cannot pass on a machine where the real firmware
cannot run.
"""
from __future__ import annotations

import os
import subprocess

import pytest

REQUIRE_SIMAVR_ENV = "RINGROTOR_REQUIRE_SIMAVR"


def simavr_required() -> bool:
    return os.environ.get(REQUIRE_SIMAVR_ENV, "") not in ("", "0")


_built: list[bool] = []


def simavr_missing() -> str | None:
    """Why the simavr board cannot run here (None: it can). Builds the firmware once if its
    outputs are missing from the default build folder (as the servo tests' fixture would)."""
    from sim.servo_board import core_lib

    paths = (core_lib.simavr_host_program(), core_lib.firmware_elf())
    if not all(p.exists() for p in paths) and "RINGROTOR_SERVO_BUILD" not in os.environ and not _built:
        _built.append(True)
        subprocess.run(["make", "-s", "-C", str(core_lib.FIRMWARE_DIR), "all", "host"], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=300, check=False)
    for path in (core_lib.simavr_host_program(), core_lib.firmware_elf()):
        if not path.exists():
            return f"{path} is missing (simavr or the avr toolchain not installed, or not built)"
    return None


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Before any fixture: a ``simavr`` test without its board fails (required) or skips."""
    if item.get_closest_marker("simavr") is None:
        return
    why = simavr_missing()
    if why is None:
        return
    if simavr_required():
        pytest.fail(f"{REQUIRE_SIMAVR_ENV}=1 and this test needs the simavr servo board: {why}", pytrace=False)
    pytest.skip(f"needs the simavr servo board: {why}")
