"""The control loop of the onboard service: one step per state estimate, on the state's clock.

Each step runs when a new state estimate arrives (as PX4's rate controller runs on each gyro
sample), at most one step per control period: newest state → reference from the mission
executor → stage parameters (measured size now, the predicted size along the horizon) → NMPC (or
the fallback), fed the state predicted to when its command acts (onboard/control/delay.py) →
motor or rate commands, streamed by this loop itself (never re-sent by another thread: if the
loop stops, the stream stops and the autopilot's offboard-loss failsafe fires) → size target to
the servo board.

The period is a deadline: without a new state by ``deadline_s - step_budget_s`` after the last
step, the loop steps on the predicted state and counts it (``predicted_steps``). A deadline miss
is a command sent more than ``late_command_s`` after its state, or no command within
``deadline_s`` of the previous one.

Nothing slow runs on the loop's thread: the flight log (building the messages, encoding) and the
telemetry and event publishing (Zenoh) are jobs posted to bounded outboxes (onboard/service/
outbox.py) with drop counters; blocking commands (arming, mode changes: they wait for ACKs) run
on a commander thread so that the stream never pauses; with ``manage_gc`` the garbage collector
runs between steps, never inside one. Every time comes from the injected ``clock``.
"""
from __future__ import annotations

import dataclasses
import enum
import gc
import logging
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from onboard.control.base import ControllerStatus, ControlOutput, ReferenceWindow
from onboard.control.delay import DelayCompensatedController, DelayCompensator, shift_reference
from onboard.control.kernels import warm_up
from onboard.model import VehicleModel
from onboard.model.allocation import thrust_to_motor_command
from onboard.service.outbox import Outbox
from onboard.service.realtime import boost_this_thread, set_this_thread_priority
from onboard.service.ports import AutopilotPort, ServoPort, StateEstimate, VehicleSnapshot

log = logging.getLogger(__name__)

_SWITCH_INTERVAL_S = 0.0005
HEALTH_PERIOD_S = 0.05   # motor health check period (each check is ~0.3 ms of numpy)


class FlightPhase(enum.Enum):
    IDLE = "idle"                  # on the ground, disarmed; streaming idle setpoints
    STARTING = "starting"          # arming and switching to offboard (commander thread)
    FLYING = "flying"
    LANDING = "landing"            # autopilot LAND after a failsafe
    KILLED = "killed"              # e-stop
    STOPPED = "stopped"


class LoopEvent(str, enum.Enum):
    """What the loop reports (flight log ``/events``, status file, the ground station's faults)."""

    FLYING = "flying"                  # armed and in offboard
    LANDED = "landed"
    DISARMED = "disarmed"
    OVERRIDE = "override"              # the autopilot left offboard: we stop streaming
    FAULT = "fault"
    FALLBACK = "fallback"              # the fallback controller took over
    MOTOR_DEGRADED = "motor_degraded"
    FAULT_INJECTED = "fault_injected"
    MODEL_UPDATE = "model_update"      # payload changed the controller model
    STATE_RESTORED = "state_restored"
    ESTOP = "estop"
    GS_LOST = "gs_lost"
    GS_BACK = "gs_back"


#: Events the operator sees as faults (the rest stay in the flight log).
FAULT_EVENTS = frozenset({LoopEvent.FAULT, LoopEvent.FALLBACK, LoopEvent.MOTOR_DEGRADED, LoopEvent.ESTOP,
                          LoopEvent.GS_LOST})


