"""The mechanism model and the stepped (non-real-time) core: fast, in-process."""
import numpy as np
import pytest

from onboard.servo import protocol as p
from sim.servo_board import MechanicsParams, ServoCoreSim, ServoMechanics

from .fit import tail_time_constant_s

SIGMA_S = p.BoardConfig().sigma_s


def run(sim: ServoCoreSim, target_m: float, duration_s: float, command_period_s: float = 0.05):
    """Command target_m periodically (as the onboard service does) and record (t, L)."""
    t, size, every = [], [], round(command_period_s / 0.0025)
    for i in range(round(duration_s / 0.0025)):
        if i % every == 0:
            sim.command_target_size_m(target_m)
        sim.step(0.0025)
        sim.read_tx()
        t.append(i * 0.0025)
        size.append(sim.size_m)
    return np.array(t), np.array(size)


@pytest.fixture
def sim(firmware_build):
    s = ServoCoreSim()
    s.step(0.05)
    yield s
    s.core.close()


def test_that_springs_are_relaxed_at_l_size_and_loaded_at_s_size():
    m = ServoMechanics()
    assert m.cord_tension_n() == 0.0
    s = ServoMechanics(initial_size_m=0.284)
    assert s.cord_tension_n() == pytest.approx(86.8 * 0.130)


def test_that_a_small_step_is_first_order_with_sigma(sim):
    run(sim, 0.30, 2.5)
    t, size = run(sim, 0.305, 1.0)
    tau = tail_time_constant_s(t, size, 0.305, err_hi_m=0.004, err_lo_m=0.0003)
    assert abs(tau - SIGMA_S) / SIGMA_S < 0.2
    t63 = t[np.argmax(size >= 0.30 + 0.005 * (1 - np.exp(-1)))]
    assert abs(t63 - SIGMA_S) / SIGMA_S < 0.2


def test_that_a_large_step_is_rate_limited_by_the_servo_speed(sim):
    t, size = run(sim, 0.284, 2.5)
    rate = np.abs(np.diff(size) / np.diff(t))
    v_max = MechanicsParams().size_rate_max_m_s
    assert 0.85 * v_max < rate.max() <= v_max * 1.001
    assert abs(size[-1] - 0.284) < 0.0005


def test_that_an_obstruction_stops_contraction_and_the_servo_stalls_against_it(sim):
    sim.set_obstruction_min_size_m(0.35)
    t, size = run(sim, 0.30, 2.5)
    assert size.min() >= 0.35 - 1e-9 and abs(size[-1] - 0.35) < 1e-6
    assert sim.mechanics.stalled
    assert sim.mechanics.cord_tension_n() == pytest.approx(3.43 / 0.040)  # full stall torque
    st = sim.state()
    assert st.target_um == 300_000 and st.flag_set & p.StateFlag.SATURATED
    t, size = run(sim, 0.40, 2.5)  # expanding releases the object
    assert abs(size[-1] - 0.40) < 0.0005 and not sim.mechanics.stalled


def test_that_a_watchdog_trip_in_the_stepped_core_never_opens_the_ring(sim):
    sim.command_target_size_m(0.30)
    sizes = []
    for _ in range(800):  # 2 s
        sim.step(0.0025)
        sizes.append(sim.size_m)
    st = sim.state()
    assert st.watchdog_hold and st.watchdog_trips == 1
    assert max(np.diff(sizes)) < 2e-5  # never expands
    assert sizes[-1] > 0.35  # it held long before reaching 0.30
