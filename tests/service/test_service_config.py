"""The service's one configuration object: the control period, the horizon and the servo model
are resolved once and every part reads them from there."""
from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from onboard.control.factory import make_controller
from onboard.control.nmpc.config import NmpcConfig
from onboard.control.nmpc.problem import NmpcProblem
from onboard.errors import ConfigError
from onboard.missions.planning import SizeSchedule
from onboard.model import VehicleModel
from onboard.model.layout import N_PARAMS
from onboard.servo.model import SERVO_MODEL
from onboard.service.config import load_service_config, service_config_from_dict
from onboard.service.runtime import stage_param_provider

ROOT = Path(__file__).resolve().parents[2]
MODEL = VehicleModel.default()


def cfg(**sections):
    return service_config_from_dict({"schema_version": 1, **sections}, "test.toml")


def test_that_the_example_config_loads_with_its_nmpc_and_executor_sections():
    c = load_service_config(ROOT / "config" / "onboard.example.toml")
    assert c.nmpc.control_period_s == pytest.approx(1.0 / c.control.rate_hz)
    assert c.executor.servo.sigma_s == c.control.servo_sigma_s


def test_that_the_nmpc_warm_start_shifts_by_the_configured_period_when_rate_hz_is_50():
    c = cfg(control={"rate_hz": 50.0}, nmpc={"horizon_steps": 10})
    assert c.nmpc.control_period_s == pytest.approx(0.02)
    problem = NmpcProblem(c.nmpc, MODEL.spin_ccw)
    # States x_k = k (every component): one period later, stage k sits at k + period / dt.
    w = np.zeros(problem.nw)
    for k in range(problem.N + 1):
        w[problem.x_slice(k)] = k
    shifted = np.asarray(problem._shifted(ca.DM(w))).ravel()
    assert shifted[problem.x_slice(3)] == pytest.approx(np.full(13, 3 + 0.02 / c.nmpc.dt_s))
    assert c.executor is not None and c.nmpc.horizon_steps == 10


def test_that_an_nmpc_period_that_disagrees_with_rate_hz_is_refused():
    with pytest.raises(ConfigError, match=r"nmpc.control_period_s .*control.rate_hz 50"):
        cfg(control={"rate_hz": 50.0}, nmpc={"control_period_s": 0.01})
    assert cfg(control={"rate_hz": 50.0}, nmpc={"control_period_s": 0.02}).nmpc.control_period_s == 0.02
    with pytest.raises(ConfigError, match="rate_hz 10"):      # 100 ms period > the 50 ms shooting interval
        cfg(control={"rate_hz": 10.0})


def test_that_make_controller_refuses_an_nmpc_built_for_another_period():
    with pytest.raises(ConfigError, match="10 ms control period but is stepped every 20 ms"):
        make_controller("nmpc", MODEL, nmpc_config=NmpcConfig(control_period_s=0.01), control_period_s=0.02)
    assert make_controller("lqr", MODEL, control_period_s=0.02).control_period_s == 0.02


def test_that_unknown_or_derived_keys_of_the_nmpc_and_executor_sections_are_refused():
    with pytest.raises(ConfigError, match="unknown key executor.pos_tol"):
        cfg(executor={"pos_tol": 0.2})
    with pytest.raises(ConfigError, match="unknown key executor.estimator.min_time"):
        cfg(executor={"estimator": {"min_time": 1.0}})
    with pytest.raises(ConfigError, match=r"executor.servo is not set here: set \[control\].servo_sigma_s"):
        cfg(executor={"servo": {"sigma_s": 0.2}})
    with pytest.raises(ConfigError, match="unknown key nmpc.horizon"):
        cfg(nmpc={"horizon": 10})
    with pytest.raises(ConfigError, match="nmpc.dt_s"):
        cfg(nmpc={"dt_s": -0.05})
    assert cfg(executor={"pos_tol_m": 0.2, "estimator": {"min_time_s": 1.0}}).executor.estimator.min_time_s == 1.0


def test_that_servo_sigma_changes_the_planner_the_contact_detector_and_the_nmpc_together():
    default, slow = cfg(), cfg(control={"servo_sigma_s": 0.3, "servo_max_rate_m_s": 0.05})
    assert default.executor.servo.sigma_s == SERVO_MODEL.sigma_s
    assert default.executor.servo.max_rate_m_s == SERVO_MODEL.max_rate_m_s
    for c in (default, slow):
        servo = c.executor.servo   # the planner's and the contact detector's model
        assert (servo.sigma_s, servo.max_rate_m_s) == (c.control.servo_sigma_s, c.control.servo_max_rate_m_s)
        stage = stage_param_provider(c, MODEL)
        # A step of L_ref from L to S: the NMPC's predicted sizes follow the planner's prediction.
        ref = np.full(stage.horizon_steps + 1, MODEL.size_min_m)
        nmpc_sizes = stage.predict_sizes(MODEL.size_max_m, ref)
        t = np.arange(stage.horizon_steps + 1) * stage.dt_s
        plan_sizes = servo.predict(SizeSchedule(MODEL.size_min_m), MODEL.size_max_m, np.linspace(0, t[-1], 2001))
        assert nmpc_sizes[-1] == pytest.approx(plan_sizes[-1], abs=2e-3)
    slow_stage = stage_param_provider(slow, MODEL)
    assert slow_stage.servo_sigma_s == 0.3 and slow_stage.servo_max_rate_m_s == 0.05
    unlimited = cfg(control={"servo_max_rate_m_s": None})
    assert stage_param_provider(unlimited, MODEL).servo_max_rate_m_s is None
    assert unlimited.executor.servo.max_rate_m_s == float("inf")


def test_that_the_nmpc_warm_start_shifts_by_the_measured_interval_passed_in_its_parameters():
    c = cfg(nmpc={"horizon_steps": 10})
    problem = NmpcProblem(c.nmpc, MODEL.spin_ccw)
    w = np.zeros(problem.nw)
    for k in range(problem.N + 1):
        w[problem.x_slice(k)] = k
    params = np.zeros(problem.n_p)
    problem.pack_params(params, np.zeros(13), np.zeros((problem.N + 1, N_PARAMS)), np.zeros((problem.N + 1, 13)),
                        np.zeros((problem.N, 4)), shift_s=0.013)       # a step 13 ms after the last
    a = ca.SX.sym("a")
    shift = ca.Function("s", [a], [problem._shifted(ca.DM(w), a)])
    shifted = np.asarray(shift(params[problem.off_shift])).ravel()
    assert shifted[problem.x_slice(3)] == pytest.approx(np.full(13, 3 + 0.013 / c.nmpc.dt_s))
