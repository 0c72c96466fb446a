"""The onboard mission executor: missions → segments → the 100 Hz reference window.

Each mission step runs as a small program (a generator) that yields :class:`Segment` objects: a
trajectory and a size profile L_ref(t) (times from the segment's start), a completion condition,
and optionally a monitor that may fail the mission. A segment is planned when it starts, from the
previous segment's END REFERENCE (never the noisy measured state), so references stay smooth.
Dynamic steps (grasp: contact, land: touchdown) decide their next segment from what happened.

Threading: :meth:`submit`, :meth:`abort`, :meth:`estop`, :meth:`hold_here` may be called from
any thread (the Zenoh worker); :meth:`reference` from the control loop. One lock guards the
state; events are delivered to ``event_sink`` after the lock is released.
"""
from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from onboard.control.base import ReferenceWindow
from onboard.control.trajectories.figure8 import Figure8 as Figure8Path
from onboard.control.trajectories.minsnap import MinSnapTrajectory
from onboard.control.trajectories.reference import ReferenceBuilder
from onboard.control.trajectories.segments import Goto as GotoPath
from onboard.control.trajectories.segments import Hold as HoldPath
from onboard.control.trajectories.size_profiles import ConstantSize
from onboard.control.trajectories.template import Trajectory
from onboard.frames import rot_z, yaw_from_quat
from onboard.interface.catalogue import PayloadObject, default_catalogue, shape_inertia
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.schemas import (
    Abort, CrossGap, Event, EventKind, Figure8, Goto, Grasp, Hold, Land, Mission, MissionReply,
    MissionState, MissionStatus, Morph, Release, Takeoff, Trajectory as TrajectoryStep, step_name,
)
from onboard.interface.validation import MissionContext, validate_mission
from onboard.missions.config import ExecutorConfig
from onboard.missions.payload_estimator import PayloadEstimator
from onboard.missions.planning import (
    PeriodicSizeMorph, ShiftedSize, SizeSchedule, braking, gap_pass_size_m,
    gap_timing, limits_from_model, plan_gap,
)
from onboard.model import GRAVITY_M_S2, Payload, VehicleModel

log = logging.getLogger(__name__)


@dataclass
class VehicleSnapshot:
    """What the loop knows about the vehicle this period (ENU/FLU, SI)."""

    t_s: float
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    quat_wxyz: np.ndarray
    rate_flu_rad_s: np.ndarray
    size_m: float                     # measured
    size_target_m: float              # last commanded
    servo_ok: bool = True             # morphing available
    on_ground: bool = False
    thrusts_n: np.ndarray = field(default_factory=lambda: np.zeros(4))  # commanded
    battery_remaining_frac: float = float("nan")
    mass_kg_model: float = float("nan")  # what the controller currently assumes
    ready_to_fly: bool = True         # False while arming / switching to offboard: segment clocks wait


@dataclass
class _Anchor:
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


@dataclass(frozen=True)
class _Object:
    name: str
    shape: str
    dims_m: tuple[float, float, float]
    mass_kg: float | None                     # None: unknown, estimated in flight
    inertia_kg_m2: tuple[float, float, float] | None


class _MissionFailed(Exception):
    pass


