"""The realistic plant is not the controller's model: a deliberately wrong controller model
degrades tracking (with the ideal plant, which integrates the controller's model, it cannot)."""
from __future__ import annotations

import msgspec
import numpy as np
import pytest

from onboard.control.baselines import LeePidController
from onboard.control.trajectories import ConstantSize, Hold, ReferenceBuilder
from onboard.model import VehicleModel
from sim.closed_loop import ClosedLoopConfig, run_closed_loop
from sim.profile import load_profile

HOVER_ENU_M = (0.0, 0.0, 1.5)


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
            "wrong_ideal": hover_error_m(wrong_model(1.06), "ideal")}


def test_that_a_wrong_controller_model_degrades_tracking_on_the_realistic_plant(errors):
    # 6 % too heavy: PID without integral climbs by about 0.06 g / K_p = 0.29 m
    assert errors["wrong"] > 0.2
    assert errors["wrong"] > 5 * errors["right"]


def test_that_the_ideal_plant_hides_the_same_wrong_model(errors):
    # the ideal plant integrates the controller's (wrong) model, so nothing shows
    assert errors["wrong_ideal"] < 0.02
    assert np.isfinite(errors["right"])
