"""``ringrotor-sim vehicle``: the real-time simulated vehicle.

Truth plant at ≥ 500 Hz (sleep-until pacing on the monotonic clock, overruns counted), battery,
the PX4-like autopilot on MAVLink/UDP (onboard 14540, ground station 14550 by default), optional
simulated servo board on a pty, an optional world (sim/world.py: gaps are solid, objects can be
captured and released), timed faults. A JSON status file (--status-file) carries the bound
ports, the pty path and the live state, so tests and the onboard service can find them.
The start is ``[sim] initial_pos_enu_m``, else the world's ``[start]``, else the origin; a start
inside an obstacle is refused (ConfigError). A collision (wall, frame, a hard, tilted or prop-first
floor contact) marks the run failed (status ``failed``, exit code 1) and, with
``[world] crash_on_collision`` (default), is a crash: motors stopped, STATUSTEXT, heartbeat
MAV_STATE_EMERGENCY, ``crashed`` and ``crash_reason`` in the status file. Stops cleanly on SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import collections
import json
import logging
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np

from onboard.errors import ConfigError
from onboard.frames import quat_from_yaw
from sim.autopilot.autopilot import Autopilot
from sim.autopilot.config import SimVehicleConfig, load_config, load_faults, parse_target
from sim.autopilot.endpoint import UdpEndpoint
from sim.autopilot.estimate import EstimateSource
from sim.autopilot.faults import FaultSchedule
from sim.autopilot.server import MavlinkServer, Snapshot
from sim.battery import Battery, PowerModel
from sim.lifecycle import StartedInContext
from sim.mocap.metrics import EstimateMetrics
from sim.plant import PlantConfig
from sim.profile import add_profile_argument, load_profile, make_plant
from sim.truth_vehicle import load_truth_vehicle
from sim.world import World, load_world

log = logging.getLogger(__name__)

STATUS_SCHEMA = 1
PROFILE_ENV = "RINGROTOR_SIM_PROFILE"


def _tilt_rad(q: np.ndarray) -> float:
    return 2.0 * math.acos(min(1.0, math.sqrt(q[0] ** 2 + q[3] ** 2)))


def open_servo_board(kind: str):
    """The simulated servo board (sim/servo_board), or None for the plant's internal size model."""
    if kind == "none":
        return None
    try:
        from sim.servo_board import open_board
    except ImportError as exc:
        raise ConfigError(f"servo board {kind!r} is unavailable: {exc}") from None
    return open_board(kind=kind)


