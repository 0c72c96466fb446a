"""In-process closed loop for missions: executor → controller → plant + world, 100 Hz control,
500 Hz physics, faster than real time. Mirrors what the onboard loop does with the executor
(snapshot in, reference window + stage parameters + size target + payload out). Used by the
mission tests and ``ringrotor-sim bench gap``."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from onboard.control.baselines.lee_pid import LeePidController
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.schemas import TERMINAL_EVENTS, Event, Mission, MissionReply
from onboard.missions import MissionExecutor, VehicleSnapshot
from onboard.model import VehicleModel
from sim.plant import Mismatch, PlantConfig
from sim.world import World, WorldConfig, load_world

CONTROL_DT_S = 0.01


@dataclass
class Flight:
    executor: MissionExecutor
    world: World
    plant: object
    events: list[Event] = field(default_factory=list)
    replies: list[MissionReply] = field(default_factory=list)
    rows: dict = field(default_factory=lambda: {k: [] for k in
                                                ("t", "p", "v", "q", "rp", "ryaw", "L", "Lr", "u", "m_model", "grounded")})

    def arr(self, key: str) -> np.ndarray:
        return np.asarray(self.rows[key])

    def kinds(self) -> list[str]:
        return [e.kind.value for e in self.events]

    def event(self, kind: str, **match) -> Event:
        for e in self.events:
            if e.kind.value == kind and all(e.data.get(k) == v for k, v in match.items()):
                return e
        raise AssertionError(f"no {kind} event {match or ''}; events: {self.kinds()}")

    def mean_thrust(self, t0: float, t1: float) -> float:
        t = self.arr("t")
        sel = (t >= t0) & (t < t1)
        return float(self.arr("u")[sel].sum(axis=1).mean())


class Sim:
    """One vehicle in one world; :meth:`run` steps it."""

    def __init__(self, world: WorldConfig | str | None = None, start_pos_enu_m=None,
                 mismatch: Mismatch = Mismatch(), seed: int = 0, model: VehicleModel | None = None,
                 pos_noise_m: float = 0.001, vel_noise_m_s: float = 0.005, controller=None,
                 limits: VehicleLimits | None = None, profile=None):
        """``profile`` (sim/profile.py) realistic: its own physics (truth drawn by ``seed``), its
        sensing (mocap, differentiated velocity, gyro) and its command delay; else the ideal plant
        with white noise on the state."""
        self.model = model or VehicleModel.default()
        cfg = load_world(world) if isinstance(world, str) else (
            world or WorldConfig(schema_version=1, name="empty"))
        self.world = World(cfg)   # the sim's own true vehicle, not the controller's model
        start, yaw = self.world.start_pose(start_pos_enu_m)   # default: the world's [start]
        self.world.check_start(start, yaw, self.model.size_max_m)
        self.plant = self.world.make_plant(PlantConfig(mismatch=mismatch), initial_pos_enu_m=start,
                                           profile=profile, seed=seed)
        self.realistic = profile is not None and profile.realistic
        if self.realistic:
            from sim.sensing import CommandDelay, SensorSuite

            self.sensors = SensorSuite(profile.sensing, seed, self.plant.config.dt_s)
            self.delay = CommandDelay(profile.timing)
        self.plant.x[6:10] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        if self.realistic:
            self.sensors.prime(self.plant.state())
        self.flight = Flight(None, self.world, self.plant)
        self.executor = MissionExecutor(self.model, limits or VehicleLimits(), Geofence(),
                                        self.flight.events.append, "sim-1")
        self.flight.executor = self.executor
        self.controller = controller or LeePidController(self.model)
        self.controller.reset()
        self.rng = np.random.default_rng(seed)
        self.noise = (pos_noise_m, vel_noise_m_s)
        self.t_s = 0.0

    def snapshot(self) -> VehicleSnapshot:
        s = self.plant.state()
        if self.realistic:   # what the profile's sensors say, not the truth
            e = self.sensors.estimate()
            pos, vel, quat, rate, size = e[0:3], e[3:6], e[6:10], e[10:13], float(self.sensors.size_m)
        else:
            pos = s.pos_enu_m + self.rng.normal(0, self.noise[0], 3)
            vel = s.vel_enu_m_s + self.rng.normal(0, self.noise[1], 3)
            quat, rate, size = s.quat_wxyz, s.rate_flu_rad_s, s.size_m
        return VehicleSnapshot(
            t_s=self.t_s, pos_enu_m=pos, vel_enu_m_s=vel, quat_wxyz=quat, rate_flu_rad_s=rate, size_m=size,
            size_target_m=self.plant.size_target_m, on_ground=s.on_ground,
            thrusts_n=self.plant.thrust_cmd_n.copy(), battery_remaining_frac=1.0,
            mass_kg_model=self.executor.ctx.model_mass())

    def submit(self, mission: Mission) -> MissionReply:
        reply = self.executor.submit(mission, self.snapshot())
        self.flight.replies.append(reply)
        return reply

    def run(self, duration_s: float, until_terminal: bool = True, extra_s: float = 0.5) -> Flight:
        """Step for at most ``duration_s``; stop ``extra_s`` after a terminal mission event."""
        substeps = round(CONTROL_DT_S / self.plant.config.dt_s)
        stop_at = math.inf
        n_events = len(self.flight.events)
        for _ in range(round(duration_s / CONTROL_DT_S)):
            snap = self.snapshot()
            window = self.executor.reference(snap)
            if self.executor.is_grounded() and snap.on_ground:
                thrusts = np.zeros(4)
            else:
                x = np.concatenate([snap.pos_enu_m, snap.vel_enu_m_s, snap.quat_wxyz, snap.rate_flu_rad_s])
                thrusts = self.controller.step(self.t_s, x, window, self.executor.stage_params()).thrusts_n
            self.plant.set_size_target_m(self.executor.size_target_m())
            if self.realistic:   # the command reaches the rotors after the profile's delay
                self.delay.push(self.t_s, thrusts)
            else:
                self.plant.set_thrust_command_n(thrusts)
            for _ in range(substeps):
                if self.realistic:
                    due = self.delay.due(self.plant.t_s)
                    if due is not None:
                        self.plant.set_thrust_command_n(due)
                    self.sensors.observe(self.plant.step())
                else:
                    self.plant.step()
                self.world.step(self.plant)
            r = self.flight.rows
            s = self.plant.state()
            for k, v in (("t", self.t_s), ("p", s.pos_enu_m), ("v", s.vel_enu_m_s), ("q", s.quat_wxyz),
                         ("rp", window.pos_enu_m[0]), ("ryaw", float(window.yaw_rad[0])),
                         ("L", s.size_m), ("Lr", window.size_m[0]), ("u", self.plant.thrust_cmd_n.copy()),
                         ("m_model", snap.mass_kg_model), ("grounded", self.executor.is_grounded())):
                r[k].append(v)
            self.t_s += CONTROL_DT_S
            if self.plant.crashed:
                break
            new = self.flight.events[n_events:]
            if until_terminal and math.isinf(stop_at) and any(
                    e.kind in TERMINAL_EVENTS and e.mission_id == (self.executor.status().mission_id) for e in new):
                stop_at = self.t_s + extra_s
            n_events = len(self.flight.events)
            if self.t_s >= stop_at:
                break
        return self.flight
