"""Battery model: hover endurance calibration (simulated faster than real time) and voltage sag."""
import numpy as np
import pytest

from sim.battery import Battery, BatteryConfig, PowerModel, hover_endurance_s, ocv_cell_v
from sim.plant_types import GRAVITY_M_S2
from sim.truth_vehicle import load_truth_vehicle

PAPER_ENDURANCE_L_S = 126.39
PAPER_ENDURANCE_S_S = 113.69


@pytest.fixture(scope="module")
def model():
    return load_truth_vehicle()   # the sim's own vehicle


def test_that_hover_endurance_at_l_size_matches_the_paper_within_5_percent(model):
    t = hover_endurance_s(model.size_max_m)
    assert t == pytest.approx(PAPER_ENDURANCE_L_S, rel=0.05)


def test_that_hover_endurance_at_s_size_matches_the_paper_within_5_percent(model):
    t = hover_endurance_s(model.size_min_m)
    assert t == pytest.approx(PAPER_ENDURANCE_S_S, rel=0.05)


def test_that_the_closed_ring_costs_endurance_through_servo_hold_and_inflow_blockage(model):
    cfg = BatteryConfig()
    power = PowerModel(cfg.power, model.size_min_m, model.size_max_m)
    thrusts = np.full(4, model.nominal_mass_properties(0.35)[0] * GRAVITY_M_S2 / 4)
    p_l, p_mid, p_s = (power.power_w(thrusts, s) for s in (model.size_max_m, 0.35, model.size_min_m))
    assert p_l < p_mid < p_s
    assert hover_endurance_s(0.35) < hover_endurance_s(model.size_max_m)


def test_that_the_loaded_voltage_sags_below_the_open_circuit_voltage(model):
    cfg = BatteryConfig()
    battery = Battery(cfg, PowerModel(cfg.power, model.size_min_m, model.size_max_m))
    ocv = cfg.cells * ocv_cell_v(battery.soc)
    battery.step(0.01, 650.0)
    assert battery.current_a == pytest.approx(650.0 / battery.voltage_v, rel=1e-6)
    assert ocv - battery.voltage_v == pytest.approx(battery.current_a * cfg.internal_resistance_ohm, rel=1e-6)
    assert battery.voltage_v < ocv


def test_that_a_heavier_hover_drains_the_battery_sooner(model):
    cfg = BatteryConfig()
    power = PowerModel(cfg.power, model.size_min_m, model.size_max_m)
    hover = np.full(4, model.nominal_mass_properties(model.size_max_m)[0] * GRAVITY_M_S2 / 4)
    assert power.power_w(hover * 1.3, model.size_max_m) > 1.3 * power.power_w(hover, model.size_max_m) - 20
