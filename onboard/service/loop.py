"""The 100 Hz control loop of the onboard service.

Each period, on a monotonic clock with absolute deadlines:
newest state → reference from the mission executor → stage parameters (measured size now, the
predicted size along the horizon) → NMPC (or the fallback) → motor or rate commands, streamed by
this loop itself (never re-sent by another thread: if the loop stops, the stream stops and the
autopilot's offboard-loss failsafe fires) → size target to the servo board → flight log.

Blocking work (arming, mode changes: they wait for ACKs) runs on a commander thread so that the
stream never pauses.
"""
from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from onboard.control.base import ControllerStatus, ControlOutput
from onboard.model import VehicleModel
from onboard.model.allocation import thrust_to_motor_command
from onboard.service.ports import AutopilotPort, ServoPort, StateEstimate

log = logging.getLogger(__name__)


class FlightPhase(enum.Enum):
    IDLE = "idle"                  # on the ground, disarmed; streaming idle setpoints
    STARTING = "starting"          # arming and switching to offboard (commander thread)
    FLYING = "flying"
    LANDING = "landing"            # autopilot LAND after a failsafe
    KILLED = "killed"              # e-stop
    STOPPED = "stopped"


@dataclass
class LoopStats:
    steps: int = 0
    deadline_misses: int = 0
    fallback_steps: int = 0
    state_dropouts: int = 0
    setpoints_sent: int = 0
    step_ms: list = field(default_factory=list)       # ring of recent step times
    period_ms: list = field(default_factory=list)
    latency_ms: list = field(default_factory=list)    # state receive → command sent

    def record(self, ring: list, value: float, keep: int = 20000) -> None:
        ring.append(value)
        if len(ring) > keep:
            del ring[: len(ring) - keep]