class SimVehicle(StartedInContext):
    """Owns every part of the simulated vehicle; single-threaded loop. Use as a context manager."""

    def __init__(self, config: SimVehicleConfig, status_file: str | Path | None = None,
                 truth_log: str | Path | None = None):
        self.cfg = config
        self.status_file = Path(status_file) if status_file else None
        self.truth_log_path = Path(truth_log) if truth_log else None
        self.truth_log = None   # sim/truth_log.py: the true pose for the judge (tests, benches)
        self.model = load_truth_vehicle()   # the sim's own vehicle description (not the controller's model)
        self.dt_s = 1.0 / config.sim.physics_rate_hz
        self.board = None
        self.endpoints: dict[str, UdpEndpoint] = {}
        self.steps = 0
        self.overruns = 0
        self.max_lateness_s = 0.0
        self._tick_s: collections.deque[float] = collections.deque(maxlen=5000)   # wall time of each step's work
        self.nonfinite_commands = 0
        self.world: World | None = None
        self.failures: list[str] = []
        self.crash_reason: str | None = None
        self._object_states: list[str] = []
        self._stop = threading.Event()
        self._wall0 = time.monotonic()   # the autopilot's (and the mocap computer's) clock starts here

    # ------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Open everything (truth log, servo board, sockets); ``with SimVehicle(...)`` calls it."""
        c = self.cfg
        if self.truth_log_path is not None:
            from sim.truth_log import TruthLogWriter

            self.truth_log = TruthLogWriter(self.truth_log_path, self.dt_s)
        self.board = open_servo_board(c.sim.servo_board)
        size_source = None
        if self.board is not None:
            self.board.start()
            size_source = self.board.size_m
        self.profile = load_profile(c.sim.profile)
        self.model = self.profile.vehicle()   # the true vehicle the profile flies
        if c.world.file:
            self.world = World(load_world(c.world.file), self.model)
            pos, yaw = self.world.start_pose(c.sim.initial_pos_enu_m, c.sim.initial_yaw_enu_rad)
            self.world.check_start(pos, yaw, c.sim.initial_size_m)   # ConfigError: inside an obstacle
        else:
            pos = np.asarray(c.sim.initial_pos_enu_m or (0.0, 0.0, 0.0), dtype=float)
            yaw = c.sim.initial_yaw_enu_rad or 0.0
        self.start_enu_m, self.start_yaw_rad = pos, yaw
        # The realistic plant's speed ceiling follows this vehicle's battery (created below).
        self.plant = make_plant(self.profile, c.sim.seed, PlantConfig(dt_s=self.dt_s),
                                size_source=size_source, initial_size_m=c.sim.initial_size_m,
                                initial_pos_enu_m=pos, voltage_source=lambda: self.battery.voltage_v)
        x = self.plant.x.copy()
        x[6:10] = quat_from_yaw(yaw)
        self.plant.x = x
        if self.world is not None:
            self.world.attach(self.plant, self.board.set_obstruction_min_size_m if self.board is not None else None)
            self.start_enu_m = self.plant.x[0:3].copy()   # standing on its feet
            self._object_states = [o.state for o in self.world.objects]
        self.faults = FaultSchedule(c.faults, c.sim.seed)
        self.estimator = EstimateSource(c.estimate, c.sim.seed)
        self.ev = self.mocap = None
        self.vision_off_reason = ""    # why the autopilot's parameters keep vision out of its estimator
        if c.estimate.source == "ev":   # the autopilot fuses vision + its IMU; it never reads the truth pose
            from sim.mocap.ev_fusion import EvFusion

            self.ev = EvFusion(c.estimate.ev, c.sim.seed)
            self._ev_every = max(1, int(round(c.sim.physics_rate_hz / c.estimate.ev.imu_rate_hz)))
        if c.mocap.enabled:
            from sim.mocap.natnet_server import NatNetServer
            from sim.mocap.qtm_server import QtmRtServer

            try:
                server = NatNetServer if c.mocap.protocol == "natnet" else QtmRtServer
                self.mocap = server(c.mocap, c.sim.seed, clock=self.autopilot_clock_s)
            except OSError as exc:
                raise ConfigError(f"mocap.port: cannot bind {c.mocap.bind_host}:{c.mocap.port}: {exc.strerror}") from None
        self.metrics = EstimateMetrics()
        self.battery = Battery(c.battery, PowerModel(c.battery.power, self.model.size_min_m, self.model.size_max_m))
        self.autopilot = Autopilot(c, self.model, self.start_enu_m, self.start_yaw_rad)
        m = c.mavlink
        key = c.signing.key()
        for link_id, (name, port, target) in enumerate((("onboard", m.onboard_bind_port, m.onboard_target),
                                                        ("gcs", m.gcs_bind_port, m.gcs_target))):
            if name == "onboard" and m.onboard_serial_baud:
                from sim.autopilot.uart import PtyEndpoint

                self.endpoints[name] = PtyEndpoint(name, m.onboard_serial_baud, m.system_id, m.component_id,
                                                   self.faults, key, link_id, c.signing.allow_unsigned,
                                                   m.onboard_serial_tx_buffer_bytes, m.onboard_serial_link or None)
                continue
            try:
                self.endpoints[name] = UdpEndpoint(name, m.bind_host, port, parse_target(target), m.system_id,
                                                   m.component_id, self.faults, key, link_id, c.signing.allow_unsigned)
            except OSError as exc:
                raise ConfigError(f"mavlink.{name}_bind_port: cannot bind {m.bind_host}:{port}: {exc.strerror}") from None
        self.server = MavlinkServer(c, self.autopilot, self.endpoints,
                                    set_size=self._set_size_normalised if self.board is None else None)
        self._now_s = 0.0
        # (autopilot clock, sim time) of the last second of steps: maps a vision stamp onto sim time
        self._clock_map = np.full((2, 1024), np.nan)
        self._clock_i = 0
        self.server.clock = self.autopilot_clock_s
        if self.ev is not None:
            self.server.on_vision = self._on_vision

    def autopilot_clock_s(self) -> float:
        """The autopilot's boot clock (wall time, as a flight controller's timer): TIMESYNC
        answers and vision stamps are in it. The physics runs on sim time, which falls behind
        when the host is overloaded; vision samples are mapped onto sim time by their age."""
        return time.monotonic() - self._wall0

    def _sim_time_at(self, t_autopilot_s: float) -> float:
        """Sim time of an instant of the autopilot's clock (they drift apart when the host is slow)."""
        # Walk back from the newest entry (a vision stamp is tens of ms old: a few dozen steps).
        wall, sim = self._clock_map
        size = wall.size
        newest = (self._clock_i - 1) % size
        w1 = wall[newest]
        if not math.isfinite(w1):
            return self._now_s
        if t_autopilot_s >= w1:
            return float(sim[newest] + (t_autopilot_s - w1))
        j = newest
        for _ in range(size - 1):
            k = (j - 1) % size
            w0 = wall[k]
            if not math.isfinite(w0):            # older than the recording: extrapolate from the oldest
                return float(sim[j] - (wall[j] - t_autopilot_s))
            if w0 <= t_autopilot_s:
                w_hi = wall[j]
                frac = (t_autopilot_s - w0) / (w_hi - w0) if w_hi > w0 else 0.0
                return float(sim[k] + frac * (sim[j] - sim[k]))
            j = k
        return float(sim[j] - (wall[j] - t_autopilot_s))

    def _on_vision(self, sample) -> bool:
        import dataclasses

        from sim.mocap.ev_params import vision_off_reason

        fw = self.autopilot.fw
        self.vision_off_reason = vision_off_reason(fw)
        if self.vision_off_reason:     # the firmware's estimator is not configured for vision
            return False
        self.ev.delay_s = fw.ev_delay_s()
        self.ev.fuse_height = fw.vision_aiding()["pos_z"]
        sample = dataclasses.replace(sample, t_rx_s=self._now_s, t_meas_s=self._sim_time_at(sample.t_meas_s))
        fused = self.ev.on_vision(sample)
        if fused and self.mocap is not None:
            self.metrics.vision_arrived(sample, self.mocap.captures)
        return fused

    def _set_size_normalised(self, value: float) -> float:
        """DO_SET_ACTUATOR without a servo board: -1 = S, +1 = L, through the plant's size model."""
        m = self.model
        size = m.size_min_m + (value + 1.0) / 2.0 * (m.size_max_m - m.size_min_m)
        self.plant.set_size_target_m(size)
        return size

    def close(self) -> None:
        if self.status_file is not None and self.steps:
            self._write_status(stopped=True)
        if self.truth_log is not None:
            self.truth_log.close()
        for ep in self.endpoints.values():
            ep.close()
        if self.mocap is not None:
            self.mocap.close()
        if self.board is not None:
            try:
                self.board.stop()
            finally:
                self.board = None

    def stop(self) -> None:
        self._stop.set()

    # ------------------------------------------------------------------ loop
    def describe(self) -> str:
        parts = [self.autopilot.fw.describe(), f"plant profile {self.profile.name}"]
        parts += [f"{n} pty {ep.link_path or ep.pty_path} at {ep.baud} baud" if hasattr(ep, "pty_path") else
                  f"{n} udp {self.cfg.mavlink.bind_host}:{ep.local_port} -> {ep.target[0]}:{ep.target[1]}"
                  for n, ep in self.endpoints.items()]
        if self.board is not None:
            parts.append(f"servo board {self.board.kind} on pty {self.board.pty_path}")
        if self.mocap is not None:
            kind = f"NatNet {self.cfg.mocap.natnet_version} udp" if self.cfg.mocap.protocol == "natnet" else "QTM RT tcp"
            parts.append(f"mocap {kind} {self.cfg.mocap.bind_host}:{self.mocap.port} ({self.cfg.mocap.rate_hz:g} Hz)")
        parts.append(f"estimate {self.cfg.estimate.source}")
        return "; ".join(parts)

    def run(self, duration_s: float | None = None) -> None:
        """Real-time loop until stop() (or a signal) or ``duration_s`` of sim time."""
        status_every = max(1, int(round(self.cfg.sim.status_period_s / self.dt_s)))
        if self.status_file is not None:
            self._write_status()
        t0 = time.monotonic()
        while not self._stop.is_set():
            if duration_s is not None and self.steps * self.dt_s >= duration_s:
                break
            t_tick = time.monotonic()
            self.tick()
            if self.truth_log is not None:
                self.truth_log.record(self.steps, self.steps * self.dt_s, self.plant.state)
            if self.steps % status_every == 0 and self.status_file is not None:
                self._write_status()
            now = time.monotonic()
            self._tick_s.append(now - t_tick)
            deadline = t0 + self.steps * self.dt_s
            lateness = now - deadline
            if lateness > 0:
                if lateness > self.dt_s:
                    self.overruns += 1
                    self.max_lateness_s = max(self.max_lateness_s, lateness)
                    if lateness > 0.1:  # hopelessly behind (e.g. suspended): re-anchor, don't sprint
                        t0 += lateness
            else:
                time.sleep(-lateness)

    @property
    def failed(self) -> bool:
        return bool(self.failures)

    def tick(self) -> None:
        """One physics step: MAVLink in/out, autopilot, plant, world, battery."""
        now = self.steps * self.dt_s
        self._now_s = now
        self._clock_map[:, self._clock_i] = (self.autopilot_clock_s(), now)
        self._clock_i = (self._clock_i + 1) % self._clock_map.shape[1]
        truth = self.plant.state()
        dropout = self.faults.estimate_dropout(now)
        if self.ev is None:
            est, valid, att_valid = self.estimator.push(truth), not dropout, None
        else:
            new_estimate = self.ev.latest is None or self.steps % self._ev_every == 0
            if new_estimate:   # the IMU rate (decimated)
                self.ev.push(truth, self.dt_s * self._ev_every)
            est = self.ev.latest
            pos_valid = self.ev.local_position_valid(now)
            valid, att_valid = pos_valid and not dropout, not dropout
            self.autopilot.local_position_valid = pos_valid   # an estimate_dropout fault hides the streams only
            if new_estimate:   # the estimate's error against the truth, at the rate it changes
                self.metrics.step(now, est, truth, valid)
        if self.mocap is not None:
            self.mocap.step(now, truth.pos_enu_m, truth.quat_wxyz, tracked=not self.faults.mocap_dropout(now),
                            frozen=self.faults.mocap_freeze(now))
        for f in self.faults.newly_active(now):
            self.autopilot.report(4, f"fault injected: {f.kind}")
        snap = Snapshot(now, est, valid, truth, self.battery, _tilt_rad(truth.quat_wxyz),
                        self.plant.thrust_cmd_n.copy(), att_valid)
        self.server.step(snap)
        self.plant.motor_scale = self.faults.motor_scale(now)
        self.plant.size_stuck = self.faults.servo_stuck(now)
        thrusts = self.autopilot.update(now, self.dt_s, est, truth.on_ground, truth.crashed, truth.size_m,
                                        self.battery.depleted)
        if not np.all(np.isfinite(thrusts)):   # never reached so far; motors keep the last command
            self.nonfinite_commands += 1
            log.error("autopilot produced non-finite thrusts %s; keeping the previous command", thrusts)
        else:
            self.plant.set_thrust_command_n(thrusts)
        truth = self.plant.step()
        if self.world is not None:
            self._world_step(now)
        self.battery.step(self.dt_s, self.battery.power.power_w(truth.thrusts_n, truth.size_m,
                                                                motors_on=self.autopilot.armed))
        self.steps += 1

    def _world_step(self, now_s: float) -> None:
        w = self.world
        seen = len(w.collisions)
        w.step(self.plant)
        for c in w.collisions[seen:]:
            text = f"collision: {c.text}"
            self.failures.append(f"{text} at t={c.t_s:.2f} s, pos {[round(v, 3) for v in c.pos_enu_m]}, "
                                 f"size {c.size_m:.3f} m")
            log.warning("world: %s", self.failures[-1])
            self.autopilot.report(2, text)
            if self.cfg.world.crash_on_collision and self.crash_reason is None:
                self.crash_reason = self.failures[-1]
                self.autopilot.terminate(f"{text}: motors stopped")
        for i, o in enumerate(w.objects):
            if o.state != self._object_states[i]:
                self._object_states[i] = o.state
                verb = {"held": "captured", "falling": "released", "resting": "resting"}.get(o.state, o.state)
                self.autopilot.report(6, f"object {o.name} {verb}")

    def world_status(self) -> dict | None:
        w = self.world
        if w is None:
            return None

        def num(v: float):
            return round(v, 4) if math.isfinite(v) else None

        return {
            "name": w.config.name,
            "collisions": len(w.collisions),
            "collision_log": [{"t_s": round(c.t_s, 3), "what": c.what, "pos_enu_m": [round(v, 3) for v in c.pos_enu_m],
                               "size_m": round(c.size_m, 4), "part": c.part, "detail": c.detail}
                         for c in w.collisions[-10:]],
            "min_clearance_m": {r.name: num(r.min_clearance_m) for r in w.gap_records.values()},
            "objects": {o.name: {"state": o.state, "captured": o.state == "held",
                                 "pos_enu_m": o.pos_enu_m.round(4).tolist(),
                                 "contact_size_m": None if o.contact_size_m is None else round(o.contact_size_m, 4)}
                        for o in w.objects},
            "payload": self.plant.payload.name if self.plant.payload is not None else None,
            "obstruction_min_size_m": w.obstruction_min_size_m,
        }

    # ---------------------------------------------------------------- status
    def status(self) -> dict:
        truth = self.plant.state()
        ap = self.autopilot
        b = self.battery
        return {
            "schema": STATUS_SCHEMA,
            "pid": os.getpid(),
            "profile": self.profile.summary(),
            "t_s": round(self.steps * self.dt_s, 4),
            "links": {n: {"bind": [self.cfg.mavlink.bind_host, ep.local_port], "target": list(ep.target),
                          "peer": list(ep.peer) if ep.peer else None,
                          **({"uart": ep.uart_status()} if hasattr(ep, "uart_status") else {})}
                      for n, ep in self.endpoints.items()},
            "servo_pty": getattr(self.board, "pty_path", None),
            "servo_board": self.board.kind if self.board is not None else "none",   # what runs, never "auto"
            "armed": ap.armed,
            "mode": ap.mode.name,
            "landed_state": ap.landed_state.name,
            "crashed": ap.crashed,
            "crash_reason": self.crash_reason or ("crash detected" if ap.crashed else None),
            "start_enu_m": [round(float(v), 4) for v in self.start_enu_m],
            "kill_count": ap.kill_count,
            "on_ground": bool(truth.on_ground),
            "pos_enu_m": truth.pos_enu_m.round(4).tolist(),
            "vel_enu_m_s": truth.vel_enu_m_s.round(4).tolist(),
            "tilt_deg": round(math.degrees(_tilt_rad(truth.quat_wxyz)), 2),
            "thrusts_n": truth.thrusts_n.round(4).tolist(),
            "thrust_cmd_n": self.plant.thrust_cmd_n.round(4).tolist(),
            "thrusts_nominal_n": self.plant.thrusts_n.round(4).tolist(),   # what healthy rotors would give
            "motor_scale": self.plant.motor_scale.round(4).tolist(),
            "mass_kg": round(self.plant.mass_kg, 4),
            "estimate_valid": not self.faults.estimate_dropout(self.steps * self.dt_s) and self.autopilot.local_position_valid,
            "estimate": self._estimate_status(),
            "mocap": self.mocap.status() if self.mocap is not None else None,
            "faults_active": sorted({f.kind for f in self.faults.faults if f.active(self.steps * self.dt_s)}),
            "size_target_m": round(self.plant.size_target_m, 4),
            "motor_outputs": self.server.motor_outputs(self.plant.thrust_cmd_n).round(4).tolist(),
            "size_m": round(truth.size_m, 4),
            "offboard_setpoint": ap.setpoint.kind.value if ap.setpoint else None,
            "autopilot": {"profile": ap.fw.profile.name, "mixer": ap.fw.mixer_name,
                          "ignored_actuator_messages": ap.fw.ignored_actuator_messages,
                          "param_sets": {"accepted": ap.params.sets_accepted, "refused": ap.params.sets_refused},
                          "params": dict(ap.params.items())},
            "battery": {"voltage_v": round(b.voltage_v, 3), "current_a": round(b.current_a, 2),
                        "remaining": round(b.remaining_fraction, 4), "consumed_mah": round(b.consumed_mah, 2)},
            "counters": self.server.counters(),
            "commands_received": self.server.commands_received,
            "loop": {"steps": self.steps, "overruns": self.overruns,
                     "max_lateness_ms": round(self.max_lateness_s * 1000, 3),
                     "tick_ms": self._tick_summary_ms(),
                     "nonfinite_commands": self.nonfinite_commands},
            "world": self.world_status(),
            "failed": self.failed,
            "failures": self.failures[-10:],
        }

    def _tick_summary_ms(self) -> dict | None:
        """The last 5000 steps' work (wall time, so a descheduled step shows as a long one)."""
        if not self._tick_s:
            return None
        t = np.asarray(self._tick_s) * 1e3
        return {"median": round(float(np.median(t)), 3), "p99": round(float(np.percentile(t, 99)), 3),
                "max": round(float(t.max()), 3), "budget": round(self.dt_s * 1e3, 3)}

    def _estimate_status(self) -> dict:
        now = self.steps * self.dt_s
        out = {"source": self.cfg.estimate.source, "vision_ignored": self.server.vision_ignored,
               "vision_off_reason": self.vision_off_reason}
        if self.ev is not None:
            ev = self.ev
            out.update({"local_position_valid": ev.local_position_valid(now), "aiding": ev.aiding(now),
                        "vision_samples": ev.samples, "vision_rejected": ev.samples_rejected, "resets": ev.resets,
                        "ev_delay_s": self.ev.delay_s if self.cfg.estimate.ev.ev_delay_s is None
                        else self.cfg.estimate.ev.ev_delay_s,
                        "last_vision_age_s": round(now - ev.last_ev_s, 4) if ev.initialised else None,
                        **self.metrics.summary()})
        return out

    def _write_status(self, stopped: bool = False) -> None:
        data = self.status()
        data["stopped"] = stopped
        tmp = self.status_file.with_name(self.status_file.name + ".tmp")
        tmp.write_text(json.dumps(data))
        os.replace(tmp, self.status_file)


