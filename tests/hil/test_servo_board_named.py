"""The sim names the servo board that really runs ("auto" is a request, never an answer)."""
from __future__ import annotations

import pytest

pytestmark = pytest.mark.hil


@pytest.mark.simavr
def test_that_auto_runs_and_names_the_real_firmware_where_simavr_is_built(sim_vehicle):
    sim = sim_vehicle({"sim": {"servo_board": "auto"}})
    st = sim.wait_status(lambda s: s.get("servo_pty"), 20.0, "the servo board pty")
    assert st["servo_board"] == "simavr"
    assert "servo board simavr on pty" in sim.process.output()


def test_that_auto_names_the_c_core_and_warns_when_the_simavr_host_is_missing(sim_vehicle, tmp_path):
    """The C core still comes from the default build; only the simavr host program is missing."""
    from sim.servo_board import core_lib

    build = tmp_path / "build"
    (build / "host").mkdir(parents=True)
    (build / "host" / "libservo_core.so").symlink_to(core_lib.build_dir() / "host" / "libservo_core.so")
    sim = sim_vehicle({"sim": {"servo_board": "auto"}}, env={"RINGROTOR_SERVO_BUILD": str(build)})
    st = sim.wait_status(lambda s: s.get("servo_pty"), 20.0, "the servo board pty")
    assert st["servo_board"] == "shared-lib"
    out = sim.process.output()
    assert "servo board shared-lib on pty" in out and "simavr host program is not built" in out, out
