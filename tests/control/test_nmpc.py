"""Behaviour of the NMPC: closed-loop hover/recovery on the truth plant, bounds, failure
handling and the generated-code cache. One solver is compiled per session (-O1 to keep it cheap)."""
from __future__ import annotations

import logging

import numpy as np
import pytest

from onboard.control.base import ControllerStatus
from onboard.control.nmpc import NmpcConfig, StageParamProvider, hover_window
from onboard.control.nmpc.codegen import cache_key
from onboard.control.nmpc.controller import NmpcController
from onboard.control.nmpc.problem import NmpcProblem
from onboard.errors import ConfigError
from onboard.model import VehicleModel
from sim.plant import Plant

S_SIZE, L_SIZE = 0.284, 0.414
TEST_FLAGS = ("-O0",)   # compiles in ~2 s; tests check behaviour, not speed
PLANT_STEPS_PER_CONTROL = 5   # 2 ms physics, 10 ms control


@pytest.fixture(scope="session")
def vehicle():
    return VehicleModel.default()


@pytest.fixture(scope="session")
def test_config(tmp_path_factory):
    return NmpcConfig(cache_dir=str(tmp_path_factory.mktemp("nmpc_cache")), opt_flags=TEST_FLAGS)


@pytest.fixture(scope="session")
def compiled(test_config, vehicle):
    """The first construction: compiles into the session cache."""
    return NmpcController(test_config, vehicle)


@pytest.fixture
def nmpc(compiled):
    compiled.reset()
    return compiled


def fly(nmpc, vehicle, size_m, start_pos, target_pos, duration_s, provider=None, on_step=None):
    plant = Plant(initial_size_m=size_m, initial_pos_enu_m=start_pos)
    provider = provider or StageParamProvider(vehicle, mode="frozen")
    ref = hover_window(vehicle, target_pos, size_m)
    outputs = []
    for i in range(int(round(duration_s / 0.01))):
        st = plant.state()
        out = nmpc.step(i * 0.01, st.vector(), ref, provider.stage_params(st.size_m, ref.size_m))
        outputs.append(out)
        if on_step is not None:
            on_step(i, plant, ref)
        plant.set_thrust_command_n(out.thrusts_n)
        for _ in range(PLANT_STEPS_PER_CONTROL):
            plant.step()
    return plant, outputs


@pytest.mark.parametrize("size_m", [S_SIZE, L_SIZE])
def test_that_nmpc_recovers_from_a_half_metre_offset_within_3_s(nmpc, vehicle, size_m):
    target = np.array([0.0, 0.0, 1.5])
    plant, outputs = fly(nmpc, vehicle, size_m, (0.5, 0.0, 1.5), target, 3.0)
    assert not plant.crashed
    assert np.linalg.norm(plant.state().pos_enu_m - target) < 0.05
    assert all(o.status is ControllerStatus.OK for o in outputs)


def test_that_nmpc_respects_the_thrust_bounds_on_every_step(nmpc, vehicle, test_config):
    # A 1.5 m diagonal offset saturates the motors during the first second.
    _, outputs = fly(nmpc, vehicle, L_SIZE, (1.0, -1.0, 1.0), (0.0, 0.0, 1.5), 1.0)
    thrusts = np.array([o.thrusts_n for o in outputs])
    assert np.all(np.isfinite(thrusts))
    assert thrusts.min() >= test_config.thrust_min_n
    assert thrusts.max() <= test_config.thrust_max_n
    assert np.isclose(thrusts.max(), test_config.thrust_max_n, atol=1e-3)   # the bound was active


def test_that_nmpc_holds_position_while_morphing_with_morph_aware_parameters(nmpc, vehicle):
    provider = StageParamProvider(vehicle, mode="morph_aware", servo_sigma_s=0.15)
    target = np.array([0.0, 0.0, 1.0])
    errors = []

    def shrink(i, plant, ref):
        ref.size_m[:] = S_SIZE if i >= 50 else L_SIZE
        plant.set_size_target_m(ref.size_m[0])
        errors.append(np.linalg.norm(plant.x[0:3] - target))

    plant, outputs = fly(nmpc, vehicle, L_SIZE, tuple(target), target, 2.5, provider, shrink)  # L->S takes ~1.6 s at the servo speed limit
    assert plant.size_m == pytest.approx(S_SIZE, abs=0.005)
    assert max(errors) < 0.05
    assert all(o.status is ControllerStatus.OK for o in outputs)


def test_that_the_first_stage_rate_and_collective_thrust_are_reported(nmpc, vehicle):
    _, outputs = fly(nmpc, vehicle, L_SIZE, (0.3, 0.0, 1.0), (0.0, 0.0, 1.0), 0.2)
    out = outputs[-1]
    xs, _ = nmpc.solution
    assert out.collective_thrust_n == pytest.approx(out.thrusts_n.sum())
    np.testing.assert_allclose(out.rate_cmd_flu_rad_s, xs[1, 10:13])
    assert np.linalg.norm(out.rate_cmd_flu_rad_s) > 1e-3      # it is moving back: ω is non-trivial
    assert out.solve_ms > 0


def _hover_step(nmpc, vehicle, t_s, state=None):
    ref = hover_window(vehicle, (0.0, 0.0, 1.0), L_SIZE)
    if state is None:
        state = np.r_[0.0, 0.0, 1.0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0]
    params = StageParamProvider(vehicle, mode="frozen").stage_params(L_SIZE)
    return nmpc.step(t_s, state, ref, params)


