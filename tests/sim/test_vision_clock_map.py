"""The sim maps a vision sample's autopilot-clock stamp onto sim time (they drift apart when the
host is slow): exact on the recorded steps, linear between them, slope 1 outside the record."""
import types

import numpy as np
import pytest

from sim.vehicle import SimVehicle


def _vehicle_with_clock(n_steps: int, rng) -> types.SimpleNamespace:
    v = types.SimpleNamespace(_now_s=-1.0, _clock_map=np.full((2, 1024), np.nan), _clock_i=0)
    wall = sim = 0.0
    for _ in range(n_steps):
        wall += 0.002 + abs(rng.normal(0.0, 0.002))     # the host is late now and then
        sim += 0.002
        v._clock_map[:, v._clock_i] = (wall, sim)
        v._clock_i = (v._clock_i + 1) % 1024
    return v


@pytest.mark.parametrize("n_steps", [1, 10, 1023, 1024, 5000])
def test_that_a_vision_stamp_maps_onto_sim_time_by_the_recorded_clock_pairs(n_steps):
    rng = np.random.default_rng(n_steps)
    v = _vehicle_with_clock(n_steps, rng)
    ok = np.isfinite(v._clock_map[0])
    order = np.argsort(v._clock_map[0][ok])
    wall, sim = v._clock_map[0][ok][order], v._clock_map[1][ok][order]
    for k in range(0, wall.size, max(1, wall.size // 50)):          # exact on the record
        assert SimVehicle._sim_time_at(v, wall[k]) == pytest.approx(sim[k], abs=1e-12)
    for _ in range(50):                                              # linear between
        t = rng.uniform(wall[0], wall[-1])
        assert SimVehicle._sim_time_at(v, t) == pytest.approx(np.interp(t, wall, sim), abs=1e-12)
    assert SimVehicle._sim_time_at(v, wall[-1] + 0.05) == pytest.approx(sim[-1] + 0.05)   # newer: slope 1
    assert SimVehicle._sim_time_at(v, wall[0] - 0.3) == pytest.approx(sim[0] - 0.3)       # older: slope 1


def test_that_without_a_record_the_stamp_maps_to_now():
    v = types.SimpleNamespace(_now_s=4.2, _clock_map=np.full((2, 1024), np.nan), _clock_i=0)
    assert SimVehicle._sim_time_at(v, 100.0) == 4.2
