"""The onboard mission executor: missions → segments → the 100 Hz reference window.

Each mission step runs as a small program (a generator, onboard/missions/programs/, looked up
by the step's type) that yields :class:`Segment` objects: a trajectory and a size profile L_ref(t) (times from the segment's start), a completion condition,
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
from collections.abc import Callable, Iterator
from dataclasses import replace

import numpy as np

from onboard.control.base import ReferenceWindow
from onboard.control.trajectories.reference import ReferenceBuilder
from onboard.control.trajectories.segments import Hold as HoldPath
from onboard.control.trajectories.size_profiles import ConstantSize
from onboard.frames import yaw_from_quat
from onboard.interface.catalogue import PayloadObject, default_catalogue
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.schemas import (
    Abort, CrossGap, Event, EventKind, Figure8, Grasp, Hold, Land, Mission, MissionReply, MissionState,
    MissionStatus, Morph, Release, Takeoff, step_name,
)
from onboard.interface.validation import MissionContext, validate_mission
from onboard.missions.config import ExecutorConfig
from onboard.missions.context import Anchor, MissionFailed, ProgramContext, Segment
from onboard.missions.planning import braking, gap_timing, limits_from_model
from onboard.missions.programs import program_for
from onboard.model import Payload, VehicleModel
from onboard.service.ports import VehicleSnapshot

__all__ = ["ExecutorConfig", "MissionExecutor", "Segment", "VehicleSnapshot", "builtin_sequence"]

log = logging.getLogger(__name__)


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
        # The state the step programs share (onboard/missions/context.py, programs/).
        self.ctx = ProgramContext(model, config, self.limits, self.catalogue)
        self._mission: Mission | None = None
        self._program: Iterator[Segment] | None = None
        self._pending: Mission | None = None
        self._state = MissionState.IDLE
        self._step_index = -1
        self._progress = 0.0
        self._hold_after_segment = False
        self._estopped = False
        self._size_target = model.size_max_m
        self._params: np.ndarray | None = None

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
            self._abort_locked(reason, self.ctx.now())
        self._flush()

    def estop(self) -> None:
        """Stop everything at once (the loop kills the motors). Missions are accepted again once
        the vehicle has been seen on the ground."""
        with self._lock:
            t = self.ctx.now()
            if self._state is MissionState.RUNNING or self._pending is not None:
                self._finish(MissionState.ABORTED, EventKind.MISSION_ABORTED, "e-stop", t)
            self._estopped = True
            self.ctx.estimator = None
            if self.ctx.anchor is not None:
                self.ctx.seg = self._idle_segment(grounded=True)
        self._flush()

    def crashed(self, reason: str) -> None:
        """The vehicle crashed (the autopilot says why): the running mission FAILS with the
        reason and nothing more is flown; as after an e-stop, missions are accepted again once the
        vehicle has been seen on the ground."""
        with self._lock:
            t = self.ctx.now()
            if self._state is MissionState.RUNNING or self._pending is not None:
                self._finish(MissionState.FAILED, EventKind.MISSION_FAILED, f"crashed: {reason}", t)
            self._estopped = True
            self.ctx.estimator = None
            if self.ctx.anchor is not None:
                self.ctx.seg = self._idle_segment(grounded=True)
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
            self.ctx.snap = snap
            if self.ctx.anchor is None:
                size0 = next((float(v) for v in (snap.size_target_m, snap.size_m) if math.isfinite(v)),
                             self.model.size_max_m)
                size0 = min(max(size0, self.model.size_min_m), self.model.size_max_m)
                self.ctx.anchor = Anchor(np.asarray(snap.pos_enu_m, float).copy(), yaw_from_quat(snap.quat_wxyz),
                                       size0, grounded=bool(snap.on_ground))
                self.ctx.seg = self._idle_segment()
            if self._estopped and snap.on_ground:
                self._estopped = False
            self.ctx.record(snap, self._size_target)
            try:
                self._tick(snap)
            except MissionFailed as exc:
                self._fail_locked(str(exc), snap)
            except Exception as exc:  # noqa: BLE001 - the loop must always get a reference
                log.exception("mission program error")
                self._fail_locked(f"internal error: {type(exc).__name__}: {exc}", snap)
            window = self._window(snap)
        self._flush()
        return window

    def payload(self) -> Payload | None:
        with self._lock:
            return self.ctx.payload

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
            return bool(self.ctx.seg is not None and self.ctx.seg.grounded)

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
            if self.ctx.estimator is None or self.ctx.snap is None:
                return None
            return self.ctx.estimator.estimate(self.ctx.model_cog_xy(self.ctx.snap.size_m))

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
            airborne=not snap.on_ground, payload_attached=self.ctx.payload is not None,
            payload_kg=self.ctx.payload.mass_kg if self.ctx.payload is not None else 0.0)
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
        seg = self.ctx.seg
        if seg.t0_s is None or not snap.ready_to_fly:
            seg.t0_s = snap.t_s   # the reference waits until the vehicle can follow it (armed, offboard)
        last = seg.data.get("_last_tick_s")
        if seg.pause is not None and last is not None and seg.pause(seg, snap, last - seg.t0_s):
            seg.t0_s += snap.t_s - last   # the segment's clock stands still: its reference waits
        seg.data["_last_tick_s"] = snap.t_s
        t_rel = snap.t_s - seg.t0_s
        if seg.grounded and self._state is not MissionState.RUNNING:
            self.ctx.anchor.pos_enu_m = np.asarray(snap.pos_enu_m, float).copy()
            seg.trajectory = HoldPath(self.ctx.anchor.pos_enu_m, 1.0, self.ctx.anchor.yaw_rad)
        if self.ctx.estimator is not None and math.isfinite(snap.size_m):
            self.ctx.estimator.update(snap.t_s, snap.thrusts_n, snap.quat_wxyz, snap.vel_enu_m_s,
                                   self.model.motor_positions_m(self.ctx.clamp_size(snap.size_m))[:, :2])
        if self._program is None:
            return
        if seg.monitor is not None:
            reason = seg.monitor(seg, snap, t_rel)
            if reason:
                raise MissionFailed(reason)
        if seg.done(seg, snap, t_rel):
            self._next_segment(snap)
        elif t_rel > seg.duration_s + (self.cfg.overtime_s if seg.overtime_s is None else seg.overtime_s):
            raise MissionFailed(f"{seg.name}: not completed {t_rel:.1f} s after its start "
                                 f"(planned {seg.duration_s:.1f} s)")

    def _start_mission(self, mission: Mission, snap: VehicleSnapshot) -> None:
        self._pending = None
        self.ctx.anchor = self._current_ref_anchor(snap)
        self._mission, self._state, self._step_index = mission, MissionState.RUNNING, -1
        self._hold_after_segment = False
        self._progress = 0.0
        self._program = self._mission_program(mission)
        self._emit(EventKind.MISSION_STARTED, mission.description, t_s=snap.t_s)
        self.ctx.seg = None
        self._next_segment(snap, first=True)

    def _next_segment(self, snap: VehicleSnapshot, first: bool = False) -> None:
        if not first:
            self.ctx.anchor = self._end_anchor(self.ctx.seg)
            if self._hold_after_segment:
                self._finish(MissionState.ABORTED, EventKind.MISSION_ABORTED,
                             "holding after the current segment (hold_here)", snap.t_s)
                self.ctx.seg = self._idle_segment()
                return
        try:
            seg = next(self._program)
        except StopIteration:
            self._finish(MissionState.COMPLETED, EventKind.MISSION_COMPLETED, "", snap.t_s)
            self.ctx.seg = self._idle_segment()
            return
        seg.t0_s = snap.t_s
        self.ctx.seg = seg
        log.debug("segment %s (%.2f s)", seg.name, seg.duration_s)

    def _mission_program(self, mission: Mission) -> Iterator[Segment]:
        for i, step in enumerate(mission.steps):
            self._step_index = i
            t_start = self.ctx.now()
            data = yield from program_for(step)(self.ctx, step)
            self._emit(EventKind.STEP_DONE, f"step {i} ({step_name(step)}) done",
                       data={"step_index": i, "step": step_name(step),
                             "duration_s": round(self.ctx.now() - t_start, 3), **(data or {})})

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
        snap = self.ctx.snap
        self.ctx.estimator = None
        if snap is None or self.ctx.anchor is None:
            return
        if (self.ctx.seg is not None and self.ctx.seg.grounded) or snap.on_ground:
            self.ctx.anchor = replace(self._current_ref_anchor(snap), grounded=True)
            self.ctx.seg = self._idle_segment()
            return
        seg = self.ctx.seg
        t_rel = snap.t_s - seg.t0_s if seg.t0_s is not None else 0.0
        f = seg.trajectory.sample(t_rel)
        size = float(seg.size.sample(t_rel)[0])
        path = braking(f.pos_enu_m[0], f.vel_enu_m_s[0], float(f.yaw_rad[0]), self.cfg.brake_a_m_s2)
        end = path.sample(path.duration_s)
        self.ctx.anchor = Anchor(end.pos_enu_m[0].copy(), float(end.yaw_rad[0]), size)
        self.ctx.seg = Segment("brake", path, ConstantSize(size), done=lambda *_: False,
                            duration_s=path.duration_s, t0_s=snap.t_s)

    # ================================================================== reference
    def _window(self, snap: VehicleSnapshot) -> ReferenceWindow:
        seg = self.ctx.seg
        if seg.t0_s is None or not snap.ready_to_fly:
            seg.t0_s = snap.t_s   # the reference waits until the vehicle can follow it (armed, offboard)
        t_rel = snap.t_s - seg.t0_s
        b = self._builder
        b.trajectory, b.size_profile = seg.trajectory, seg.size
        if b.payload is not self.ctx.payload:
            b.set_payload(self.ctx.payload)
        size_now = (min(max(float(snap.size_m), self.model.size_min_m), self.model.size_max_m)
                    if math.isfinite(snap.size_m) else None)  # no servo telemetry: the planned size
        window, self._params = b.build(t_rel, size_now)
        if seg.grounded:
            window.thrusts_n[:] = 0.0
        self._size_target = float(np.clip(window.size_m[0], self.model.size_min_m, self.model.size_max_m))
        return window

    def _idle_segment(self, grounded: bool | None = None) -> Segment:
        a = self.ctx.anchor
        if grounded is not None:
            a.grounded = grounded
        return Segment("idle", HoldPath(a.pos_enu_m, 1.0, a.yaw_rad), ConstantSize(a.size_m),
                       done=lambda *_: False, grounded=a.grounded)

    def _end_anchor(self, seg: Segment) -> Anchor:
        f = seg.trajectory.sample(seg.trajectory.duration_s)
        return Anchor(f.pos_enu_m[0].copy(), float(f.yaw_rad[0]),
                       float(seg.size.sample(seg.trajectory.duration_s + 1e3)[0]), grounded=seg.grounded)

    def _current_ref_anchor(self, snap: VehicleSnapshot) -> Anchor:
        seg = self.ctx.seg
        if seg is None or seg.t0_s is None:
            return self.ctx.anchor
        t_rel = snap.t_s - seg.t0_s
        f = seg.trajectory.sample(t_rel)
        return Anchor(f.pos_enu_m[0].copy(), float(f.yaw_rad[0]), float(seg.size.sample(t_rel)[0]),
                       grounded=seg.grounded)

    def _segment_frac(self) -> float:
        seg = self.ctx.seg
        if seg is None or seg.t0_s is None or self.ctx.snap is None or seg.duration_s <= 0:
            return 0.0
        return min((self.ctx.snap.t_s - seg.t0_s) / seg.duration_s, 1.0) * 0.99

    # ================================================================== helpers
    def _emit(self, kind: EventKind, message: str = "", mission_id: str | None = None,
              data: dict | None = None, t_s: float | None = None) -> None:
        mid = mission_id if mission_id is not None else (self._mission.mission_id if self._mission else None)
        self._events.append(Event(vehicle_id=self.vehicle_id, kind=kind, t_s=self.ctx.now() if t_s is None else t_s,
                                  message=message, mission_id=mid, data=_plain(data or {})))

    def _flush(self) -> None:
        with self._lock:
            events, self._events = self._events, []
        for ev in events:
            try:
                self._sink(ev)
            except Exception:  # noqa: BLE001 - a broken sink must not stop the control loop
                log.exception("event sink failed for %s", ev.kind.value)