def test_that_injected_solver_failures_give_degraded_then_failed_with_finite_thrusts(nmpc, vehicle, test_config):
    for i in range(5):
        assert _hover_step(nmpc, vehicle, i * 0.01).status is ControllerStatus.OK
    nmpc.inject_failure(test_config.max_degraded_steps + 2)
    statuses, thrusts = [], []
    for i in range(test_config.max_degraded_steps + 2):
        out = _hover_step(nmpc, vehicle, 0.05 + i * 0.01)
        statuses.append(out.status)
        thrusts.append(out.thrusts_n)
    n = test_config.max_degraded_steps
    assert statuses == [ControllerStatus.DEGRADED] * n + [ControllerStatus.FAILED] * 2
    thrusts = np.array(thrusts)
    assert np.all(np.isfinite(thrusts)) and thrusts.min() >= 0 and thrusts.max() <= test_config.thrust_max_n
    hover = hover_window(vehicle, (0, 0, 1), L_SIZE).thrusts_n[0]
    np.testing.assert_allclose(thrusts[0], hover, atol=0.5)   # the shifted hover solution
    assert _hover_step(nmpc, vehicle, 0.2).status is ControllerStatus.OK   # recovers afterwards


def test_that_a_non_finite_state_is_detected_as_a_solver_failure(nmpc, vehicle):
    _hover_step(nmpc, vehicle, 0.0)
    bad = np.r_[0.0, 0.0, np.nan, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0]
    out = _hover_step(nmpc, vehicle, 0.01, bad)
    assert out.status is ControllerStatus.DEGRADED
    assert np.all(np.isfinite(out.thrusts_n))


def test_that_a_second_construction_loads_from_the_cache_without_compiling(compiled, test_config, vehicle, caplog):
    assert compiled.build.compiled
    mtime = compiled.build.path.stat().st_mtime_ns
    with caplog.at_level(logging.INFO, logger="onboard.control.nmpc"):
        again = NmpcController(test_config, vehicle)
    assert not again.build.compiled
    assert again.build.path == compiled.build.path
    assert again.build.path.stat().st_mtime_ns == mtime
    assert not any("compil" in r.getMessage() for r in caplog.records)
    assert "compile" not in again.build.stage_s


def test_that_a_changed_problem_gets_a_new_cache_key(test_config, vehicle):
    def key(cfg, flags=TEST_FLAGS):
        return cache_key(NmpcProblem(cfg, vehicle.spin_ccw).key_material(), flags)

    base = key(test_config)
    assert key(test_config) == base
    assert key(test_config.replace(weight_pos=(100.0, 100.0, 100.0))) != base
    assert key(test_config.replace(horizon_steps=10)) != base
    assert key(test_config, ("-O3",)) != base
    assert key(test_config.replace(max_degraded_steps=7)) == base     # runtime-only setting


def test_that_the_reference_horizon_must_match_the_problem(nmpc, vehicle):
    ref = hover_window(vehicle, (0, 0, 1), L_SIZE, horizon_steps=10)
    params = StageParamProvider(vehicle, horizon_steps=10, mode="frozen").stage_params(L_SIZE)
    with pytest.raises(ConfigError, match="N=10"):
        nmpc.step(0.0, np.r_[0, 0, 1.0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0], ref, params)


def test_that_the_config_loads_from_a_toml_section_and_names_bad_fields(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[nmpc]\nweight_pos = [50.0, 50.0, 80.0]\nmax_degraded_steps = 5\n")
    cfg = NmpcConfig.from_toml(path)
    assert cfg.weight_pos == (50.0, 50.0, 80.0) and cfg.max_degraded_steps == 5
    assert cfg.weight_att == (100.0, 100.0, 100.0) and cfg.horizon_steps == 20   # Table II defaults
    path.write_text("[nmpc]\nthrust_max_n = -1.0\n")
    with pytest.raises(ConfigError, match="thrust_max_n"):
        NmpcConfig.from_toml(path)
    path.write_text("[nmpc]\nhorizon = 20\n")
    with pytest.raises(ConfigError, match="horizon"):
        NmpcConfig.from_toml(path)


def test_that_a_step_prepared_before_its_state_commands_what_the_whole_step_does(test_config, vehicle):
    """The RTI split (the service's loop prepares the QP after sending a command, solves it when
    the state comes): the same thrusts as prepare + solve in one step, to rounding."""
    cfg = test_config.replace(disturbance_observer=False)
    whole, split = NmpcController(cfg, vehicle), NmpcController(cfg, vehicle)
    plant = Plant(initial_size_m=L_SIZE, initial_pos_enu_m=(0.4, -0.2, 1.2))
    provider = StageParamProvider(vehicle, mode="frozen")
    ref = hover_window(vehicle, np.array([0.0, 0.0, 1.5]), L_SIZE)
    with pytest.raises(RuntimeError):
        split.feedback(plant.state().vector())        # nothing prepared
    worst = 0.0
    for i in range(150):
        params = provider.stage_params(plant.state().size_m, ref.size_m)
        split.prepare(i * 0.01, ref, params)          # before the state is known
        st = plant.state()
        a = whole.step(i * 0.01, st.vector(), ref, params)
        b = split.feedback(st.vector())
        assert a.status is b.status is ControllerStatus.OK
        worst = max(worst, float(np.abs(a.thrusts_n - b.thrusts_n).max()))
        assert 0.0 < b.feedback_ms <= b.solve_ms
        plant.set_thrust_command_n(b.thrusts_n)
        for _ in range(PLANT_STEPS_PER_CONTROL):
            plant.step()
    assert worst < 1e-9
    assert np.linalg.norm(plant.state().pos_enu_m - [0.0, 0.0, 1.5]) < 0.1