# ---------------------------------------------------------------------- CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="sim vehicle TOML (default: built-in defaults)")
    p.add_argument("--status-file", metavar="FILE", help="write ports, pty path and live state here (JSON)")
    p.add_argument("--faults", metavar="FILE", help="TOML with [[faults]] tables, added to the config's")
    p.add_argument("--world", metavar="FILE", help="world TOML (or a name in sim/worlds/); overrides [world] file")
    p.add_argument("--servo-board", choices=["none", "auto", "simavr", "shared-lib"],
                   help="simulated servo board (default: the config's sim.servo_board)")
    p.add_argument("--onboard-url", metavar="[udp:]HOST:PORT", help="where onboard MAVLink goes (127.0.0.1:14540)")
    p.add_argument("--gcs-url", metavar="[udp:]HOST:PORT", help="where ground-station MAVLink goes (127.0.0.1:14550)")
    p.add_argument("--onboard-port", type=int, help="shortcut: --onboard-url 127.0.0.1:PORT")
    p.add_argument("--gcs-port", type=int, help="shortcut: --gcs-url 127.0.0.1:PORT")
    p.add_argument("--onboard-bind-port", type=int, help="local port for the onboard link (0 = ephemeral)")
    p.add_argument("--gcs-bind-port", type=int, help="local port for the ground-station link (0 = ephemeral)")
    p.add_argument("--duration-s", type=float, help="stop after this much sim time")
    p.add_argument("--onboard-serial-baud", type=int, metavar="BAUD",
                   help="serve the onboard link on a pty shaped to BAUD (8N1) instead of UDP, e.g. 921600")
    p.add_argument("--onboard-serial-link", metavar="PATH", help="symlink to that pty (e.g. ./ttyTHS1)")
    p.add_argument("--autopilot", choices=["px4-1.13", "px4-1.15", "ardupilot-4.5"],
                   help="firmware profile: version, parameters, offboard rules (default: the config's "
                        "autopilot.profile, px4-1.13)")
    p.add_argument("--mixer", choices=["airframe", "passthrough"],
                   help="px4-1.13 group-0 mixer: airframe (roll/pitch/yaw/thrust, the default) or passthrough "
                        "(per-motor commands, what offboard_mode motors needs)")
    p.add_argument("--truth-log", metavar="FILE", help="write the true pose at 100 Hz here (CSV, host monotonic "
                                                       "clock; for tests and benches, sim/truth_log.py)")
    p.add_argument("--estimate", choices=["ev", "truth"],
                   help="the autopilot's estimate: ev = its IMU fused with the vision odometry it receives "
                        "(default, as a real PX4/ArduPilot); truth = truth plus noise, for a sim used alone")
    p.add_argument("--mocap-port", type=int, help="port of the simulated mocap server: QTM RT TCP, or NatNet UDP command port (0 = ephemeral)")
    add_profile_argument(p, default=None)