def _plain(obj):
    """Event data as msgpack-encodable builtins (numpy scalars and arrays converted)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _changes_size(step) -> bool:
    return isinstance(step, (Morph, CrossGap, Grasp, Release)) or (
        isinstance(step, Figure8) and step.size_m is None)


def builtin_sequence() -> Mission:
    """Take off to 1 m, hover, morph L→S→L, one 8-figure at 1.5 m/s while morphing, land."""
    return Mission(mission_id="builtin", description="built-in flight sequence", steps=[
        Takeoff(altitude_m=1.0), Hold(duration_s=2.0), Morph(size_m=0.284), Hold(duration_s=1.0),
        Morph(size_m=0.414), Hold(duration_s=1.0),
        Figure8(v_max_m_s=1.5, size_m=None, loops=1, length_m=3.0, width_m=1.5),
        Hold(duration_s=1.0), Land()])


class MissionExecutor:
    """See the module docstring; the public methods are the onboard loop's interface."""

    def __init__(self, model: VehicleModel, limits: VehicleLimits, geofence: Geofence,
                 event_sink: Callable[[Event], None], vehicle_id: str, horizon_n: int = 20,
                 horizon_dt_s: float = 0.05, catalogue: dict[str, PayloadObject] | None = None,
                 config: ExecutorConfig = ExecutorConfig()):
        self.model = model
        self.cfg = config
        self.limits = limits_from_model(model, limits, config.servo)
        self.geofence = geofence
        self.catalogue = catalogue if catalogue is not None else default_catalogue()
        self.vehicle_id = vehicle_id
        self._sink = event_sink
        self._lock = threading.RLock()
        self._events: list[Event] = []
        self._builder = ReferenceBuilder(model, HoldPath(np.zeros(3), 1.0), ConstantSize(model.size_max_m),
                                         horizon=horizon_n, dt_s=horizon_dt_s)
        self._payload: Payload | None = None
        self._payload_contact_m: float | None = None
        self._estimator: PayloadEstimator | None = None
        self._anchor: _Anchor | None = None
        self._seg: Segment | None = None
        self._mission: Mission | None = None
        self._program: Iterator[Segment] | None = None
        self._pending: Mission | None = None
        self._state = MissionState.IDLE
        self._step_index = -1
        self._progress = 0.0
        self._hold_after_segment = False
        self._estopped = False
        self._snap: VehicleSnapshot | None = None
        self._size_target = model.size_max_m
        self._params: np.ndarray | None = None
        self._thrust_hist: deque[tuple[float, float]] = deque(maxlen=400)
        self._size_hist: deque[tuple[float, float, float]] = deque(maxlen=100)

    # ================================================================== public interface
    def submit(self, mission: Mission, snap: VehicleSnapshot) -> MissionReply:
        """Validate and start ``mission``; an abort-only mission aborts the running one."""
        with self._lock:
            reply = self._submit_locked(mission, snap)
            self._emit(EventKind.MISSION_ACCEPTED if reply.accepted else EventKind.MISSION_REJECTED,
                       "; ".join(reply.reasons), mission.mission_id, t_s=snap.t_s)
            if reply.accepted and mission.steps and isinstance(mission.steps[0], Abort) \
                    and len(mission.steps) == 1:
                self._abort_locked(f"abort requested by mission {mission.mission_id}", snap.t_s,
                                   aborted_id=mission.mission_id)
        self._flush()
        return reply

    def abort(self, reason: str) -> None:
        """Brake and hover in place (keeping the size and any payload); MISSION_ABORTED."""
        with self._lock:
            self._abort_locked(reason, self._now())
        self._flush()

    def estop(self) -> None:
        """Stop everything at once (the loop kills the motors). Missions are accepted again once
        the vehicle has been seen on the ground."""
        with self._lock:
            t = self._now()
            if self._state is MissionState.RUNNING or self._pending is not None:
                self._finish(MissionState.ABORTED, EventKind.MISSION_ABORTED, "e-stop", t)
            self._estopped = True
            self._estimator = None
            if self._anchor is not None:
                self._seg = self._idle_segment(grounded=True)
        self._flush()

    def hold_here(self, snap: VehicleSnapshot | None = None) -> None:
        """Finish the current segment, then end the mission (ABORTED) and hold there."""
        with self._lock:
            if self._state is MissionState.RUNNING:
                self._hold_after_segment = True
            self._pending = None

    def reference(self, snap: VehicleSnapshot) -> ReferenceWindow:
        """Advance the mission with this period's snapshot and return the reference window."""
        with self._lock:
            self._snap = snap
            if self._anchor is None:
                size0 = next((float(v) for v in (snap.size_target_m, snap.size_m) if math.isfinite(v)),
                             self.model.size_max_m)
                size0 = min(max(size0, self.model.size_min_m), self.model.size_max_m)
                self._anchor = _Anchor(np.asarray(snap.pos_enu_m, float).copy(), yaw_from_quat(snap.quat_wxyz),
                                       size0, grounded=bool(snap.on_ground))
                self._seg = self._idle_segment()
            if self._estopped and snap.on_ground:
                self._estopped = False
            self._record(snap)
            try:
                self._tick(snap)
            except _MissionFailed as exc:
                self._fail_locked(str(exc), snap)
            except Exception as exc:  # noqa: BLE001 - the loop must always get a reference
                log.exception("mission program error")
                self._fail_locked(f"internal error: {type(exc).__name__}: {exc}", snap)
            window = self._window(snap)
        self._flush()
        return window

    def payload(self) -> Payload | None:
        with self._lock:
            return self._payload

    def size_target_m(self) -> float:
        with self._lock:
            return self._size_target

    def stage_params(self) -> np.ndarray | None:
        """The (N+1, N_PARAMS) stage parameters matching the last window (row 0 at the measured
        size, payload included), or None before the first window."""
        with self._lock:
            return None if self._params is None else self._params.copy()

    def is_grounded(self) -> bool:
        """True when the reference is 'on the ground, no thrust' (landed or never took off)."""
        with self._lock:
            return bool(self._seg is not None and self._seg.grounded)

    def status(self) -> MissionStatus:
        with self._lock:
            m = self._mission
            n = len(m.steps) if m else 0
            prog = 0.0
            if self._state is MissionState.COMPLETED:
                prog = 1.0
            elif self._state is not MissionState.RUNNING:
                prog = self._progress
            elif m is not None and n and self._step_index >= 0:
                prog = max((self._step_index + self._segment_frac()) / n, self._progress)
            self._progress = prog
            name = step_name(m.steps[self._step_index]) if m and 0 <= self._step_index < n else ""
            return MissionStatus(mission_id=m.mission_id if m else None, state=self._state,
                                 step_index=self._step_index, step_name=name,
                                 progress_frac=float(min(max(prog, 0.0), 1.0)))

    def estimate(self):
        """The payload estimator's current estimate, or None when not estimating."""
        with self._lock:
            if self._estimator is None or self._snap is None:
                return None
            return self._estimator.estimate(self._model_cog_xy(self._snap.size_m))

    # ================================================================== submission
    def _submit_locked(self, mission: Mission, snap: VehicleSnapshot) -> MissionReply:
        def reply(reasons):
            return MissionReply(accepted=not reasons, mission_id=mission.mission_id,
                                reasons=list(reasons), vehicle_id=self.vehicle_id)

        is_abort = len(mission.steps) == 1 and isinstance(mission.steps[0], Abort)
        if is_abort:
            return reply([])
        if self._state is MissionState.RUNNING or self._pending is not None:
            running = self._mission.mission_id if self._mission else "?"
            return reply([f"mission {running!r} is running: only an abort is accepted until it ends"])
        if self._estopped and not snap.on_ground:
            return reply(["e-stop: missions are accepted again once the vehicle is on the ground"])
        reasons = self._check(mission, snap)
        if reasons:
            return reply(reasons)
        self._pending = mission
        return reply([])

    def _check(self, mission: Mission, snap: VehicleSnapshot) -> list[str]:
        battery = snap.battery_remaining_frac
        ctx = MissionContext(
            pos_enu_m=tuple(float(x) for x in snap.pos_enu_m), size_m=float(snap.size_m),
            battery_frac=float(battery) if math.isfinite(battery) else 1.0,
            airborne=not snap.on_ground, payload_attached=self._payload is not None,
            payload_kg=self._payload.mass_kg if self._payload is not None else 0.0)
        reasons = validate_mission(mission, self.limits, self.geofence, ctx, self.catalogue)
        for i, step in enumerate(mission.steps):
            where = f"step {i} ({step_name(step)}): "
            if _changes_size(step) and not snap.servo_ok:
                reasons.append(where + "morphing is unavailable (servo link down)")
            if isinstance(step, CrossGap) and all(math.isfinite(x) for x in (step.approach_m, step.speed_m_s)) \
                    and step.speed_m_s > 0:
                tm = gap_timing(step, self.cfg.gap_cruise_half_m)
                if tm.peak_acc_m_s2 > self.cfg.gap_max_acc_m_s2:
                    reasons.append(
                        where + f"approach_m {step.approach_m:g} m is too short to reach "
                        f"{step.speed_m_s:g} m/s with constant speed within {self.cfg.gap_cruise_half_m:g} m "
                        f"of the opening (needs {self.cfg.gap_cruise_half_m:g} m + an acceleration "
                        f"<= {self.cfg.gap_max_acc_m_s2:g} m/s²)")
        return reasons

    # ================================================================== the tick
    def _tick(self, snap: VehicleSnapshot) -> None:
        if self._pending is not None:
            self._start_mission(self._pending, snap)
        seg = self._seg
        if seg.t0_s is None or not snap.ready_to_fly:
            seg.t0_s = snap.t_s   # the reference waits until the vehicle can follow it (armed, offboard)
        t_rel = snap.t_s - seg.t0_s
        if seg.grounded and self._state is not MissionState.RUNNING:
            self._anchor.pos_enu_m = np.asarray(snap.pos_enu_m, float).copy()
            seg.trajectory = HoldPath(self._anchor.pos_enu_m, 1.0, self._anchor.yaw_rad)
        if self._estimator is not None and math.isfinite(snap.size_m):
            self._estimator.update(snap.t_s, snap.thrusts_n, snap.quat_wxyz, snap.vel_enu_m_s,
                                   self.model.motor_positions_m(self._clamp_size(snap.size_m))[:, :2])
        if self._program is None:
            return
        if seg.monitor is not None:
            reason = seg.monitor(seg, snap, t_rel)
            if reason:
                raise _MissionFailed(reason)
        if seg.done(seg, snap, t_rel):
            self._next_segment(snap)
        elif t_rel > seg.duration_s + (self.cfg.overtime_s if seg.overtime_s is None else seg.overtime_s):
            raise _MissionFailed(f"{seg.name}: not completed {t_rel:.1f} s after its start "
                                 f"(planned {seg.duration_s:.1f} s)")

    def _start_mission(self, mission: Mission, snap: VehicleSnapshot) -> None:
        self._pending = None
        self._anchor = self._current_ref_anchor(snap)
        self._mission, self._state, self._step_index = mission, MissionState.RUNNING, -1
        self._hold_after_segment = False
        self._progress = 0.0
        self._program = self._mission_program(mission)
        self._emit(EventKind.MISSION_STARTED, mission.description, t_s=snap.t_s)
        self._seg = None
        self._next_segment(snap, first=True)

    def _next_segment(self, snap: VehicleSnapshot, first: bool = False) -> None:
        if not first:
            self._anchor = self._end_anchor(self._seg)
            if self._hold_after_segment:
                self._finish(MissionState.ABORTED, EventKind.MISSION_ABORTED,
                             "holding after the current segment (hold_here)", snap.t_s)
                self._seg = self._idle_segment()
                return
        try:
            seg = next(self._program)
        except StopIteration:
            self._finish(MissionState.COMPLETED, EventKind.MISSION_COMPLETED, "", snap.t_s)
            self._seg = self._idle_segment()
            return
        seg.t0_s = snap.t_s
        self._seg = seg
        log.debug("segment %s (%.2f s)", seg.name, seg.duration_s)

    def _mission_program(self, mission: Mission) -> Iterator[Segment]:
        for i, step in enumerate(mission.steps):
            self._step_index = i
            t_start = self._now()
            data = yield from getattr(self, f"_prog_{step_name(step)}")(step)
            self._emit(EventKind.STEP_DONE, f"step {i} ({step_name(step)}) done",
                       data={"step_index": i, "step": step_name(step),
                             "duration_s": round(self._now() - t_start, 3), **(data or {})})

    def _finish(self, state: MissionState, kind: EventKind, message: str, t_s: float,
                mission_id: str | None = None) -> None:
        if self._program is not None:
            self._program.close()
        self._program = None
        self._pending = None
        self._state = state
        self._hold_after_segment = False
        self._emit(kind, message, mission_id, t_s=t_s)

    def _abort_locked(self, reason: str, t_s: float, aborted_id: str | None = None) -> None:
        if self._state is not MissionState.RUNNING and self._pending is None:
            self._emit(EventKind.MISSION_ABORTED, f"nothing to abort ({reason})", aborted_id, t_s=t_s)
            return
        self._finish(MissionState.ABORTED, EventKind.MISSION_ABORTED, reason, t_s)
        self._brake_and_hold()

    def _fail_locked(self, reason: str, snap: VehicleSnapshot) -> None:
        log.warning("mission failed: %s", reason)
        self._finish(MissionState.FAILED, EventKind.MISSION_FAILED, reason, snap.t_s)
        self._brake_and_hold()

    def _brake_and_hold(self) -> None:
        """Replace the current segment by a smooth stop at the current reference and a hover."""
        snap = self._snap
        self._estimator = None
        if snap is None or self._anchor is None:
            return
        if (self._seg is not None and self._seg.grounded) or snap.on_ground:
            self._anchor = replace(self._current_ref_anchor(snap), grounded=True)
            self._seg = self._idle_segment()
            return
        seg = self._seg
        t_rel = snap.t_s - seg.t0_s if seg.t0_s is not None else 0.0
        f = seg.trajectory.sample(t_rel)
        size = float(seg.size.sample(t_rel)[0])
        path = braking(f.pos_enu_m[0], f.vel_enu_m_s[0], float(f.yaw_rad[0]), self.cfg.brake_a_m_s2)
        end = path.sample(path.duration_s)
        self._anchor = _Anchor(end.pos_enu_m[0].copy(), float(end.yaw_rad[0]), size)
        self._seg = Segment("brake", path, ConstantSize(size), done=lambda *_: False,
                            duration_s=path.duration_s, t0_s=snap.t_s)

    # ================================================================== reference
    def _window(self, snap: VehicleSnapshot) -> ReferenceWindow:
        seg = self._seg
        if seg.t0_s is None or not snap.ready_to_fly:
            seg.t0_s = snap.t_s   # the reference waits until the vehicle can follow it (armed, offboard)
        t_rel = snap.t_s - seg.t0_s
        b = self._builder
        b.trajectory, b.size_profile = seg.trajectory, seg.size
        if b.payload is not self._payload:
            b.set_payload(self._payload)
        size_now = (min(max(float(snap.size_m), self.model.size_min_m), self.model.size_max_m)
                    if math.isfinite(snap.size_m) else None)  # no servo telemetry: the planned size
        window, self._params = b.build(t_rel, size_now)
        if seg.grounded:
            window.thrusts_n[:] = 0.0
        self._size_target = float(np.clip(window.size_m[0], self.model.size_min_m, self.model.size_max_m))
        return window

    def _idle_segment(self, grounded: bool | None = None) -> Segment:
        a = self._anchor
        if grounded is not None:
            a.grounded = grounded
        return Segment("idle", HoldPath(a.pos_enu_m, 1.0, a.yaw_rad), ConstantSize(a.size_m),
                       done=lambda *_: False, grounded=a.grounded)

    def _end_anchor(self, seg: Segment) -> _Anchor:
        f = seg.trajectory.sample(seg.trajectory.duration_s)
        return _Anchor(f.pos_enu_m[0].copy(), float(f.yaw_rad[0]),
                       float(seg.size.sample(seg.trajectory.duration_s + 1e3)[0]), grounded=seg.grounded)

    def _current_ref_anchor(self, snap: VehicleSnapshot) -> _Anchor:
        seg = self._seg
        if seg is None or seg.t0_s is None:
            return self._anchor
        t_rel = snap.t_s - seg.t0_s
        f = seg.trajectory.sample(t_rel)
        return _Anchor(f.pos_enu_m[0].copy(), float(f.yaw_rad[0]), float(seg.size.sample(t_rel)[0]),
                       grounded=seg.grounded)

    def _segment_frac(self) -> float:
        seg = self._seg
        if seg is None or seg.t0_s is None or self._snap is None or seg.duration_s <= 0:
            return 0.0
        return min((self._snap.t_s - seg.t0_s) / seg.duration_s, 1.0) * 0.99

    # ================================================================== helpers
    def _now(self) -> float:
        return self._snap.t_s if self._snap is not None else 0.0

    def _emit(self, kind: EventKind, message: str = "", mission_id: str | None = None,
              data: dict | None = None, t_s: float | None = None) -> None:
        mid = mission_id if mission_id is not None else (self._mission.mission_id if self._mission else None)
        self._events.append(Event(vehicle_id=self.vehicle_id, kind=kind, t_s=self._now() if t_s is None else t_s,
                                  message=message, mission_id=mid, data=_plain(data or {})))

    def _flush(self) -> None:
        with self._lock:
            events, self._events = self._events, []
        for ev in events:
            try:
                self._sink(ev)
            except Exception:  # noqa: BLE001 - a broken sink must not stop the control loop
                log.exception("event sink failed for %s", ev.kind.value)

    def _record(self, snap: VehicleSnapshot) -> None:
        self._thrust_hist.append((snap.t_s, float(np.sum(snap.thrusts_n))))
        self._size_hist.append((snap.t_s, float(snap.size_m), float(self._size_target)))

    def _mean_thrust(self, window_s: float) -> float:
        t_now = self._now()
        vals = [v for t, v in self._thrust_hist if t >= t_now - window_s]
        return float(np.mean(vals)) if vals else float("nan")

    def _model_mass(self) -> float:
        p = self._payload
        return self.model.config.mass.total_kg + (p.mass_kg if p is not None else 0.0)

    def _clamp_size(self, size_m: float) -> float:
        return min(max(float(size_m), self.model.size_min_m), self.model.size_max_m)

    def _model_cog_xy(self, size_m: float) -> np.ndarray:
        return self.model.at(self._clamp_size(size_m)).cog_m[:2]

    def _at_end(self, tol_m: float | None = None, settle_s: float = 0.0):
        tol = self.cfg.pos_tol_m if tol_m is None else tol_m

        def done(seg: Segment, snap: VehicleSnapshot, t_rel: float) -> bool:
            if t_rel < seg.trajectory.duration_s + settle_s:
                return False
            end = seg.trajectory.sample(seg.trajectory.duration_s).pos_enu_m[0]
            return float(np.linalg.norm(np.asarray(snap.pos_enu_m) - end)) <= tol
        return done

    def _move(self, name: str, goal, speed_m_s: float, size=None, **kw) -> Segment:
        a = self._anchor
        path = GotoPath(a.pos_enu_m, goal, v_max_m_s=speed_m_s, a_max_m_s2=self.cfg.a_max_m_s2,
                        yaw_start_rad=a.yaw_rad)
        return Segment(name, path, size or ConstantSize(a.size_m), done=self._at_end(kw.pop("tol_m", None),
                       kw.pop("settle_s", 0.0)), duration_s=path.duration_s, **kw)

    def _hover(self, name: str, size, done, duration_s: float, **kw) -> Segment:
        a = self._anchor
        return Segment(name, HoldPath(a.pos_enu_m, max(duration_s, 0.1), a.yaw_rad), size, done=done,
                       duration_s=duration_s, **kw)

    def _size_move(self, to_m: float, start_s: float = 0.0) -> SizeSchedule:
        d = to_m - self._anchor.size_m
        return SizeSchedule(self._anchor.size_m, (self.cfg.servo.ramp(start_s, d),) if abs(d) > 1e-4 else ())

    # ================================================================== step programs
    def _prog_takeoff(self, s: Takeoff):
        a = self._anchor
        goal = np.array([a.pos_enu_m[0], a.pos_enu_m[1], s.altitude_m])
        a.grounded = False
        yield self._move("takeoff", goal, self.limits.climb_speed_m_s)
        return {"altitude_m": s.altitude_m}

    def _prog_land(self, s: Land):
        a = self._anchor
        goal = np.array([a.pos_enu_m[0], a.pos_enu_m[1], self.cfg.ground_z_m - self.cfg.land_below_m])
        since: list[float] = []

        def landed(seg, snap, t_rel):
            if not snap.on_ground:
                since.clear()
                return False
            since.append(snap.t_s)
            return snap.t_s - since[0] >= self.cfg.land_settle_s

        seg = self._move("land", goal, self.limits.descent_speed_m_s)
        seg.done = landed
        yield seg
        self._anchor.grounded = True
        snap = self._snap
        self._anchor.pos_enu_m = np.asarray(snap.pos_enu_m, float).copy()
        return {"pos_enu_m": [round(float(x), 3) for x in snap.pos_enu_m]}

    def _prog_hold(self, s: Hold):
        yield self._hover("hold", ConstantSize(self._anchor.size_m),
                          lambda seg, snap, t: t >= s.duration_s, s.duration_s)
        return {}

    def _prog_goto(self, s: Goto):
        yield self._move("goto", np.asarray(s.pos_enu_m, float), s.speed_m_s)
        return {}

    def _prog_abort(self, s: Abort):  # handled at submission; a no-op if it ever runs
        return {}
        yield  # pragma: no cover

    def _size_reached(self, target_m: float):
        def done(seg, snap, t_rel):
            return (t_rel >= seg.duration_s
                    and abs(snap.size_m - target_m) <= self.cfg.size_tol_m + 0.002)
        return done

    def _prog_morph(self, s: Morph):
        sched = self._size_move(s.size_m)
        yield self._hover("morph", sched, self._size_reached(s.size_m), sched.end_time_s,
                          overtime_s=3.0)
        return {"size_m": s.size_m, "measured_size_m": round(float(self._snap.size_m), 4)}

    def _prog_trajectory(self, s: TrajectoryStep):
        a = self._anchor
        pts = [a.pos_enu_m, *[np.asarray(w, float) for w in s.waypoints_enu_m]]
        pts = [p for i, p in enumerate(pts) if i == 0 or np.linalg.norm(p - pts[i - 1]) > 1e-3]
        if len(pts) < 2:
            return {}
        path = MinSnapTrajectory(pts, [a.yaw_rad] * len(pts), v_max_m_s=s.v_max_m_s,
                                 a_max_m_s2=self.cfg.a_max_m_s2)
        yield Segment("trajectory", path, ConstantSize(a.size_m), done=self._at_end(),
                      duration_s=path.duration_s)
        return {"waypoints": len(pts) - 1}

    def _prog_figure8(self, s: Figure8):
        a = self._anchor
        centre = np.asarray(s.centre_enu_m if s.centre_enu_m is not None else a.pos_enu_m, float)
        if s.size_m is not None:
            sched = self._size_move(s.size_m)
            if sched.ramps:
                yield self._hover("morph", sched, self._size_reached(s.size_m), sched.end_time_s,
                                  overtime_s=3.0)
        if np.linalg.norm(centre - a.pos_enu_m) > 1e-3:
            yield self._move("figure8 transit", centre, self.limits.transit_speed_m_s)
        a = self._anchor
        omega = s.v_max_m_s / math.hypot(s.length_m / 2, s.width_m)
        ramp = min(3.0, 0.9 * math.pi / omega)
        path = Figure8Path(v_max_m_s=s.v_max_m_s, length_m=s.length_m, width_m=s.width_m,
                           centre_xy_m=centre[:2], height_m=centre[2], yaw_rad=a.yaw_rad,
                           loops=s.loops, ramp_s=ramp)
        if s.size_m is None:
            lo, hi = self.model.size_min_m, self.model.size_max_m
            other = lo if a.size_m - lo > hi - a.size_m else hi
            cycles = max(1, round(path.duration_s / self.cfg.figure8_morph_period_s))
            period = path.duration_s / cycles
            min_period = math.pi * abs(other - a.size_m) / self.cfg.servo.plan_rate_m_s
            if period < min_period:
                cycles = max(1, int(path.duration_s / min_period))
                period = path.duration_s / cycles
            size = PeriodicSizeMorph(a.size_m, other, period, cycles)
        else:
            size = ConstantSize(a.size_m)
        yield Segment("figure8", path, size, done=self._at_end(0.2), duration_s=path.duration_s)
        return {"v_max_m_s": s.v_max_m_s, "loops": s.loops, "morphing": s.size_m is None}

    def _prog_cross_gap(self, s: CrossGap):
        a, cfg = self._anchor, self.cfg
        holding = self._payload_contact_m if self._payload is not None else None
        pass_size = gap_pass_size_m(s, self.limits, holding)
        # Aim a tolerance below the pass size so the measured size is <= it at the ready point;
        # holding a payload the size stays (L_ref keeps squeezing below the contact size).
        aim = max(pass_size - cfg.size_tol_m, self.model.size_min_m) if holding is None else a.size_m
        plan = plan_gap(s, a.pos_enu_m, a.yaw_rad, a.size_m, aim, cfg.servo, ready_m=cfg.gap_ready_m,
                        cruise_half_m=cfg.gap_cruise_half_m, size_tol_m=cfg.size_tol_m,
                        transit_speed_m_s=self.limits.transit_speed_m_s, a_max_m_s2=cfg.a_max_m_s2,
                        brake_a_m_s2=cfg.brake_a_m_s2, size_max_m=max(a.size_m, aim))
        t_grid = np.arange(0.0, plan.trajectory.duration_s + 1.0, 0.01)
        predicted = cfg.servo.predict(plan.size, a.size_m, t_grid)
        record: dict = {"pass_size_m": round(pass_size, 4), "commanded_size_m": round(aim, 4)}

        def monitor(seg, snap, t_rel):
            # Past the commit point the servo must follow the plan, or we brake before the wall.
            if plan.t_commit_s <= t_rel and "commit_checked" not in record:
                record["commit_checked"] = True
                expect = float(np.interp(t_rel, t_grid, predicted))
                if abs(snap.size_m - expect) > 0.015:
                    return (f"cross_gap: the size ({snap.size_m:.3f} m) does not follow the plan "
                            f"({expect:.3f} m) before the opening: braking")
            if "size_at_plane_m" not in record and t_rel >= plan.t_plane_s:
                record["size_at_plane_m"] = round(float(snap.size_m), 4)
            if "size_at_ready_m" not in record and t_rel >= plan.t_ready_s:
                record["size_at_ready_m"] = round(float(snap.size_m), 4)
            return None

        yield Segment("cross_gap", plan.trajectory, plan.size, done=self._at_end(settle_s=0.2),
                      duration_s=plan.trajectory.duration_s, monitor=monitor)
        record.pop("commit_checked", None)
        record["ready_before_plane_m"] = cfg.gap_ready_m
        return record

    # ------------------------------------------------------------------ grasp / release
    def _resolve_object(self, s: Grasp) -> _Object:
        if s.object_id is not None:
            o = self.catalogue[s.object_id]
            return _Object(o.object_id, o.shape, o.dimensions_m, o.mass_kg, o.inertia_kg_m2)
        return _Object("object", "box", s.dimensions_m, s.mass_kg, s.inertia_kg_m2)

    def _prog_grasp(self, s: Grasp):
        cfg, lim = self.cfg, self.limits
        obj = self._resolve_object(s)
        o = np.asarray(s.object_pos_enu_m, float)
        half_h = obj.dims_m[2] / 2
        z_below = o[2] - half_h - cfg.grasp_clear_m - cfg.vehicle_half_height_m
        from_below = z_below >= cfg.grasp_min_approach_z_m
        z_app = z_below if from_below else o[2] + half_h + cfg.grasp_clear_m + cfg.vehicle_half_height_m
        # 1. approach: change height where we are, then move horizontally (never through the object)
        a = self._anchor
        legs = [np.array([a.pos_enu_m[0], a.pos_enu_m[1], z_app]), np.array([o[0], o[1], z_app])]
        open_size = SizeSchedule(a.size_m) if abs(a.size_m - lim.size_max_m) < 1e-4 else self._size_move(lim.size_max_m)
        for i, p in enumerate(legs):
            if np.linalg.norm(p - self._anchor.pos_enu_m) > 1e-3:
                yield self._move(f"grasp approach {i + 1}", p, lim.transit_speed_m_s, size=open_size)
                open_size = None
        if open_size is not None and open_size.ramps:
            yield self._hover("grasp open", open_size, self._size_reached(lim.size_max_m), open_size.end_time_s)
        # 2. rise (or descend) so the ring plane is at the object's COG height; settle there
        unknown = obj.mass_kg is None
        if unknown:
            self._estimator = PayloadEstimator(self.model.config.mass.total_kg, cfg.estimator)
        yield self._move("grasp align", o, cfg.grasp_rise_speed_m_s, tol_m=cfg.grasp_tol_m,
                         settle_s=cfg.grasp_settle_s, overtime_s=6.0)
        thrust_before = self._mean_thrust(0.5)
        baseline = False
        if unknown:
            baseline = self._estimator.mark_baseline(self._model_cog_xy(self._snap.size_m))
        # 3. contract below the object's footprint until the ring stalls against it
        footprint = max(obj.dims_m[0], obj.dims_m[1])
        expect_contact = self.model.size_for_opening_m(footprint)
        squeeze = max(expect_contact - cfg.grasp_squeeze_m, lim.size_min_m)
        contact: dict = {}
        contract = self._size_move(squeeze)

        def stalled(seg, snap, t_rel):
            return self._contact_detected(snap, contact)

        def no_object(seg, snap, t_rel):
            if snap.size_m <= lim.size_min_m + 0.002:
                return "grasp: the ring closed to S size without touching the object"
            return None

        yield self._hover("grasp contract", contract, stalled, contract.end_time_s, monitor=no_object,
                          overtime_s=3.0)
        t_contact = self._snap.t_s
        squeezing = ShiftedSize(contract, t_contact - self._seg.t0_s)  # L_ref keeps closing to ``squeeze``
        contact_size = contact["size_m"]
        self._anchor.size_m = squeeze  # keep squeezing: L_ref stays below the contact size
        # 4. the object is held: the model's payload changes at once (known) or when estimated
        snap = self._snap
        rel_body = rot_z(yaw_from_quat(snap.quat_wxyz)).T @ (o - np.asarray(snap.pos_enu_m, float))
        if obj.dims_m[0] >= obj.dims_m[1]:  # the ring centres the object along the squeezed axis
            rel_body[0] = 0.0
        else:
            rel_body[1] = 0.0
        data = {"contact_size_m": round(contact_size, 4), "expected_contact_size_m": round(expect_contact, 4),
                "thrust_sum_before_n": round(thrust_before, 3), "object": obj.name}
        if not unknown:
            self._set_payload(Payload(obj.mass_kg, self._body_inertia(obj.inertia_kg_m2, snap), rel_body,
                                      name=obj.name), contact_size)
            data.update(payload_kg=obj.mass_kg, estimated=False)
        else:
            est_box: dict = {}
            self._estimator.reset()

            def converged(seg, snap, t_rel):
                est = self._estimator.estimate(self._model_cog_xy(snap.size_m))
                est_box["est"] = est
                interim = est.payload_mass_kg if baseline else est.total_mass_kg - self.model.config.mass.total_kg
                if est.elapsed_s >= cfg.estimate_interim_s and 0.0 < interim <= lim.max_payload_kg:
                    # Fly with the running estimate meanwhile (the regression does not depend on
                    # the controller's model), so the vehicle sags less while it converges.
                    self._set_payload(Payload(interim, self._body_inertia(shape_inertia("box", obj.dims_m, interim),
                                                                         snap), rel_body, name=obj.name),
                                      contact_size)
                return est.converged and (not baseline or est.payload_mass_kg > 0)

            yield self._hover("grasp estimate", squeezing, converged, 0.0,
                              overtime_s=cfg.estimate_timeout_s)
            squeezing = ShiftedSize(squeezing, self._snap.t_s - self._seg.t0_s)
            est = est_box["est"]
            mass = est.payload_mass_kg if baseline else est.total_mass_kg - self.model.config.mass.total_kg
            if not (math.isfinite(mass) and mass > 0):
                raise _MissionFailed(f"grasp: implausible payload estimate {mass:.3f} kg")
            off = rel_body.copy()
            if baseline:
                off[:2] = np.clip(est.payload_offset_xy_m, -footprint / 2, footprint / 2)
            inertia = shape_inertia("box", obj.dims_m, mass)
            self._set_payload(Payload(mass, self._body_inertia(inertia, snap), off, name=obj.name), contact_size)
            self._estimator = None
            data.update(payload_kg=round(mass, 4), estimated=True, baseline=baseline,
                        estimate_time_s=round(self._snap.t_s - t_contact, 3),
                        estimate_rel_std=round(est.rel_std, 4),
                        offset_xy_m=[round(x, 4) for x in off[:2]])
        yield self._hover("grasp hold", squeezing, lambda seg, sn, t: t >= cfg.grasp_hold_s,
                          cfg.grasp_hold_s)
        data["thrust_sum_after_n"] = round(self._mean_thrust(0.7), 3)
        return data

    def _contact_detected(self, snap: VehicleSnapshot, out: dict) -> bool:
        """The size stalls above its target: measured rate far below the servo model's."""
        cfg = self.cfg
        hist = [h for h in self._size_hist if h[0] >= snap.t_s - 0.08]
        if len(hist) < 4:
            return False
        (t0, l0, _), (t1, l1, _) = hist[0], hist[-1]
        err = np.mean([l - r for _, l, r in hist])  # > 0: the target is below the size
        rate = (l0 - l1) / (t1 - t0)
        expected = err / cfg.servo.sigma_s
        if err > cfg.contact_min_error_m and rate < cfg.contact_stall_frac * expected:
            out.setdefault("since", snap.t_s)
            if snap.t_s - out["since"] >= cfg.contact_confirm_s:
                out["size_m"] = float(snap.size_m)
                return True
        else:
            out.pop("since", None)
        return False

    def _body_inertia(self, principal, snap: VehicleSnapshot) -> np.ndarray:
        r = rot_z(-yaw_from_quat(snap.quat_wxyz))  # object axes = world axes (yaw 0), into body axes
        return r @ np.diag(principal) @ r.T

    def _set_payload(self, payload: Payload | None, contact_size_m: float | None) -> None:
        self._payload = payload
        self._payload_contact_m = contact_size_m

    def _prog_release(self, s: Release):
        cfg, lim = self.cfg, self.limits
        yield self._move("release goto", np.asarray(s.pos_enu_m, float), lim.transit_speed_m_s)
        contact = self._payload_contact_m if self._payload_contact_m is not None else self._anchor.size_m
        mass = self._payload.mass_kg if self._payload is not None else 0.0
        released: dict = {}

        def opened(seg, snap, t_rel):
            if snap.size_m > contact + cfg.release_margin_m:
                released["thrust_held_n"] = self._mean_thrust(0.3)
                return True
            return False

        expand = self._size_move(lim.size_max_m, start_s=cfg.release_settle_s)
        yield self._hover("release open", expand, opened, expand.end_time_s,
                          overtime_s=cfg.release_timeout_s)
        self._set_payload(None, None)
        opening = ShiftedSize(expand, self._snap.t_s - self._seg.t0_s)
        settle: dict = {}

        def settled(seg, snap, t_rel):
            mg = self._model_mass() * GRAVITY_M_S2
            err = abs(self._mean_thrust(cfg.thrust_settle_s) - mg) / mg
            settle["err"] = err
            return t_rel >= max(cfg.thrust_settle_s, seg.duration_s) and err < cfg.thrust_settle_frac

        yield self._hover("release settle", opening, settled,
                          max(0.5, expand.end_time_s - (self._snap.t_s - self._seg.t0_s)),
                          overtime_s=cfg.release_timeout_s)
        return {"released_kg": mass, "thrust_sum_held_n": round(released["thrust_held_n"], 3),
                "thrust_sum_after_n": round(self._mean_thrust(0.5), 3),
                "thrust_settle_err_frac": round(settle.get("err", float("nan")), 4)}