@dataclass(frozen=True)
class LoopConfig:
    """Everything the loop is tuned by (SI units). :meth:`from_service` maps the service's TOML."""

    offboard_mode: str = "motors"          # "motors" | "rates"
    period_s: float = 0.01                 # control period: at most one step per period
    deadline_s: float = 0.015              # no command for this long = a deadline miss
    step_budget_s: float = 0.003           # a predicted step starts this long before the deadline
    late_command_s: float = 0.005          # command sent later than this after its state = a miss
    replan_after_s: float = 0.003          # a state this much later than the step prepared for: re-prepare
    state_timeout_s: float = 0.1           # no state for this long = dropout (streaming stops)
    command_timeout_s: float = 1.5         # arm / mode / land / kill, retries included
    low_battery_frac: float = 0.15
    telemetry_period_s: float = 0.05
    servo_period_s: float = 0.05           # keepalive of the size target (the board's watchdog)
    state_dropout_land_s: float = 1.0
    override_grace_s: float = 1.0          # not in offboard for this long while armed = override
    setpoints_before_offboard: int = 30    # the autopilot wants a live stream before the switch
    stream_start_timeout_s: float = 2.0
    nmpc_failure_after_s: float | None = None   # fault injection (HIL tests)
    nmpc_failure_steps: int = 10
    delay_compensation: bool = True
    actuation_delay_s: float = 0.0
    manage_gc: bool = False                # gc.freeze + collection between steps, a short GIL
                                           # switch interval (the service: the process is ours)
    outbox_threads: bool = True            # False: log/publish jobs run inline (simulated-time tests)
    log_queue: int = 4096
    publish_queue: int = 256
    stats_keep: int = 20000

    def __post_init__(self):
        if self.offboard_mode not in ("motors", "rates"):
            raise ValueError(f"offboard_mode must be 'motors' or 'rates', got {self.offboard_mode!r}")
        for name in ("period_s", "deadline_s", "late_command_s", "state_timeout_s", "command_timeout_s",
                     "telemetry_period_s", "servo_period_s", "state_dropout_land_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"loop {name} must be > 0, got {value!r}")
        if not (math.isfinite(self.replan_after_s) and 0 <= self.replan_after_s <= self.period_s):
            raise ValueError(f"loop replan_after_s must be in [0, period_s], got {self.replan_after_s!r}")
        if not 0 <= self.step_budget_s < self.deadline_s - self.period_s / 2:
            raise ValueError("loop step_budget_s must leave the deadline at least half a period after a step")

    @property
    def predict_after_s(self) -> float:
        """No new state this long after a step: step on the predicted state."""
        return self.deadline_s - self.step_budget_s

    @classmethod
    def from_service(cls, cfg, mavlink_section, link_cfg) -> "LoopConfig":
        """From the service's :class:`~onboard.service.config.ServiceConfig`, its ``[mavlink]``
        section and the link's config (the command timeout covers the link's retries)."""
        control, mission, faults = cfg.control, cfg.mission, cfg.faults
        return cls(
            offboard_mode=mavlink_section.offboard_mode, period_s=control.period_s,
            deadline_s=1.5 / control.rate_hz, step_budget_s=min(0.003, 0.3 / control.rate_hz),
            state_timeout_s=mavlink_section.state_timeout_s,
            command_timeout_s=link_cfg.command_timeout_s * (link_cfg.command_retries + 1),
            low_battery_frac=mission.low_battery_frac, telemetry_period_s=1.0 / mission.telemetry_rate_hz,
            servo_period_s=1.0 / cfg.servo.keepalive_hz, state_dropout_land_s=mission.state_dropout_land_s,
            nmpc_failure_after_s=faults.nmpc_failure_after_s, nmpc_failure_steps=faults.nmpc_failure_steps,
            delay_compensation=control.delay_compensation, actuation_delay_s=control.actuation_delay_s,
            manage_gc=True)


@dataclass
class ControlStack:
    """What computes the commands: the model, the controller and its fallback, the stage
    parameters and the mission executor (the reference)."""

    model: VehicleModel
    controller: object
    fallback: object
    stage_params: object
    executor: object


@dataclass
class _Plan:
    """A step prepared before its state came: for a step starting at ``t_now_s``."""

    t_now_s: float
    snap: object                 # the VehicleSnapshot the mission advanced on
    ref: ReferenceWindow         # sampled at t_now_s
    params: np.ndarray           # (N+1, N_PARAMS) stage parameters
    flying: bool                 # the controller was prepared (FLYING)


@dataclass
class TelemetrySample:
    """Handed to the telemetry port (on the publishing thread) every ``telemetry_period_s``."""

    snapshot: VehicleSnapshot     # of the step
    output: ControlOutput
    controller: str               # the active one
    reference: object = None      # the step's ReferenceWindow


@dataclass
class LoopPorts:
    """The loop's view of the world. ``flightlog``: ``log(topic, t_s, fields)`` (called on the
    log thread); ``telemetry(TelemetrySample)`` and ``events(LoopEvent, message, data)`` on the
    publishing thread; ``commander(name, fn)`` runs a blocking command and returns something with
    ``is_alive()`` (default: a daemon thread)."""

    autopilot: AutopilotPort
    servo: ServoPort | None = None
    flightlog: object | None = None
    telemetry: Callable[[TelemetrySample], None] | None = None
    events: Callable[[LoopEvent, str, dict], None] | None = None
    commander: Callable[[str, Callable[[], None]], object] | None = None


def _thread_commander(name: str, fn: Callable[[], None]) -> threading.Thread:
    thread = threading.Thread(target=fn, name=name, daemon=True)
    thread.start()
    return thread


class Ring:
    """The newest ``n`` floats, preallocated (the loop appends without allocating)."""

    def __init__(self, n: int):
        self._a = np.full(max(1, int(n)), np.nan)
        self._i = 0
        self._count = 0

    def add(self, value: float) -> None:
        self._a[self._i] = value
        self._i = (self._i + 1) % self._a.size
        if self._count < self._a.size:
            self._count += 1

    def __len__(self) -> int:
        return self._count

    def last(self) -> float | None:
        return float(self._a[self._i - 1]) if self._count else None

    def values(self) -> np.ndarray:
        """Oldest first (a copy)."""
        if self._count < self._a.size:
            return self._a[:self._count].copy()
        return np.roll(self._a, -self._i)


@dataclass
class LoopStats:
    steps: int = 0
    deadline_misses: int = 0
    late_commands: int = 0            # sent > late_command_s after their state
    command_gaps: int = 0             # > deadline_s between two commands while streaming
    predicted_steps: int = 0          # stepped on the predicted state (no new one in time)
    unprepared_steps: int = 0         # flying steps with nothing prepared: the whole step after the state
    replanned_steps: int = 0          # the state came > replan_after_s after the time prepared for
    fallback_steps: int = 0
    state_dropouts: int = 0
    setpoints_sent: int = 0
    gc_collections: int = 0
    keep: int = 20000
    step_ms: Ring = None              # whole step (state in → command out, log posted, next prepared)
    prepare_ms: Ring = None           # of it, after the command went out (supervision, log, next step)
    period_ms: Ring = None            # between step starts
    latency_ms: Ring = None           # state receive → command sent (steps on a new state)

    def __post_init__(self):
        self.step_ms = self.step_ms or Ring(self.keep)
        self.prepare_ms = self.prepare_ms or Ring(self.keep)
        self.period_ms = self.period_ms or Ring(self.keep)
        self.latency_ms = self.latency_ms or Ring(self.keep)


class ControlLoop:
    """Owns the control stream. ``run()`` blocks until ``stop()`` (thread-safe)."""

    def __init__(self, config: LoopConfig, ports: LoopPorts, stack: ControlStack,
                 clock: Callable[[], float] = time.monotonic):
        """``clock`` is the loop's only source of time (tests inject a simulated one; waiting is
        the autopilot port's ``wait_state``)."""
        from onboard.service.health import MotorHealthMonitor

        self.config = config
        self.ports = ports
        self.model = stack.model
        self.executor = stack.executor
        self.stage_params = stack.stage_params
        self.autopilot = ports.autopilot
        self.servo = ports.servo
        self.clock = clock
        self.scene = None   # a SceneLog (onboard/service/scene_log.py): the 3D scene in the flight log (log thread)
        self.compensator = DelayCompensator(stack.model, actuation_delay_s=config.actuation_delay_s,
                                            send_latency_s=0.0005)
        on = config.delay_compensation
        self.controller = DelayCompensatedController(stack.controller, self.compensator, enabled=on)
        self.fallback = DelayCompensatedController(stack.fallback, self.compensator, enabled=on)
        # the reference-math kernels built now: a first use costs 15-120 ms, never inside a step
        warm_up(getattr(stack.stage_params, "horizon_steps", 20) + 1)
        self.phase = FlightPhase.IDLE
        self.stats = LoopStats(keep=config.stats_keep)
        self.active_controller = self.controller.name
        self.last_output: ControlOutput | None = None
        self.last_ref = None
        self.events: deque[tuple[float, str, str]] = deque(maxlen=1000)
        self.stop_when: Callable[[], bool] | None = None   # checked every 10 steps (e.g. "mission done")
        self._stop = threading.Event()
        self._commander_run = ports.commander or _thread_commander
        self._boost: tuple[int, int] | None = None    # (priority before, after) while run() raised it
        self._commander = None
        self._commander_error: str | None = None
        self._stream_start: int | None = None
        self._log_box = Outbox("flightlog", config.log_queue)
        self._pub_box = Outbox("publish", config.publish_queue)
        rotor = stack.model.config.rotor
        self._top_rpm = stack.model.motor_top_speed_rpm()
        self._k_t = rotor.k_t_n_per_rpm2
        self._thrust_full_n = 4 * rotor.thrust_max_n
        self.motor_health = MotorHealthMonitor(stack.model.spin_ccw, stack.model.kappa_m, rotor.thrust_max_n)
        self._next_health_s = -math.inf
        self._last_servo_send = -math.inf
        self._last_servo_target = None
        self._last_telemetry = -math.inf
        self._dropout_since = None
        self._low_battery_handled = False
        self._crashed = False
        self._size_m = stack.model.size_max_m
        self._payload_key = None
        self._controllers_fresh = False
        self._flying_since: float | None = None
        self._fault_injected = False
        self._not_offboard_since: float | None = None
        self._last_sent: float | None = None          # time of the last command (None: not streaming)
        self._last_step_start: float | None = None
        self._tokens = 1.0
        self._stream_start_t = 0.0
        self._plan: _Plan | None = None               # the next step, prepared after this one's command

    # ------------------------------------------------------------------ control
    def stop(self) -> None:
        self._stop.set()

    def estop(self, reason: str = "e-stop") -> None:
        """Kill the motors at once (from any thread); the loop keeps running, streaming nothing."""
        self.phase = FlightPhase.KILLED
        self._event(LoopEvent.ESTOP, reason)
        try:
            self.autopilot.kill(self.config.command_timeout_s)
        except Exception as exc:  # noqa: BLE001 - report, the phase is KILLED regardless
            log.error("kill command failed: %s", exc)
        if self.executor is not None:
            self.executor.estop()

    def note_event(self, kind: LoopEvent, message: str, **data) -> None:
        """Record an event from another thread (Zenoh callbacks)."""
        self._event(LoopEvent(kind), message, **data)

    def defer(self, fn: Callable, *args) -> bool:
        """Run ``fn(*args)`` on the publishing thread (events of the executor: Zenoh, the flight
        log), in order with the loop's own; False when its queue was full (counted)."""
        return self._pub_box.post(fn, *args)

    @property
    def dropped(self) -> dict[str, int]:
        """Jobs the outboxes dropped (queue full) and flight-log messages the writer dropped."""
        fl = self.ports.flightlog
        return {"log_jobs": self._log_box.dropped, "publish_jobs": self._pub_box.dropped,
                "flightlog_messages": int(getattr(fl, "dropped", 0) or 0)}

    def _event(self, kind: LoopEvent, message: str, **data) -> None:
        t = self.clock()
        self.events.append((t, kind.value, message))
        self._pub_box.post(self._publish_event, t, kind, message, data)

    def _publish_event(self, t: float, kind: LoopEvent, message: str, data: dict) -> None:
        log.info("event %s: %s", kind.value, message)
        if self.ports.flightlog is not None:
            self.ports.flightlog.log("/events", t, {"kind": kind.value, "message": message, "data": data})
        if self.scene is not None:
            self.scene.event(kind.value, message)
        if self.ports.events is not None:
            self.ports.events(kind, message, data)

    # ----------------------------------------------------------------- snapshot
    def vehicle_snapshot(self, now: float, est: StateEstimate):
        """What the loop knows about the vehicle now (for the executor and mission checks)."""
        size = self.servo.measured_size_m() if self.servo is not None else None
        if size is not None and math.isfinite(size):
            self._size_m = float(np.clip(size, self.model.size_min_m, self.model.size_max_m))
        age = self.servo.telemetry_age_s() if self.servo is not None else None
        payload = self.executor.payload() if self.executor is not None else None
        mass = self.model.at(self._size_m, payload).mass_kg if payload is not None else self.model.config.mass.total_kg
        return VehicleSnapshot(
            t_s=now,
            pos_enu_m=est.pos_enu_m, vel_enu_m_s=est.vel_enu_m_s, quat_wxyz=est.quat_wxyz,
            rate_flu_rad_s=est.rate_flu_rad_s, size_m=self._size_m,
            size_age_s=age if age is not None else math.inf,
            size_target_m=self.executor.size_target_m() if self.executor is not None else self._size_m,
            servo_ok=self.servo.available() if self.servo is not None else False,
            on_ground=self.autopilot.on_ground(),
            thrusts_n=self.last_output.thrusts_n if self.last_output is not None else np.zeros(4),
            battery_remaining_frac=self.autopilot.battery_remaining_frac(),
            mass_kg_model=mass,
            ready_to_fly=self.phase is FlightPhase.FLYING,
        )

    # --------------------------------------------------------------------- run
    def run(self, max_duration_s: float | None = None) -> None:
        cfg = self.config
        clock = self.clock
        start = clock()
        last_state_t = -math.inf          # receive time of the newest state stepped on
        if cfg.outbox_threads:
            self._log_box.start()
            self._pub_box.start()
        # Under SCHED_RR/FIFO this thread above the process's others (onboard/service/realtime.py),
        # once they are started: they inherit the priority of the thread that makes them.
        self._boost = boost_this_thread()
        if self._boost is not None:
            log.info("control loop thread at real-time priority %d, the process's other threads at %d",
                     self._boost[1], self._boost[0])
        gc_was_enabled = gc.isenabled()
        switch_interval = sys.getswitchinterval()
        if cfg.manage_gc:
            gc.collect()
            gc.freeze()                   # everything built so far is never scanned again
            gc.disable()
            # A thread holding the GIL (flight log, Zenoh, MAVLink reader) gives it up to the
            # woken loop after this long (default 5 ms: a whole latency budget).
            sys.setswitchinterval(_SWITCH_INTERVAL_S)
        try:
            while not self._stop.is_set():
                now = clock()
                if max_duration_s is not None and now - start > max_duration_s:
                    break
                if self.stop_when is not None and self.stats.steps % 10 == 0 and self.stop_when():
                    break
                prev = self._last_step_start
                trigger = (prev if prev is not None else now) + cfg.predict_after_s
                est = self.autopilot.wait_state(last_state_t, max(0.0, trigger - now))
                now = clock()
                predicted = est is None
                if predicted:
                    est = self.autopilot.latest_state()
                else:
                    last_state_t = est.t_rx_s
                    if not self._may_step(now):
                        continue          # faster than one per period: this state is skipped
                self.cycle(now, est, predicted)
                if cfg.manage_gc:
                    self._collect()
        finally:
            self.phase = FlightPhase.STOPPED
            if self._boost is not None:
                set_this_thread_priority(self._boost[0])
            if cfg.manage_gc:
                gc.unfreeze()
                sys.setswitchinterval(switch_interval)
                if gc_was_enabled:
                    gc.enable()
            self._pub_box.close()
            self._log_box.close()

    def _may_step(self, now: float) -> bool:
        """At most one step per period on average, states stepped on at once: a token bucket
        (one token per period, at most 1.5 kept) and never two steps within half a period. A
        100 Hz stream with jitter is never thinned; a 120 Hz one loses one state in six."""
        prev = self._last_step_start
        if prev is None:
            return True
        period = self.config.period_s
        tokens = min(1.5, self._tokens + (now - prev) / period)
        return tokens >= 1.0 and now - prev >= 0.5 * period

    def _collect(self) -> None:
        """Young generations after every step (the command is out; the next state is ~a period
        away), the old one every ~10 s: a collection never falls inside a step."""
        st = self.stats
        gen = 2 if st.steps % 1000 == 0 else 1 if st.steps % 10 == 0 else 0
        gc.collect(gen)
        st.gc_collections += 1

    # -------------------------------------------------------------------- step
    def cycle(self, now: float, est: StateEstimate | None, predicted: bool = False) -> None:
        """One step at ``now`` on ``est`` (``predicted``: no new state came in time)."""
        st = self.stats
        prev = self._last_step_start
        if prev is not None:
            st.period_ms.add((now - prev) * 1e3)
        self._tokens = 1.0 if prev is None else max(0.0, min(1.5, self._tokens + (now - prev) / self.config.period_s) - 1.0)
        self._last_step_start = now
        if predicted:
            st.predicted_steps += 1
        try:
            sent_at = self._step(now, est, predicted)
        except Exception:  # noqa: BLE001 - a bug must not silently stop the stream forever
            log.exception("control step failed")
            self._event(LoopEvent.FAULT, "control step raised; streaming stops, autopilot failsafe takes over")
            raise
        end = self.clock()
        st.steps += 1
        st.step_ms.add((end - now) * 1e3)
        self._log_box.kick()                 # the workers run now, in the idle time before the next state
        self._pub_box.kick()
        if sent_at is None:
            self._last_sent = None
            return
        miss = False
        if not predicted:
            st.latency_ms.add((sent_at - est.t_rx_s) * 1e3)
            if sent_at - est.t_rx_s > self.config.late_command_s:
                st.late_commands += 1
                miss = True
        if self._last_sent is not None and sent_at - self._last_sent > self.config.deadline_s:
            st.command_gaps += 1
            miss = True
        st.deadline_misses += miss
        self._last_sent = sent_at

    def _step(self, now: float, est: StateEstimate | None, predicted: bool) -> float | None:
        """The step's work; returns when the command went out (None: nothing streamed).

        Split as acados splits an RTI: the feedback (the state into a QP prepared beforehand,
        solved, the command sent) runs first, and everything that does not need the new state
        (supervision, the servo, the log, the mission's next reference, the next QP) after the
        command is out, preparing the step expected one period later (:class:`_Plan`)."""
        fresh = est is not None and now - est.t_rx_s <= self.config.state_timeout_s
        plan, self._plan = self._plan, None
        if self.phase in (FlightPhase.KILLED, FlightPhase.STOPPED):
            return None
        if not fresh:
            if self.phase is FlightPhase.LANDING and not self.autopilot.is_armed():
                # the end of a failsafe landing needs no state (the mocap may still be lost)
                self._event("landed", "the failsafe landing is over: disarmed")
                self.phase = FlightPhase.IDLE
            self._on_dropout(now)
            return None
        if self._dropout_since is not None:
            self._event(LoopEvent.STATE_RESTORED, f"state estimate back after {now - self._dropout_since:.2f} s")
            self._dropout_since = None
        if self.phase is FlightPhase.LANDING:
            # The autopilot lands by itself; we do not stream (it must not resume offboard).
            if not self.autopilot.is_armed():
                self._event(LoopEvent.LANDED, "the failsafe landing is over: disarmed")
                self.phase = FlightPhase.IDLE
            return None
        snap = None
        flying = self.phase is FlightPhase.FLYING
        if plan is not None and flying != plan.flying:
            plan = None                       # prepared for another phase
        late_s = now - plan.t_now_s if plan is not None else 0.0
        if plan is not None and late_s > plan.ref.dt_s:
            plan = None
        elif plan is not None and late_s > self.config.replan_after_s:
            # The state came later than the step was prepared for: the reference and the QP are
            # moved to now (the mission is not advanced twice).
            self.stats.replanned_steps += 1
            plan = self._make_plan(now, plan.snap, ref=shift_reference(plan.ref, late_s))
        if plan is None:
            # Nothing prepared (the first step, after a gap, a phase change): the whole step now.
            snap = self.vehicle_snapshot(now, est)
            self._supervise(now, snap)
            if self.phase in (FlightPhase.LANDING, FlightPhase.KILLED):
                return None
            flying = self.phase is FlightPhase.FLYING
            if flying:
                self.stats.unprepared_steps += 1
            plan = self._make_plan(now, snap)
        if flying:
            out = self._control(now, est, plan)
        else:
            # On the ground (idle or arming): stream idle setpoints; the controllers do not run,
            # so nothing winds up while the vehicle cannot move.
            out = ControlOutput(thrusts_n=np.zeros(4))
        self.last_output = out
        self._send(out, idle=not flying)
        sent_at = self.clock()
        if flying:
            self.compensator.mark_sent(sent_at)
        self.stats.setpoints_sent += 1
        # ---- the command is out: what does not need the next state
        t_prep = self.clock()
        if snap is None:
            snap = self.vehicle_snapshot(now, est)
            self._supervise(now, snap)
        if self.phase is FlightPhase.STARTING:
            self._start_when_streaming()
        self._servo(now)
        if flying:
            self._check_motors(now, plan.params[0], out, est.quat_wxyz)
        self._log(now, est, plan.ref, out, plan.params, predicted, sent_at, snap.size_age_s)
        if self.ports.telemetry is not None and now - self._last_telemetry >= self.config.telemetry_period_s:
            self._last_telemetry = now
            self._pub_box.post(self.ports.telemetry, TelemetrySample(snap, out, self.active_controller, plan.ref))
        if self.phase in (FlightPhase.IDLE, FlightPhase.STARTING, FlightPhase.FLYING):
            # the step expected one period on, on the newest state
            t_next = now + self.config.period_s
            self._plan = self._make_plan(t_next, dataclasses.replace(snap, t_s=t_next))
        self.stats.prepare_ms.add((self.clock() - t_prep) * 1e3)
        return sent_at

    def _make_plan(self, t_now: float, snap, ref: ReferenceWindow | None = None) -> "_Plan":
        """The reference, the model and (flying) the prepared controller of the step at ``t_now``
        (``ref``: the reference already known for then; else the mission advances to it)."""
        if ref is None:
            ref = self.executor.reference(snap)
            self.last_ref = ref
        payload = self.executor.payload()
        if payload is not self._payload_key:
            self._payload_key = payload
            self.stage_params.set_payload(payload)
            self._event(LoopEvent.MODEL_UPDATE, "controller model updated for the payload",
                        mass_kg=self.model.at(self._size_m, payload).mass_kg)
        params = self.stage_params.stage_params(self._size_m, ref.size_m)
        flying = self.phase is FlightPhase.FLYING
        if flying:
            if not self._controllers_fresh:
                # Leaving the ground: start the controllers (and their disturbance estimates) clean.
                self.controller.reset()
                self.fallback.reset()
                self._controllers_fresh = True
                self._flying_since = t_now
            self._inject_faults(t_now)
            self._active().prepare_at(t_now, ref, params)
        else:
            self._controllers_fresh = False
        return _Plan(t_now, snap, ref, params, flying)

    def _active(self):
        return self.controller if self.active_controller == self.controller.name else self.fallback

    def _control(self, now, est, plan: "_Plan") -> ControlOutput:
        state = est.vector()
        ctrl = self._active()
        if ctrl is self.fallback:
            self.stats.fallback_steps += 1
        try:
            out = ctrl.feedback_at(est.t_rx_s, now, state)
            ok = out.status is not ControllerStatus.FAILED and np.all(np.isfinite(out.thrusts_n))
        except Exception as exc:  # noqa: BLE001 - any controller failure → fallback
            log.error("%s raised: %s", ctrl.name, exc)
            ok, out = False, None
        if ok:
            return out
        if ctrl is self.fallback:
            raise RuntimeError("the fallback controller failed too")
        # Take over in this same period: the stream never misses a setpoint.
        self.active_controller = self.fallback.name
        self.fallback.inner.reset()           # its own state clean; the command history stays
        self._event(LoopEvent.FALLBACK, f"{self.controller.name} failed; {self.fallback.name} takes over")
        self.fallback.prepare_at(now, plan.ref, plan.params)
        out = self.fallback.feedback_at(est.t_rx_s, now, state)
        self.stats.fallback_steps += 1
        return out

    def _check_motors(self, now, params_row, out, quat) -> None:
        # At HEALTH_PERIOD_S, not every step: a fault is confirmed over a second anyway.
        if now < self._next_health_s:
            return
        self._next_health_s = now + HEALTH_PERIOD_S
        ctrl = self.controller if self.active_controller == self.controller.name else self.fallback
        report = self.motor_health.update(now, ctrl, params_row, out.thrusts_n, quat)
        if report is not None:
            verdict = "flying on" if report.margin_n > 0.5 else "little margin left"
            self._event(LoopEvent.MOTOR_DEGRADED,
                        f"motor {report.motor} delivers ~{report.deficit_frac:.0%} less thrust "
                        f"than commanded ({report.deficit_n:.2f} N); {verdict} (margin {report.margin_n:.2f} N)",
                        motor=report.motor, deficit_frac=report.deficit_frac, margin_n=report.margin_n)

    def _inject_faults(self, now: float) -> None:
        cfg = self.config
        if self._fault_injected or cfg.nmpc_failure_after_s is None or self._flying_since is None:
            return
        if now - self._flying_since >= cfg.nmpc_failure_after_s and hasattr(self.controller, "inject_failure"):
            self._fault_injected = True
            self._event(LoopEvent.FAULT_INJECTED, f"forced NMPC failure for {cfg.nmpc_failure_steps} solves")
            self.controller.inject_failure(cfg.nmpc_failure_steps)

    def _send(self, out: ControlOutput, idle: bool) -> None:
        if self.config.offboard_mode == "motors":
            cmd = np.zeros(4) if idle else thrust_to_motor_command(out.thrusts_n, self._k_t, self._top_rpm)
            self.autopilot.send_motor_commands(cmd)
        else:
            if idle:
                self.autopilot.send_rate_setpoint(np.zeros(3), 0.0)
            else:
                thrust = float(np.sum(out.thrusts_n)) if out.collective_thrust_n <= 0 else out.collective_thrust_n
                self.autopilot.send_rate_setpoint(out.rate_cmd_flu_rad_s, thrust / self._thrust_full_n)

    def _servo(self, now: float) -> None:
        if self.servo is None:
            return
        target = round(float(self.executor.size_target_m()), 4)
        if target != self._last_servo_target or now - self._last_servo_send >= self.config.servo_period_s:
            try:
                self.servo.set_target_size_m(target)
                self._last_servo_target = target
            except Exception as exc:  # noqa: BLE001 - morphing unavailable; keep flying
                log.debug("servo target not sent: %s", exc)
            self._last_servo_send = now

    # --------------------------------------------------------------- supervision
    def _supervise(self, now: float, snap) -> None:
        cfg = self.config
        # A crash (the autopilot's emergency state) fails the mission with the autopilot's reason.
        reason = self.autopilot.crash_reason()
        if reason is None:
            self._crashed = False
        elif not self._crashed and self.phase in (FlightPhase.STARTING, FlightPhase.FLYING, FlightPhase.LANDING):
            self._crashed = True
            self._event(LoopEvent.FAULT, f"the vehicle crashed: {reason}")
            self.executor.crashed(reason)
            self.phase = FlightPhase.IDLE
        running = self.executor.status().state.value == "running"
        if self.phase is FlightPhase.IDLE and running and self._commander is None:
            self.phase = FlightPhase.STARTING
            self._stream_start = self.stats.setpoints_sent
            self._stream_start_t = now
            self._commander_error = None
        if self.phase is FlightPhase.STARTING and self._commander is not None and not self._commander.is_alive():
            self._commander = None
            if self._commander_error is None:
                self.phase = FlightPhase.FLYING
                self._event(LoopEvent.FLYING, "armed and in offboard")
            else:
                self._event(LoopEvent.FAULT, f"could not start: {self._commander_error}")
                self.executor.abort(self._commander_error)
                self.phase = FlightPhase.IDLE
                self._commander_error = None
        if self.phase is FlightPhase.FLYING and self.autopilot.is_armed() and not self.autopilot.is_offboard():
            # Someone else (ground-station safety link, RC, autopilot failsafe) took the vehicle:
            # after a grace period (a failsafe hold we caused resumes by itself) stop streaming.
            self._not_offboard_since = self._not_offboard_since or now
            if now - self._not_offboard_since > cfg.override_grace_s:
                self._event(LoopEvent.OVERRIDE, "the autopilot left offboard: mission aborted, the autopilot has the vehicle")
                self.executor.abort("autopilot left offboard")
                self.phase = FlightPhase.LANDING
        else:
            self._not_offboard_since = None
        if self.phase is FlightPhase.FLYING and not self.autopilot.is_armed():
            self._event(LoopEvent.DISARMED, "the autopilot is disarmed")
            self.phase = FlightPhase.IDLE
        elif self.phase is FlightPhase.FLYING and not running and self.executor.is_grounded() and snap.on_ground:
            self._event(LoopEvent.LANDED, "on the ground: disarming")
            self._run_command(self.autopilot.disarm, "disarm")
            self.phase = FlightPhase.IDLE
        if (self.phase is FlightPhase.FLYING and not self._low_battery_handled
                and snap.battery_remaining_frac < cfg.low_battery_frac):
            self._low_battery_handled = True
            self._event(LoopEvent.FAULT, f"low battery ({snap.battery_remaining_frac:.0%} left): the autopilot lands")
            self.executor.abort("low battery")
            self.phase = FlightPhase.LANDING
            self._run_command(self.autopilot.land, "land")

    def _start_when_streaming(self) -> None:
        """STARTING: once the stream has run for a while (PX4: > 2 Hz, and before the switch),
        arm and switch to offboard on the commander (both wait for ACKs)."""
        if self._commander is not None or self._stream_start is None:
            return
        cfg = self.config
        if self.stats.setpoints_sent - self._stream_start >= cfg.setpoints_before_offboard:
            self._stream_start = None
            self._commander = self._command_thread("commander", self._arm_and_offboard)
        elif self.clock() - self._stream_start_t > cfg.stream_start_timeout_s:
            self._stream_start = None
            self._event(LoopEvent.FAULT, "could not start: the setpoint stream did not start")
            self.executor.abort("the setpoint stream did not start")
            self.phase = FlightPhase.IDLE

    def _arm_and_offboard(self) -> None:
        try:
            self.autopilot.arm(self.config.command_timeout_s)
            self.autopilot.set_offboard(self.config.command_timeout_s)
        except Exception as exc:  # noqa: BLE001 - reported through the phase machine
            self._commander_error = str(exc)

    def _run_command(self, fn, name: str) -> None:
        timeout_s = self.config.command_timeout_s

        def work():
            try:
                fn(timeout_s)
            except Exception as exc:  # noqa: BLE001
                log.error("%s failed: %s", name, exc)
        self._command_thread(name, work)

    def _command_thread(self, name: str, fn: Callable[[], None]):
        """``fn`` on a commander thread, at the process's priority (not the raised loop's)."""
        base = self._boost[0] if self._boost is not None else None

        def work():
            if base is not None:
                set_this_thread_priority(base)
            fn()
        return self._commander_run(name, work)

    def _on_dropout(self, now: float) -> None:
        if self._dropout_since is None:
            self._dropout_since = now
            self.stats.state_dropouts += 1
            self._event(LoopEvent.FAULT, "state estimate lost: streaming stops; the autopilot holds")
        # Streaming nothing is the failsafe: the autopilot's offboard-loss rule holds at once. A short
        # dropout resumes; a long one lands, and the loop does not take the vehicle back afterwards.
        if self.phase is FlightPhase.FLYING and now - self._dropout_since > self.config.state_dropout_land_s:
            self._event(LoopEvent.FAULT, f"state estimate lost for {now - self._dropout_since:.1f} s: landing")
            self.executor.abort("state estimate lost")
            self.phase = FlightPhase.LANDING
            self._run_command(self.autopilot.land, "land")

    # --------------------------------------------------------------------- log
    def _log(self, now, est, ref, out, params, predicted, sent_at, size_age_s: float = math.inf) -> None:
        if self.ports.flightlog is None:
            return
        st = self.stats
        self._log_box.post(self._write_log, now, est, ref, out, params[0, 0], self._size_m, self.phase.value,
                           self.active_controller, predicted, (sent_at - est.t_rx_s) * 1e3 if not predicted else None,
                           st.step_ms.last(), st.period_ms.last(), st.deadline_misses, st.steps, size_age_s)

    def _write_log(self, now, est, ref, out, mass_kg, size_m, phase, controller, predicted, latency_ms,
                   step_ms, period_ms, misses, steps, size_age_s: float = math.inf) -> None:
        """On the log thread: build the messages of one step."""
        fl = self.ports.flightlog
        fl.log("/state", now, {"pos_enu_m": est.pos_enu_m.tolist(), "vel_enu_m_s": est.vel_enu_m_s.tolist(),
                               "quat_wxyz": est.quat_wxyz.tolist(), "rate_flu_rad_s": est.rate_flu_rad_s.tolist()})
        fl.log("/reference", now, {"pos_enu_m": ref.pos_enu_m[0].tolist(),
                                   "vel_enu_m_s": ref.vel_enu_m_s[0].tolist(), "quat_wxyz": ref.quat_wxyz[0].tolist(),
                                   "rate_flu_rad_s": ref.rate_flu_rad_s[0].tolist(),
                                   "thrusts_n": ref.thrusts_n[0].tolist()})
        fl.log("/thrusts", now, {"thrusts_n": out.thrusts_n.tolist()})
        if self.scene is not None:
            self.scene.step(now, est, ref, out.thrusts_n, size_m, self.executor.payload())
        mode = self.config.offboard_mode
        cmd = {"mode": mode, "phase": phase}
        if mode == "motors":
            cmd["motor_cmd"] = thrust_to_motor_command(out.thrusts_n, self._k_t, self._top_rpm).tolist()
        else:
            cmd["rate_flu_rad_s"] = out.rate_cmd_flu_rad_s.tolist()
            cmd["thrust_norm"] = float(np.sum(out.thrusts_n)) / self._thrust_full_n
        fl.log("/commands", now, cmd)
        fl.log("/size", now, {"size_m": size_m, "target_m": float(self.executor.size_target_m()),
                              "predicted_m": float(ref.size_m[min(1, len(ref.size_m) - 1)]),
                              # how old the board's newest size was (None: none yet)
                              "age_s": float(size_age_s) if math.isfinite(size_age_s) else None})
        fl.log("/solver", now, {"controller": controller, "status": out.status.value,
                                "solve_ms": out.solve_ms, "step_ms": step_ms,   # the previous step's
                                "period_ms": period_ms, "latency_ms": latency_ms,  # this step's (benches)
                                "predicted": predicted, "deadline_misses": misses})
        payload = self.executor.payload()
        est_mass = self.executor.estimate()
        fl.log("/payload", now, {"attached": payload is not None,
                                 "mass_kg": float(mass_kg) - self.model.config.mass.total_kg,
                                 "mass_estimate_kg": None if est_mass is None else float(est_mass.payload_mass_kg)})
        if steps % 10 == 0:
            links = {"mavlink": self.autopilot.stats()}
            if self.servo is not None:
                links["servo"] = self.servo.stats()
            links["loop"] = {**self.dropped, "predicted_steps": self.stats.predicted_steps,
                             "late_commands": self.stats.late_commands, "command_gaps": self.stats.command_gaps}
            fl.log("/links", now, links)