def config_with_overrides(args) -> SimVehicleConfig:
    import msgspec

    cfg = load_config(args.config)
    m = cfg.mavlink
    changes = {}
    if args.onboard_url or args.onboard_port:
        changes["onboard_target"] = args.onboard_url or f"127.0.0.1:{args.onboard_port}"
    if args.gcs_url or args.gcs_port:
        changes["gcs_target"] = args.gcs_url or f"127.0.0.1:{args.gcs_port}"
    if getattr(args, "onboard_serial_baud", None) is not None:
        if args.onboard_serial_baud <= 0:
            raise ConfigError(f"--onboard-serial-baud must be positive, got {args.onboard_serial_baud}")
        changes["onboard_serial_baud"] = args.onboard_serial_baud
    if getattr(args, "onboard_serial_link", None):
        changes["onboard_serial_link"] = args.onboard_serial_link
    if args.onboard_bind_port is not None:
        changes["onboard_bind_port"] = args.onboard_bind_port
    if args.gcs_bind_port is not None:
        changes["gcs_bind_port"] = args.gcs_bind_port
    for key, value in changes.items():
        if key.endswith("target"):
            try:
                parse_target(value)
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
    cfg = msgspec.structs.replace(cfg, mavlink=msgspec.structs.replace(m, **changes))
    if args.servo_board:
        cfg = msgspec.structs.replace(cfg, sim=msgspec.structs.replace(cfg.sim, servo_board=args.servo_board))
    # --profile, else $RINGROTOR_SIM_PROFILE (the HIL tests' conftest pins it), else the config's.
    profile = getattr(args, "profile", None) or os.environ.get(PROFILE_ENV) or None
    if profile:
        load_profile(profile)            # a bad name fails here, before anything starts
        cfg = msgspec.structs.replace(cfg, sim=msgspec.structs.replace(cfg.sim, profile=profile))
    if args.faults:
        cfg = msgspec.structs.replace(cfg, faults=[*cfg.faults, *load_faults(args.faults)])
    if args.world:
        cfg = msgspec.structs.replace(cfg, world=msgspec.structs.replace(cfg.world, file=args.world))
    ap_changes = {k: v for k, v in (("profile", getattr(args, "autopilot", None)),
                                    ("mixer", getattr(args, "mixer", None))) if v}
    if ap_changes:
        cfg = msgspec.structs.replace(cfg, autopilot=msgspec.structs.replace(cfg.autopilot, **ap_changes))
    if getattr(args, "estimate", None):
        cfg = msgspec.structs.replace(cfg, estimate=msgspec.structs.replace(cfg.estimate, source=args.estimate))
    if getattr(args, "mocap_port", None) is not None:
        if not 0 <= args.mocap_port <= 65535:
            raise ConfigError(f"--mocap-port {args.mocap_port}: not a port")
        cfg = msgspec.structs.replace(cfg, mocap=msgspec.structs.replace(cfg.mocap, port=args.mocap_port))
    return cfg


def run(args) -> int:
    cfg = config_with_overrides(args)
    with SimVehicle(cfg, args.status_file, args.truth_log) as vehicle:
        previous = {s: signal.signal(s, lambda *_: vehicle.stop()) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            print(f"ringrotor-sim vehicle: {vehicle.describe()}", flush=True)
            vehicle.run(args.duration_s)
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
        print(f"ringrotor-sim vehicle: stopped after {vehicle.steps * vehicle.dt_s:.1f} s, "
              f"{vehicle.overruns} overruns", flush=True)
        for failure in vehicle.failures:
            print(f"ringrotor-sim vehicle: FAILED: {failure}", flush=True)
    return 1 if vehicle.failed else 0
