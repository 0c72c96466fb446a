"""The simulator is the judge: its physics is its own, not the controller's model.

- A deliberately wrong controller model degrades tracking, on the realistic plant and on the
  ideal one alike: both are the sim's own physics flying the sim's own vehicle
  (sim/truth_vehicle.toml), so neither can hide a wrong model by integrating it.
- A static scan of every import (module level and inside functions) of every module under sim/
  that is not a harness running the controller: none imports onboard.model or onboard.control,
  and the onboard modules they do import are listed here, each with its reason.
"""
from __future__ import annotations

import ast
from pathlib import Path

import msgspec
import numpy as np
import pytest

from onboard.control.baselines import LeePidController
from onboard.control.trajectories import ConstantSize, Hold, ReferenceBuilder
from onboard.model import VehicleModel
from sim.closed_loop import ClosedLoopConfig, run_closed_loop
from sim.profile import load_profile

HOVER_ENU_M = (0.0, 0.0, 1.5)
SIM_DIR = Path(__file__).resolve().parents[2] / "sim"

# The controller's side of a bench: these run the controller against the sim's plant, so they
# import onboard freely (the plant they fly against is still the sim's own).
HARNESSES = ("bench/", "closed_loop.py", "mission_loop.py", "hil_demo.py", "demo.py", "hil.py")
# onboard modules the rest of sim/ may import, and why (None: any name; else only these names).
ALLOWED_ONBOARD = {
    "onboard.frames": None,                      # pure math: quaternions, NED/ENU (the one tested boundary module)
    "onboard.errors": None,                      # typed exceptions
    "onboard.servo.protocol": None,              # the servo board's wire protocol
    "onboard.mavlink.wire": None,                # MAVLink codecs and enums ...
    "onboard.mavlink.signing": None,
    "onboard.mavlink.px4": None,
    "onboard.mavlink.ardupilot": None,
    "onboard.mavlink.firmware": None,
    "onboard.interface.missionfile": {"read_toml"},   # the TOML reader only
    "onboard.interface.foxglove": None,          # visualisation schemas (sim/world_scene.py)
    "onboard.interface.scene": None,
    "onboard.service.flightlog": None,           # sim/world_scene.py draws a flight log
    "onboard.clitools": None,                    # CLI plumbing (sim/cli.py)
}
FORBIDDEN = ("onboard.model", "onboard.control")


def onboard_imports(path: Path) -> list[tuple[int, str, str | None]]:
    """(line, module, name or None) of every onboard import in a file, at any depth."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, None) for a in node.names if a.name.split(".")[0] == "onboard"]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "onboard":
                out += [(node.lineno, f"onboard.{a.name}", None) for a in node.names]
            elif node.module.startswith("onboard."):
                out += [(node.lineno, node.module, a.name) for a in node.names]
    return out


def non_harness_modules() -> list[Path]:
    files = sorted(SIM_DIR.rglob("*.py"))
    return [f for f in files if not f.relative_to(SIM_DIR).as_posix().startswith(HARNESSES)]


def violations(files, root: Path = SIM_DIR) -> list[str]:
    bad = []
    for f in files:
        for line, module, name in onboard_imports(f):
            full = f"{module}.{name}" if name else module
            where = f"{f.relative_to(root.parent)}:{line}: {full}"
            if full.startswith(FORBIDDEN):
                bad.append(f"{where} (the controller's model/control)")
            elif full in ALLOWED_ONBOARD:                  # a module: from onboard.servo import protocol
                continue
            elif module not in ALLOWED_ONBOARD:
                bad.append(f"{where} (not in the allowed list)")
            elif ALLOWED_ONBOARD[module] is not None and name not in ALLOWED_ONBOARD[module]:
                bad.append(f"{where} (only {sorted(ALLOWED_ONBOARD[module])} of it)")
    return bad


def test_that_no_sim_module_but_the_harnesses_imports_the_controllers_model_or_control():
    files = non_harness_modules()
    names = {f.relative_to(SIM_DIR).as_posix() for f in files}
    # the judge's physics, world, battery, vehicle and autopilot are scanned, not exempted
    assert {"physics.py", "plant.py", "world.py", "battery.py", "vehicle.py", "truth_vehicle.py",
            "autopilot/autopilot.py", "autopilot/control.py", "autopilot/mixer.py", "autopilot/server.py"} <= names
    assert violations(files) == []


def test_that_the_import_scan_finds_a_function_level_import_of_the_model(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("import numpy\n\ndef g():\n    from onboard.model.allocation import wrench_to_thrusts\n"
                 "    import onboard.control.base\n    from onboard import model\n"
                 "    from onboard.interface.missionfile import load_mission_file\n")
    found = violations([f], tmp_path)
    assert len(found) == 4, found


def hover_error_m(controller_model: VehicleModel, profile_name: str) -> float:
    """Mean position error of a 4 s PID hover at L size (last 2 s), controller on ``controller_model``."""
    builder = ReferenceBuilder(controller_model, Hold(HOVER_ENU_M, 10.0), ConstantSize(0.414))
    built = {}

    def reference(t_s, size_m):
        built[t_s] = builder.build(t_s, size_m)
        return built[t_s][0]

    cfg = ClosedLoopConfig(duration_s=4.0, profile=load_profile(profile_name), seed=0)
    log = run_closed_loop(LeePidController(controller_model), reference, controller_model, cfg,
                          lambda t_s, ref, size_m: built.pop(t_s)[1])
    assert not log.crashed
    return float(log.pos_error_m[log.t_s >= 2.0].mean())


def wrong_model(mass_scale: float) -> VehicleModel:
    good = VehicleModel.default().config
    return VehicleModel(msgspec.structs.replace(good, mass=msgspec.structs.replace(
        good.mass, total_kg=good.mass.total_kg * mass_scale)))


@pytest.fixture(scope="module")
def errors():
    return {"right": hover_error_m(VehicleModel.default(), "realistic"),
            "wrong": hover_error_m(wrong_model(1.06), "realistic"),
            "right_ideal": hover_error_m(VehicleModel.default(), "ideal"),
            "wrong_ideal": hover_error_m(wrong_model(1.06), "ideal")}


def test_that_a_wrong_controller_model_degrades_tracking_on_the_realistic_plant(errors):
    # 6 % too heavy: PID without integral climbs by about 0.06 g / K_p = 0.29 m
    assert errors["wrong"] > 0.2
    assert errors["wrong"] > 5 * errors["right"]


def test_that_the_ideal_plant_shows_the_same_wrong_model_too(errors):
    # the ideal plant flies the sim's own vehicle, not the controller's (wrong) model
    assert errors["wrong_ideal"] > 0.2
    assert errors["right_ideal"] < 0.02
    assert np.isfinite(errors["right"])
