"""The light-weight mission limits (no casadi) agree with the vehicle model they summarise."""
import pytest

from onboard.interface.limits import VehicleLimits
from onboard.model import VehicleModel


def test_that_mission_limits_agree_with_the_vehicle_model():
    model, limits = VehicleModel.default(), VehicleLimits()
    assert limits.size_min_m == model.size_min_m
    assert limits.size_max_m == model.size_max_m
    assert limits.mass_kg == pytest.approx(model.at(0.414).mass_kg)
    assert limits.max_motor_thrust_n == model.config.rotor.thrust_max_n
    assert limits.max_total_thrust_n == model.config.rotor.max_total_thrust_n
    for size in (0.284, 0.35, 0.414):
        assert limits.grab_opening_m(size) == pytest.approx(model.inner_opening_m(size))
