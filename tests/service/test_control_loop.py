"""The onboard control loop in-process (onboard/service/loop.py): phase machine, fallback
switch, dropout → land, low battery, yield to an override, the deadline rules, and the step on
the state's clock.

Most tests run the loop's own ``run()`` in simulated time: a fake autopilot owns a fake clock and
the truth plant (sim.plant); ``wait_state`` advances the clock to the next state (every 10 ms),
so a 10 s flight takes well under a second and every timing is exact. Blocking commands run
inline. The last tests run in real time through the real MAVLink port adapter over a fake link.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from onboard.control.base import ControllerStatus, ControlOutput
from onboard.control.factory import make_controller
from onboard.control.nmpc.stage_params import StageParamProvider
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.schemas import Hold, Land, Mission, Takeoff
from onboard.missions.executor import MissionExecutor
from onboard.model import VehicleModel
from onboard.model.allocation import motor_command_to_thrust
from onboard.service.loop import ControlLoop, ControlStack, FlightPhase, LoopConfig, LoopEvent, LoopPorts
from onboard.service.ports import StateEstimate
from sim.plant import Plant, PlantConfig

STATE_PERIOD_S = 0.01


class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class FakeAutopilot:
    """A PX4-like autopilot in simulated time around the truth plant: states every
    ``state_period_s`` (none while ``dropout``), motor commands to thrusts while armed."""

    def __init__(self, model: VehicleModel, clock: FakeClock, state_period_s: float = STATE_PERIOD_S):
        self.model = model
        self.clock = clock
        self.period = state_period_s
        self.plant = Plant(PlantConfig(dt_s=0.005), initial_size_m=model.size_max_m, initial_pos_enu_m=(0.0, 0.0, 0.0))
        self.t_plant = clock.t
        self.next_state_t = clock.t + state_period_s
        self.state: StateEstimate | None = None
        self.armed = False
        self.offboard = False
        self.battery = 1.0
        self.dropout = False
        self.skip_next_state = False
        self.sent: list[tuple[float, np.ndarray]] = []
        self.calls: list[str] = []
        self.call_t: dict[str, float] = {}
        self.top_rpm = model.motor_top_speed_rpm()
        self.k_t = model.config.rotor.k_t_n_per_rpm2
        self._publish()

    # the fake world
    def _advance_plant(self, t: float) -> None:
        dt = self.plant.config.dt_s
        while self.t_plant + dt <= t + 1e-12:
            self.plant.step()
            self.t_plant += dt

    def _publish(self) -> None:
        s = self.plant.state()
        self.state = StateEstimate(self.clock.t, s.pos_enu_m.copy(), s.vel_enu_m_s.copy(), s.quat_wxyz.copy(),
                                   s.rate_flu_rad_s.copy())

    # AutopilotPort
    def latest_state(self):
        return self.state

    def wait_state(self, newer_than_s: float, timeout_s: float):
        if self.state is not None and self.state.t_rx_s > newer_than_s:
            return self.state
        deadline = self.clock.t + timeout_s
        while self.next_state_t <= deadline + 1e-12:
            if self._next_state():
                return self.state
        self.clock.t = deadline
        self._advance_plant(deadline)
        return None

    def _next_state(self) -> bool:
        t = self.next_state_t
        self.next_state_t += self.period
        self.clock.t = t
        self._advance_plant(t)
        if self.dropout or self.skip_next_state:
            self.skip_next_state = False
            return False
        self._publish()
        return True

    def is_armed(self):
        return self.armed

    def is_offboard(self):
        return self.offboard

    def on_ground(self):
        return self.plant.state().pos_enu_m[2] < 0.02

    def battery_remaining_frac(self):
        return self.battery

    def crash_reason(self):
        return None

    def arm(self, timeout_s):
        self.calls.append("arm")
        self.call_t["arm"] = self.clock.t
        self.armed = True

    def disarm(self, timeout_s):
        self.calls.append("disarm")
        self.call_t["disarm"] = self.clock.t
        self.armed = False
        self.offboard = False
        self.plant.set_thrust_command_n(np.zeros(4))

    def kill(self, timeout_s):
        self.calls.append("kill")
        self.call_t["kill"] = self.clock.t
        self.armed = self.offboard = False
        self.plant.set_thrust_command_n(np.zeros(4))

    def land(self, timeout_s):
        self.calls.append("land")
        self.call_t["land"] = self.clock.t
        self.offboard = False

    def set_offboard(self, timeout_s):
        self.calls.append("offboard")
        self.call_t["offboard"] = self.clock.t
        self.offboard = True

    def send_motor_commands(self, command):
        self.sent.append((self.clock.t, np.array(command)))
        if self.armed and self.offboard:
            self.plant.set_thrust_command_n(motor_command_to_thrust(command, self.k_t, self.top_rpm))

    def send_rate_setpoint(self, rate, thrust):
        raise AssertionError("the tests fly in motors mode")

    def stats(self):
        return {"state": "connected"}

    def close(self):
        pass


class _Done:
    def is_alive(self):
        return False


def inline_commander(name, fn):
    fn()
    return _Done()


class FailingController:
    """A real controller that reports FAILED from its ``fail_from``-th step on."""

    def __init__(self, inner, fail_from: int):
        self.inner, self.fail_from, self.steps = inner, fail_from, 0
        self.name = "nmpc"

    def reset(self):
        self.inner.reset()

    def step(self, t_s, state, ref, params):
        self.steps += 1
        if self.steps >= self.fail_from:
            return ControlOutput(np.full(4, np.nan), ControllerStatus.FAILED)
        return self.inner.step(t_s, state, ref, params)


class SlowController:
    """A real controller whose ``slow_at``-th step takes ``cost_s`` of the fake clock."""

    def __init__(self, inner, clock: FakeClock, slow_at: int, cost_s: float):
        self.inner, self.clock, self.slow_at, self.cost_s, self.steps = inner, clock, slow_at, cost_s, 0
        self.name = inner.name

    def reset(self):
        self.inner.reset()

    def step(self, t_s, state, ref, params):
        self.steps += 1
        if self.steps == self.slow_at:
            self.clock.t += self.cost_s
        return self.inner.step(t_s, state, ref, params)


class Rig:
    def __init__(self, controller=None, state_period_s=STATE_PERIOD_S, **config):
        self.model = model = VehicleModel.default()
        self.clock = FakeClock()
        self.ap = FakeAutopilot(model, self.clock, state_period_s)
        self.events: list[tuple[LoopEvent, str]] = []
        self.logged: list[str] = []
        self.mission_events = []
        self.executor = MissionExecutor(model, VehicleLimits(), Geofence(), self.mission_events.append, "rr-test")
        main = controller(model, self.clock) if controller else make_controller("lqr", model)
        stack = ControlStack(model=model, controller=main, fallback=make_controller("pid", model, as_fallback=True),
                             stage_params=StageParamProvider(model), executor=self.executor)
        self.telemetry = []
        ports = LoopPorts(autopilot=self.ap, flightlog=self, events=lambda k, m, d: self.events.append((k, m)),
                          telemetry=self.telemetry.append, commander=inline_commander)
        self.loop = ControlLoop(LoopConfig(outbox_threads=False, **config), ports, stack, clock=self.clock)

    def log(self, topic, t_s, fields):       # the flight-log port
        self.logged.append(topic)

    def submit(self, *steps):
        est = self.ap.latest_state()
        reply = self.executor.submit(Mission("m1", list(steps)), self.loop.vehicle_snapshot(self.clock(), est))
        assert reply.accepted, reply.reasons

    def kinds(self):
        return [k.value for k, _ in self.events]


def _run(rig: Rig, predicate, max_s: float, label: str) -> None:
    """Run ``rig.loop.run()`` in simulated time until ``predicate()`` or ``max_s``; the phase is
    kept (``run`` ends in STOPPED)."""
    t_end = rig.clock() + max_s
    holder = {}

    def stop_when():
        holder["phase"] = rig.loop.phase
        return predicate() or rig.clock() > t_end

    rig.loop.stop_when = stop_when
    rig.loop.run()
    rig.loop.phase = holder.get("phase", rig.loop.phase)
    rig.loop.stop_when = None
    assert predicate(), f"{label} not reached within {max_s} s (phase {rig.loop.phase}, events {rig.kinds()})"


def _run_for(rig: Rig, seconds: float) -> None:
    t_end = rig.clock() + seconds
    _run(rig, lambda: rig.clock() >= t_end, seconds + 0.1, f"{seconds} s")


def fly_to_hover(rig: Rig, altitude_m: float = 0.6, hold_s: float = 30.0) -> None:
    rig.submit(Takeoff(altitude_m=altitude_m), Hold(duration_s=hold_s), Land())
    _run(rig, lambda: rig.loop.phase is FlightPhase.FLYING and rig.ap.plant.state().pos_enu_m[2] > altitude_m - 0.1,
         8.0, "hovering")


def test_that_a_mission_goes_idle_starting_flying_and_back_to_idle_when_it_lands():
    rig = Rig()
    rig.submit(Takeoff(altitude_m=0.5), Hold(duration_s=0.2), Land())
    phases = []
    _run(rig, lambda: phases.append(rig.loop.phase) or (FlightPhase.FLYING in phases and rig.loop.phase is FlightPhase.IDLE),
         25.0, "landed and idle")
    seen = [p for i, p in enumerate(phases) if i == 0 or phases[i - 1] is not p]
    assert seen == [FlightPhase.IDLE, FlightPhase.STARTING, FlightPhase.FLYING, FlightPhase.IDLE], seen
    assert rig.ap.calls == ["arm", "offboard", "disarm"]
    assert rig.kinds() == [LoopEvent.FLYING.value, LoopEvent.LANDED.value]
    assert rig.executor.status().state.value == "completed"
    # The stream ran before the switch to offboard (the autopilot needs it) and never paused.
    first_offboard_cmd = next(i for i, (t, c) in enumerate(rig.ap.sent) if np.any(c > 0))
    assert first_offboard_cmd >= rig.loop.config.setpoints_before_offboard
    gaps = np.diff([t for t, _ in rig.ap.sent])
    assert gaps.max() <= rig.loop.config.deadline_s + 1e-9
    assert rig.loop.stats.deadline_misses == 0 and rig.loop.stats.predicted_steps == 0
    assert "/solver" in rig.logged and "/events" in rig.logged
    # Telemetry at its rate (20 Hz of simulated time), each sample with the step's reference.
    span_s = rig.ap.sent[-1][0] - rig.ap.sent[0][0]
    assert len(rig.telemetry) == pytest.approx(span_s / rig.loop.config.telemetry_period_s, rel=0.05)
    sample = rig.telemetry[-1]
    assert sample.reference is not None and sample.controller == "lqr" and sample.snapshot.t_s <= rig.clock()


def test_that_steps_run_on_the_states_clock_with_predicted_steps_and_misses_counted():
    rig = Rig(controller=lambda model, clock: SlowController(make_controller("lqr", model), clock, 20, 0.006))
    fly_to_hover(rig)
    st = rig.loop.stats
    # One step per state, its command out at the state's time (simulated: computing takes none) ...
    period = st.period_ms.values()[-100:]
    np.testing.assert_allclose(period, STATE_PERIOD_S * 1e3, atol=1e-6)
    assert np.all(st.latency_ms.values()[-100:] == 0.0)
    # ... except the one step that took 6 ms: a late command (and 16 ms since the previous one),
    # one deadline miss.
    assert st.late_commands == 1 and st.command_gaps == 1 and st.deadline_misses == 1
    assert st.latency_ms.values().max() == pytest.approx(6.0)
    # A state that does not come: a step on the predicted state before the deadline, no miss.
    before = (st.predicted_steps, st.deadline_misses, len(rig.ap.sent))
    rig.ap.skip_next_state = True
    _run_for(rig, 0.3)
    assert st.predicted_steps == before[0] + 1
    assert st.deadline_misses == before[1]
    gaps = np.diff([t for t, _ in rig.ap.sent[before[2] - 1:]])
    assert gaps.max() == pytest.approx(rig.loop.config.predict_after_s)
    assert rig.loop.compensator.last_horizon_s > 0.0


def test_that_a_flying_nmpc_step_meets_a_qp_prepared_before_its_state_and_a_late_state_re_prepares_it():
    rig = Rig(controller=lambda model, clock: make_controller("nmpc", model), replan_after_s=0.001)
    fly_to_hover(rig)
    st = rig.loop.stats
    # Every flying step solved a QP built after the previous command, for the step one period on
    # (the first one too: the switch to offboard is seen after a command, and prepared for).
    assert st.unprepared_steps == 0 and st.replanned_steps == 0
    assert rig.loop.controller.prepared_for_s == pytest.approx(rig.ap.latest_state().t_rx_s + STATE_PERIOD_S)
    # The stream's phase jumps 2 ms late: that one step is re-prepared at its real time.
    rig.ap.next_state_t += 0.002
    _run_for(rig, 0.2)
    assert st.replanned_steps == 1 and st.unprepared_steps == 0
    assert st.deadline_misses == 0
    assert abs(rig.ap.plant.state().pos_enu_m[2] - 0.6) < 0.1


def test_that_states_faster_than_the_period_give_at_most_one_step_per_period():
    rig = Rig(state_period_s=1 / 120)
    _run_for(rig, 2.0)
    st = rig.loop.stats
    span_s = st.period_ms.values().sum() / 1e3
    assert st.steps <= span_s / 0.01 + 2
    assert st.steps >= 0.9 * span_s / 0.01
    assert st.period_ms.values().min() >= 5.0 - 1e-6
    assert st.deadline_misses == 0


def test_that_the_fallback_takes_over_in_the_same_step_when_the_controller_fails():
    rig = Rig(controller=lambda model, clock: FailingController(make_controller("lqr", model), fail_from=100))
    fly_to_hover(rig)
    assert rig.loop.active_controller == "pid"
    assert LoopEvent.FALLBACK.value in rig.kinds()
    st = rig.loop.stats
    assert st.fallback_steps > 0 and st.deadline_misses == 0
    # Every step streamed a command: no gap where the NMPC failed.
    gaps = np.diff([t for t, _ in rig.ap.sent])
    assert gaps.max() <= rig.loop.config.period_s + 1e-9
    assert abs(rig.ap.plant.state().pos_enu_m[2] - 0.6) < 0.1


def test_that_a_long_state_dropout_stops_the_stream_and_lands():
    rig = Rig()
    fly_to_hover(rig)
    n_sent = len(rig.ap.sent)
    t_lost = rig.ap.state.t_rx_s
    rig.ap.dropout = True
    _run(rig, lambda: rig.loop.phase is FlightPhase.LANDING, 2.0, "landing")
    # Streaming stopped within the state timeout (predicted steps bridge only that long) ...
    late = [t for t, _ in rig.ap.sent[n_sent:] if t > t_lost + rig.loop.config.state_timeout_s]
    assert late == []
    # ... and after state_dropout_land_s the autopilot was told to land.
    assert rig.ap.calls[-1] == "land"
    cfg = rig.loop.config
    assert rig.ap.call_t["land"] - t_lost == pytest.approx(cfg.state_timeout_s + cfg.state_dropout_land_s, abs=0.025)
    assert rig.executor.status().state.value == "aborted"
    # The state comes back: the loop does not take the vehicle back while it lands.
    rig.ap.dropout = False
    n_sent = len(rig.ap.sent)
    _run(rig, lambda: LoopEvent.STATE_RESTORED.value in rig.kinds() and rig.clock() - t_lost > 2.5, 2.0, "restored")
    assert rig.loop.phase is FlightPhase.LANDING and len(rig.ap.sent) == n_sent


def test_that_a_short_dropout_holds_and_resumes_the_stream_and_an_estop_ends_it():
    rig = Rig()
    fly_to_hover(rig)
    rig.ap.dropout = True
    _run_for(rig, 0.3)
    rig.ap.dropout = False
    n_sent = len(rig.ap.sent)
    _run(rig, lambda: len(rig.ap.sent) > n_sent + 10, 1.0, "streaming again")
    assert rig.loop.phase is FlightPhase.FLYING and "land" not in rig.ap.calls
    assert rig.loop.stats.state_dropouts == 1
    rig.loop.estop("test")
    n_sent = len(rig.ap.sent)
    _run_for(rig, 0.2)
    assert rig.ap.calls[-1] == "kill" and len(rig.ap.sent) == n_sent
    assert rig.kinds()[-1] == LoopEvent.ESTOP.value
    assert rig.executor.status().state.value == "aborted"


def test_that_low_battery_aborts_the_mission_and_lands_once():
    rig = Rig()
    fly_to_hover(rig)
    rig.ap.battery = 0.1
    _run(rig, lambda: rig.loop.phase is FlightPhase.LANDING, 0.5, "landing")
    assert rig.ap.calls.count("land") == 1
    assert any("low battery" in m for k, m in rig.events if k is LoopEvent.FAULT)
    assert rig.executor.status().state.value == "aborted"
    n_sent = len(rig.ap.sent)
    _run_for(rig, 0.3)
    assert len(rig.ap.sent) == n_sent     # it lands on its own: we stream nothing


def test_that_the_loop_yields_when_someone_else_takes_the_vehicle_out_of_offboard():
    rig = Rig()
    fly_to_hover(rig)
    rig.ap.offboard = False        # e.g. the ground station's safety link switched to HOLD
    t0 = rig.clock()
    _run(rig, lambda: rig.loop.phase is FlightPhase.LANDING, 2.0, "yielded")
    t_override = next(t for t, kind, _ in rig.loop.events if kind == LoopEvent.OVERRIDE.value)
    assert t_override - t0 == pytest.approx(rig.loop.config.override_grace_s, abs=0.015)
    assert rig.kinds()[-1] == LoopEvent.OVERRIDE.value
    n_sent = len(rig.ap.sent)
    _run_for(rig, 0.5)
    assert len(rig.ap.sent) == n_sent and "land" not in rig.ap.calls   # the autopilot has it


# ------------------------------------------------------------------ real time, real port adapter
from sim.bench.loop import HoverLink  # noqa: E402  (the bench's link stand-in)


class FakeLink(HoverLink):
    """What AutopilotPortAdapter needs of a MavlinkLink (the bench's stand-in, sim/bench/loop.py):
    a thread publishes a state every 10 ms at its own phase; commands are stamped on arrival."""

    def __init__(self):
        from onboard.mavlink.link import AutopilotStatus

        super().__init__(status=AutopilotStatus(), pos_enu_m=(0.0, 0.0, 0.0))
        self.sent: list[float] = []

    def send_motor_commands(self, cmd):
        self.sent.append(time.monotonic())


def _real_time_loop():
    from onboard.mavlink.port import AutopilotPortAdapter

    model = VehicleModel.default()
    link = FakeLink()
    ap = AutopilotPortAdapter(link)
    executor = MissionExecutor(model, VehicleLimits(), Geofence(), lambda e: None, "rr-rt")
    stack = ControlStack(model=model, controller=make_controller("lqr", model), fallback=make_controller("pid", model),
                         stage_params=StageParamProvider(model), executor=executor)
    loop = ControlLoop(LoopConfig(), LoopPorts(autopilot=ap), stack)
    return loop, link


def test_that_the_step_follows_the_state_with_a_latency_far_below_the_period():
    loop, link = _real_time_loop()
    link.start()
    runner = threading.Thread(target=loop.run, kwargs={"max_duration_s": 2.0}, daemon=True)
    runner.start()
    runner.join(10.0)
    link.stop()
    assert not runner.is_alive()
    latency = loop.stats.latency_ms.values()[20:]
    assert latency.size > 100
    # A loop on its own 10 ms clock waits 0-10 ms for each state (median ~5 ms); stepping on the
    # state, what is left is the wake-up and the step itself (~0.3 ms idle, ~1 ms on a loaded
    # 2-core machine).
    assert np.median(latency) < 2.5, np.percentile(latency, [50, 90, 99])


def test_that_the_stream_stops_when_the_loop_stops():
    loop, link = _real_time_loop()
    link.start()
    runner = threading.Thread(target=loop.run, daemon=True)
    runner.start()
    time.sleep(0.3)
    assert len(link.sent) > 10
    loop.stop()
    runner.join(2.0)
    stopped = time.monotonic()
    time.sleep(0.2)
    link.stop()
    assert not runner.is_alive()
    assert [t for t in link.sent if t > stopped] == []          # nobody else re-sends
    assert loop.phase is FlightPhase.STOPPED