class ControlLoop:
    """Owns the control stream. ``run()`` blocks until ``stop()`` (thread-safe)."""

    def __init__(self, *, model: VehicleModel, controller, fallback, stage_params, executor,
                 autopilot: AutopilotPort, servo: ServoPort | None, offboard_mode: str = "motors",
                 rate_hz: float = 100.0, state_timeout_s: float = 0.1, command_timeout_s: float = 1.5,
                 low_battery_frac: float = 0.15, flightlog=None, telemetry: Callable | None = None,
                 telemetry_rate_hz: float = 20.0, servo_keepalive_hz: float = 20.0,
                 state_dropout_land_s: float = 1.0, faults=None, event_sink: Callable[[str, str, dict], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.model = model
        self.controller = controller
        self.fallback = fallback
        self.stage_params = stage_params
        self.executor = executor
        self.autopilot = autopilot
        self.servo = servo
        self.offboard_mode = offboard_mode
        self.period_s = 1.0 / rate_hz
        self.state_timeout_s = state_timeout_s
        self.command_timeout_s = command_timeout_s
        self.low_battery_frac = low_battery_frac
        self.flightlog = flightlog
        self.scene = None   # a SceneLog (onboard/service/scene_log.py): the 3D scene in the flight log
        self.telemetry = telemetry
        self.telemetry_period_s = 1.0 / telemetry_rate_hz
        self.servo_period_s = 1.0 / servo_keepalive_hz
        self.clock = clock
        self.phase = FlightPhase.IDLE
        self.stats = LoopStats()
        self.active_controller = controller.name
        self.last_output: ControlOutput | None = None
        self.last_ref = None
        self._stop = threading.Event()
        self._commander: threading.Thread | None = None
        self._commander_error: str | None = None
        self._top_rpm = model.motor_top_speed_rpm()
        self._k_t = model.config.rotor.k_t_n_per_rpm2
        self._thrust_full_n = 4 * model.config.rotor.thrust_max_n
        self._last_servo_send = -math.inf
        self._last_servo_target = None
        self._last_telemetry = -math.inf
        self._last_state_t = None
        self._dropout_since = None
        self._low_battery_handled = False
        self._crashed = False
        self._size_m = model.size_max_m
        self._payload_key = None
        self._controllers_fresh = False
        self.events: list[tuple[float, str, str]] = []
        self.stop_when: Callable[[], bool] | None = None   # checked every step (e.g. "mission done")
        self.faults = faults
        self.state_dropout_land_s = state_dropout_land_s
        self.event_sink = event_sink
        from onboard.service.health import MotorHealthMonitor

        rotor = model.config.rotor
        self.motor_health = MotorHealthMonitor(model.spin_ccw, model.kappa_m, rotor.thrust_max_n)
        self._flying_since: float | None = None
        self._fault_injected = False
        self._not_offboard_since: float | None = None

    # ------------------------------------------------------------------ control
    def stop(self) -> None:
        self._stop.set()

    def estop(self, reason: str = "e-stop") -> None:
        """Kill the motors at once (from any thread); the loop keeps running, streaming nothing."""
        self.phase = FlightPhase.KILLED
        self._event("estop", reason)
        try:
            self.autopilot.kill(self.command_timeout_s)
        except Exception as exc:  # noqa: BLE001 - report, the phase is KILLED regardless
            log.error("kill command failed: %s", exc)
        if self.executor is not None:
            self.executor.estop()

    def note_event(self, kind: str, message: str, **data) -> None:
        """Record an event from another thread (Zenoh callbacks) in the flight log."""
        self._event(kind, message, **data)

    def _event(self, kind: str, message: str, **data) -> None:
        t = self.clock()
        self.events.append((t, kind, message))
        log.info("event %s: %s", kind, message)
        if self.flightlog is not None:
            self.flightlog.log("/events", t, {"kind": kind, "message": message, "data": data})
        if self.scene is not None:
            self.scene.event(kind, message)
        if self.event_sink is not None:
            try:
                self.event_sink(kind, message, data)
            except Exception as exc:  # noqa: BLE001 - reporting must never stop the loop
                log.warning("event %s not forwarded: %s", kind, exc)

    # --------------------------------------------------------------------- run
    def run(self, max_duration_s: float | None = None) -> None:
        start = self.clock()
        next_t = start
        last_t = None
        while not self._stop.is_set():
            now = self.clock()
            if max_duration_s is not None and now - start > max_duration_s:
                break
            if self.stop_when is not None and self.stats.steps % 10 == 0 and self.stop_when():
                break
            if now < next_t:
                time.sleep(max(0.0, next_t - now))
                now = self.clock()
            if last_t is not None:
                self.stats.record(self.stats.period_ms, (now - last_t) * 1e3)
            last_t = now
            t0 = time.perf_counter()
            try:
                self._step(now)
            except Exception:  # noqa: BLE001 - a bug must not silently stop the stream forever
                log.exception("control step failed")
                self._event("fault", "control step raised; streaming stops, autopilot failsafe takes over")
                raise
            step_ms = (time.perf_counter() - t0) * 1e3
            self.stats.steps += 1
            self.stats.record(self.stats.step_ms, step_ms)
            next_t += self.period_s
            late = self.clock() - next_t
            if late > 0:
                self.stats.deadline_misses += 1
                if late > self.period_s:  # far behind: re-anchor instead of bursting
                    next_t = self.clock() + self.period_s
        self.phase = FlightPhase.STOPPED

    # -------------------------------------------------------------------- step
    def _snapshot(self, now: float, est: StateEstimate | None):
        from onboard.missions.executor import VehicleSnapshot

        size = self.servo.measured_size_m() if self.servo is not None else None
        if size is not None and math.isfinite(size):
            self._size_m = float(np.clip(size, self.model.size_min_m, self.model.size_max_m))
        payload = self.executor.payload() if self.executor is not None else None
        mass = self.model.at(self._size_m, payload).mass_kg if payload is not None else self.model.config.mass.total_kg
        return VehicleSnapshot(
            t_s=now,
            pos_enu_m=est.pos_enu_m, vel_enu_m_s=est.vel_enu_m_s, quat_wxyz=est.quat_wxyz,
            rate_flu_rad_s=est.rate_flu_rad_s, size_m=self._size_m,
            size_target_m=self.executor.size_target_m() if self.executor is not None else self._size_m,
            servo_ok=self.servo.available() if self.servo is not None else False,
            on_ground=self.autopilot.on_ground(),
            thrusts_n=self.last_output.thrusts_n if self.last_output is not None else np.zeros(4),
            battery_remaining_frac=self.autopilot.battery_remaining_frac(),
            mass_kg_model=mass,
            ready_to_fly=self.phase is FlightPhase.FLYING,
        )

    def _step(self, now: float) -> None:
        est = self.autopilot.latest_state()
        fresh = est is not None and now - est.t_rx_s <= self.state_timeout_s
        if self.phase in (FlightPhase.KILLED, FlightPhase.STOPPED):
            return
        if not fresh:
            self._on_dropout(now)
            return
        if self._dropout_since is not None:
            self._event("state_restored", f"state estimate back after {now - self._dropout_since:.2f} s")
            self._dropout_since = None
        if self.phase is FlightPhase.LANDING:
            # The autopilot lands by itself; we do not stream (it must not resume offboard).
            if not self.autopilot.is_armed():
                self._event("landed", "the failsafe landing is over: disarmed")
                self.phase = FlightPhase.IDLE
            return
        snap = self._snapshot(now, est)
        self._supervise(now, snap)
        ref = self.executor.reference(snap)
        self.last_ref = ref
        payload = self.executor.payload()
        if payload is not self._payload_key:
            self._payload_key = payload
            self.stage_params.set_payload(payload)
            self._event("model_update", "controller model updated for the payload",
                        mass_kg=self.model.at(self._size_m, payload).mass_kg)
        params = self.stage_params.stage_params(self._size_m, ref.size_m)
        state = est.vector()
        if self.phase is FlightPhase.FLYING:
            if not self._controllers_fresh:
                # Leaving the ground: start the controllers (and their disturbance estimates) clean.
                self.controller.reset()
                self.fallback.reset()
                self._controllers_fresh = True
                self._flying_since = now
            self._inject_faults(now)
            out = self._control(now, state, ref, params)
            self._check_motors(now, params[0], out, est.quat_wxyz)
        else:
            # On the ground (idle or arming): stream idle setpoints; the controllers do not run,
            # so nothing winds up while the vehicle cannot move.
            out = ControlOutput(thrusts_n=np.zeros(4))
            self._controllers_fresh = False
        self.last_output = out
        if self.phase in (FlightPhase.FLYING, FlightPhase.STARTING, FlightPhase.IDLE):
            self._send(out, idle=self.phase is not FlightPhase.FLYING)
            self.stats.setpoints_sent += 1
        self.stats.record(self.stats.latency_ms, (self.clock() - est.t_rx_s) * 1e3)
        self._servo(now)
        self._log(now, est, ref, out, params)
        if self.telemetry is not None and now - self._last_telemetry >= self.telemetry_period_s:
            self._last_telemetry = now
            self.telemetry(self, snap)

    def _control(self, now, state, ref, params) -> ControlOutput:
        ctrl = self.controller if self.active_controller == self.controller.name else self.fallback
        if ctrl is self.fallback:
            self.stats.fallback_steps += 1
        try:
            out = ctrl.step(now, state, ref, params)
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
        self.fallback.reset()
        self._event("fallback", f"{self.controller.name} failed; {self.fallback.name} takes over")
        out = self.fallback.step(now, state, ref, params)
        self.stats.fallback_steps += 1
        return out

    def _check_motors(self, now, params_row, out, quat) -> None:
        ctrl = self.controller if self.active_controller == self.controller.name else self.fallback
        report = self.motor_health.update(now, ctrl, params_row, out.thrusts_n, quat)
        if report is not None:
            verdict = "flying on" if report.margin_n > 0.5 else "little margin left"
            self._event("motor_degraded", f"motor {report.motor} delivers ~{report.deficit_frac:.0%} less thrust "
                        f"than commanded ({report.deficit_n:.2f} N); {verdict} (margin {report.margin_n:.2f} N)",
                        motor=report.motor, deficit_frac=report.deficit_frac, margin_n=report.margin_n)

    def _inject_faults(self, now: float) -> None:
        f = self.faults
        if f is None or self._fault_injected or f.nmpc_failure_after_s is None or self._flying_since is None:
            return
        if now - self._flying_since >= f.nmpc_failure_after_s and hasattr(self.controller, "inject_failure"):
            self._fault_injected = True
            self._event("fault_injected", f"forced NMPC failure for {f.nmpc_failure_steps} solves")
            self.controller.inject_failure(f.nmpc_failure_steps)

    def _send(self, out: ControlOutput, idle: bool) -> None:
        if self.offboard_mode == "motors":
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
        if target != self._last_servo_target or now - self._last_servo_send >= self.servo_period_s:
            try:
                self.servo.set_target_size_m(target)
                self._last_servo_target = target
            except Exception as exc:  # noqa: BLE001 - morphing unavailable; keep flying
                log.debug("servo target not sent: %s", exc)
            self._last_servo_send = now

    # --------------------------------------------------------------- supervision
    def _supervise(self, now: float, snap) -> None:
        # A crash (the autopilot's emergency state) fails the mission with the autopilot's reason.
        reason = self.autopilot.crash_reason()
        if reason is None:
            self._crashed = False
        elif not self._crashed and self.phase in (FlightPhase.STARTING, FlightPhase.FLYING, FlightPhase.LANDING):
            self._crashed = True
            self._event("fault", f"the vehicle crashed: {reason}")
            self.executor.crashed(reason)
            self.phase = FlightPhase.IDLE
        running = self.executor.status().state.value == "running"
        if self.phase is FlightPhase.IDLE and running and self._commander is None:
            self.phase = FlightPhase.STARTING
            self._commander = threading.Thread(target=self._start_flight, name="commander", daemon=True)
            self._commander.start()
        if self.phase is FlightPhase.STARTING and self._commander is not None and not self._commander.is_alive():
            self._commander = None
            if self._commander_error is None:
                self.phase = FlightPhase.FLYING
                self._event("flying", "armed and in offboard")
            else:
                self._event("fault", f"could not start: {self._commander_error}")
                self.executor.abort(self._commander_error)
                self.phase = FlightPhase.IDLE
                self._commander_error = None
        if self.phase is FlightPhase.FLYING and self.autopilot.is_armed() and not self.autopilot.is_offboard():
            # Someone else (ground-station safety link, RC, autopilot failsafe) took the vehicle:
            # after a grace period (a failsafe hold we caused resumes by itself) stop streaming.
            self._not_offboard_since = self._not_offboard_since or now
            if now - self._not_offboard_since > 1.0:
                self._event("override", "the autopilot left offboard: mission aborted, the autopilot has the vehicle")
                self.executor.abort("autopilot left offboard")
                self.phase = FlightPhase.LANDING
        else:
            self._not_offboard_since = None
        if self.phase is FlightPhase.FLYING and not self.autopilot.is_armed():
            self._event("disarmed", "the autopilot is disarmed")
            self.phase = FlightPhase.IDLE
        elif self.phase is FlightPhase.FLYING and not running and self.executor.is_grounded() and snap.on_ground:
            self._event("landed", "on the ground: disarming")
            self._run_command(self.autopilot.disarm, "disarm")
            self.phase = FlightPhase.IDLE
        if (self.phase is FlightPhase.FLYING and not self._low_battery_handled
                and snap.battery_remaining_frac < self.low_battery_frac):
            self._low_battery_handled = True
            self._event("fault", f"low battery ({snap.battery_remaining_frac:.0%} left): the autopilot lands")
            self.executor.abort("low battery")
            self.phase = FlightPhase.LANDING
            self._run_command(self.autopilot.land, "land")

    def _start_flight(self) -> None:
        try:
            # The autopilot accepts offboard only with a live stream: let the loop stream idle
            # setpoints for a while first (PX4: > 2 Hz, and before the switch).
            start = self.stats.setpoints_sent
            deadline = time.monotonic() + 2.0
            while self.stats.setpoints_sent - start < 30:
                if time.monotonic() > deadline or self._stop.is_set():
                    raise RuntimeError("the setpoint stream did not start")
                time.sleep(0.01)
            self.autopilot.arm(self.command_timeout_s)
            self.autopilot.set_offboard(self.command_timeout_s)
        except Exception as exc:  # noqa: BLE001 - reported through the phase machine
            self._commander_error = str(exc)

    def _run_command(self, fn, name: str) -> None:
        def work():
            try:
                fn(self.command_timeout_s)
            except Exception as exc:  # noqa: BLE001
                log.error("%s failed: %s", name, exc)
        threading.Thread(target=work, name=name, daemon=True).start()

    def _on_dropout(self, now: float) -> None:
        if self._dropout_since is None:
            self._dropout_since = now
            self.stats.state_dropouts += 1
            self._event("fault", "state estimate lost: streaming stops; the autopilot holds")
        # Streaming nothing is the failsafe: the autopilot's offboard-loss rule holds at once. A short
        # dropout resumes; a long one lands, and the loop does not take the vehicle back afterwards.
        if self.phase is FlightPhase.FLYING and now - self._dropout_since > self.state_dropout_land_s:
            self._event("fault", f"state estimate lost for {now - self._dropout_since:.1f} s: landing")
            self.executor.abort("state estimate lost")
            self.phase = FlightPhase.LANDING
            self._run_command(self.autopilot.land, "land")

    # --------------------------------------------------------------------- log
    def _mass_estimate(self):
        est = self.executor.estimate()
        return None if est is None else float(est.payload_mass_kg)

    def _log(self, now, est, ref, out, params) -> None:
        fl = self.flightlog
        if fl is None:
            return
        fl.log("/state", now, {"pos_enu_m": est.pos_enu_m.tolist(), "vel_enu_m_s": est.vel_enu_m_s.tolist(),
                            "quat_wxyz": est.quat_wxyz.tolist(), "rate_flu_rad_s": est.rate_flu_rad_s.tolist()})
        fl.log("/reference", now, {"pos_enu_m": ref.pos_enu_m[0].tolist(),
                                "vel_enu_m_s": ref.vel_enu_m_s[0].tolist(), "quat_wxyz": ref.quat_wxyz[0].tolist(),
                                "rate_flu_rad_s": ref.rate_flu_rad_s[0].tolist(),
                                "thrusts_n": ref.thrusts_n[0].tolist()})
        fl.log("/thrusts", now, {"thrusts_n": out.thrusts_n.tolist()})
        if self.scene is not None:
            self.scene.step(now, est, ref, out.thrusts_n, self._size_m, self.executor.payload())
        cmd = {"mode": self.offboard_mode, "phase": self.phase.value}
        if self.offboard_mode == "motors":
            cmd["motor_cmd"] = thrust_to_motor_command(out.thrusts_n, self._k_t, self._top_rpm).tolist()
        else:
            cmd["rate_flu_rad_s"] = out.rate_cmd_flu_rad_s.tolist()
            cmd["thrust_norm"] = float(np.sum(out.thrusts_n)) / self._thrust_full_n
        fl.log("/commands", now, cmd)
        fl.log("/size", now, {"size_m": self._size_m, "target_m": float(self.executor.size_target_m()),
                           "predicted_m": float(ref.size_m[min(1, len(ref.size_m) - 1)])})
        st = self.stats
        fl.log("/solver", now, {"controller": self.active_controller, "status": out.status.value,
                             "solve_ms": out.solve_ms, "step_ms": st.step_ms[-1] if st.step_ms else 0.0,
                             "period_ms": st.period_ms[-1] if st.period_ms else None,   # this step's
                             "latency_ms": st.latency_ms[-1] if st.latency_ms else None,  # (benches)
                             "deadline_misses": st.deadline_misses})
        payload = self.executor.payload()
        fl.log("/payload", now, {"attached": payload is not None,
                              "mass_kg": float(params[0][0]) - self.model.config.mass.total_kg,
                              "mass_estimate_kg": self._mass_estimate()})
        if self.stats.steps % 10 == 0:
            links = {"mavlink": self.autopilot.stats()}
            if self.servo is not None:
                links["servo"] = self.servo.stats()
            fl.log("/links", now, links)
