"""What a mission step program works with: the segment it yields, where the previous one
ended (the anchor), the newest snapshot and the segment-building helpers.

A step program (onboard/missions/programs/) is a generator ``program(ctx, step)`` that yields
:class:`Segment` objects and returns a dict for the STEP_DONE event. It reads and changes the
mission's state only through the :class:`ProgramContext` the executor gives it (public
attributes and methods, never the executor's own), so programs live in their own modules.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from onboard.control.trajectories.segments import Goto as GotoPath
from onboard.control.trajectories.segments import Hold as HoldPath
from onboard.control.trajectories.size_profiles import ConstantSize
from onboard.control.trajectories.template import Trajectory
from onboard.frames import rot_z, yaw_from_quat
from onboard.interface.catalogue import PayloadObject
from onboard.interface.limits import VehicleLimits
from onboard.missions.config import ExecutorConfig
from onboard.missions.payload_estimator import PayloadEstimator
from onboard.missions.planning import SizeSchedule
from onboard.model import Payload, VehicleModel
from onboard.service.ports import VehicleSnapshot


class MissionFailed(Exception):
    """Raised by a step program: the mission fails with this message (the vehicle brakes, holds)."""


@dataclass
class Anchor:
    """Where the previous segment's reference ended (the next one starts there, at rest)."""

    pos_enu_m: np.ndarray
    yaw_rad: float
    size_m: float
    grounded: bool = False


@dataclass
class Segment:
    name: str
    trajectory: Trajectory
    size: object                              # SizeProfile: sample(t_s) -> sizes
    done: Callable[["Segment", VehicleSnapshot, float], bool]
    duration_s: float = 0.0                   # planned; overtime counts from here
    monitor: Callable[["Segment", VehicleSnapshot, float], str | None] | None = None
    grounded: bool = False                    # reference thrusts zero (on the ground)
    overtime_s: float | None = None
    t0_s: float | None = None
    data: dict = field(default_factory=dict)
    # True: the segment's clock stands still this period (its reference waits for the vehicle)
    pause: Callable[["Segment", VehicleSnapshot, float], bool] | None = None


class ProgramContext:
    """The mission state the step programs share with the executor (guarded by its lock)."""

    def __init__(self, model: VehicleModel, cfg: ExecutorConfig, limits: VehicleLimits,
                 catalogue: dict[str, PayloadObject]):
        self.model = model
        self.cfg = cfg
        self.limits = limits
        self.catalogue = catalogue
        self.anchor: Anchor | None = None
        self.seg: Segment | None = None
        self.snap: VehicleSnapshot | None = None
        self.payload: Payload | None = None
        self.payload_contact_m: float | None = None      # the ring's size when it closed on it
        self.estimator: PayloadEstimator | None = None
        self.thrust_hist: deque[tuple[float, float]] = deque(maxlen=400)
        # (t, measured size, commanded size, age of the measurement)
        self.size_hist: deque[tuple[float, float, float, float]] = deque(maxlen=100)

    def now(self) -> float:
        return self.snap.t_s if self.snap is not None else 0.0

    def record(self, snap: VehicleSnapshot, size_target_m: float) -> None:
        """This period's commanded thrust and (measured, commanded) size, for the programs."""
        self.thrust_hist.append((snap.t_s, float(np.sum(snap.thrusts_n))))
        self.size_hist.append((snap.t_s, float(snap.size_m), float(size_target_m), float(snap.size_age_s)))

    def mean_thrust(self, window_s: float) -> float:
        t_now = self.now()
        vals = [v for t, v in self.thrust_hist if t >= t_now - window_s]
        return float(np.mean(vals)) if vals else float("nan")

    def model_mass(self) -> float:
        p = self.payload
        return self.model.config.mass.total_kg + (p.mass_kg if p is not None else 0.0)

    def clamp_size(self, size_m: float) -> float:
        return min(max(float(size_m), self.model.size_min_m), self.model.size_max_m)

    def model_cog_xy(self, size_m: float) -> np.ndarray:
        return self.model.at(self.clamp_size(size_m)).cog_m[:2]

    def at_end(self, tol_m: float | None = None, settle_s: float = 0.0):
        tol = self.cfg.pos_tol_m if tol_m is None else tol_m

        def done(seg: Segment, snap: VehicleSnapshot, t_rel: float) -> bool:
            if t_rel < seg.trajectory.duration_s + settle_s:
                return False
            end = seg.trajectory.sample(seg.trajectory.duration_s).pos_enu_m[0]
            return float(np.linalg.norm(np.asarray(snap.pos_enu_m) - end)) <= tol
        return done

    def move(self, name: str, goal, speed_m_s: float, size=None, **kw) -> Segment:
        a = self.anchor
        path = GotoPath(a.pos_enu_m, goal, v_max_m_s=speed_m_s, a_max_m_s2=self.cfg.a_max_m_s2,
                        yaw_start_rad=a.yaw_rad)
        return Segment(name, path, size or ConstantSize(a.size_m), done=self.at_end(kw.pop("tol_m", None),
                       kw.pop("settle_s", 0.0)), duration_s=path.duration_s, **kw)

    def hover(self, name: str, size, done, duration_s: float, **kw) -> Segment:
        a = self.anchor
        return Segment(name, HoldPath(a.pos_enu_m, max(duration_s, 0.1), a.yaw_rad), size, done=done,
                       duration_s=duration_s, **kw)

    def lag_pause(self, max_lag_m: float, max_total_s: float):
        """A :attr:`Segment.pause`: the reference waits while the vehicle is more than ``max_lag_m``
        from it (a vehicle that cannot keep up, e.g. a HIL world behind real time, is not chased
        ever faster), for at most ``max_total_s`` in all, then the clock runs again."""
        state = {"s": 0.0, "last": None}

        def pause(seg: Segment, snap: VehicleSnapshot, t_rel: float) -> bool:
            ref = seg.trajectory.sample(max(t_rel, 0.0)).pos_enu_m[0]
            last, state["last"] = state["last"], snap.t_s
            lagging = float(np.linalg.norm(np.asarray(snap.pos_enu_m, float) - ref)) > max_lag_m
            if not lagging or state["s"] >= max_total_s:
                return False
            if last is not None:
                state["s"] += snap.t_s - last
            seg.data["paused_s"] = round(state["s"], 3)
            return True
        return pause

    def size_move(self, to_m: float, start_s: float = 0.0) -> SizeSchedule:
        d = to_m - self.anchor.size_m
        return SizeSchedule(self.anchor.size_m, (self.cfg.servo.ramp(start_s, d),) if abs(d) > 1e-4 else ())

    def size_reached(self, target_m: float):
        def done(seg, snap, t_rel):
            return (t_rel >= seg.duration_s
                    and abs(snap.size_m - target_m) <= self.cfg.size_tol_m + 0.002)
        return done

    def body_inertia(self, principal, snap: VehicleSnapshot) -> np.ndarray:
        r = rot_z(-yaw_from_quat(snap.quat_wxyz))  # object axes = world axes (yaw 0), into body axes
        return r @ np.diag(principal) @ r.T

    def set_payload(self, payload: Payload | None, contact_size_m: float | None) -> None:
        self.payload = payload
        self.payload_contact_m = contact_size_m
