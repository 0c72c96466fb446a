"""Send a mission and follow it to its end through events and telemetry."""
from __future__ import annotations

import queue
import time
from collections.abc import Callable
from dataclasses import dataclass

from onboard.comms.station import GroundStation
from onboard.errors import LinkTimeout
from onboard.interface.schemas import (
    TERMINAL_EVENTS, Event, EventKind, Mission, MissionReply, MissionState, MissionStatus, Telemetry,
)

EVENT_GRACE_S = 1.0   # after telemetry shows a mission's end, how long to wait for its event

_TERMINAL_STATES = {MissionState.COMPLETED: EventKind.MISSION_COMPLETED,
                    MissionState.FAILED: EventKind.MISSION_FAILED,
                    MissionState.ABORTED: EventKind.MISSION_ABORTED}


@dataclass(frozen=True)
class Outcome:
    kind: EventKind  # MISSION_COMPLETED, _FAILED, _ABORTED or _REJECTED
    reply: MissionReply
    message: str = ""

    @property
    def succeeded(self) -> bool:
        return self.kind == EventKind.MISSION_COMPLETED


def send_and_follow(gs: GroundStation, vehicle_id: str, mission: Mission, *, timeout_s: float,
                    finish_timeout_s: float | None,
                    on_status: Callable[[MissionStatus], None] = lambda s: None,
                    on_event: Callable[[Event], None] = lambda e: None) -> Outcome:
    """Send ``mission``; with ``finish_timeout_s`` None return right after the reply.

    The ground station subscribes first and waits (up to ``timeout_s``) for one telemetry
    sample, so the vehicle knows the subscriptions before the mission starts (zenoh's
    declaration race). The end is seen in an event or, if that was lost, in telemetry.
    """
    inbox: queue.Queue = queue.Queue(maxsize=1000)

    def put(item) -> None:
        try:
            inbox.put_nowait(item)
        except queue.Full:
            pass  # telemetry repeats; a lost one does not matter

    gs.subscribe_events(vehicle_id, put)
    gs.subscribe_telemetry(vehicle_id, put)
    try:
        inbox.get(timeout=timeout_s)
    except queue.Empty:
        pass  # the vehicle may publish no telemetry: go on, the reply still tells
    reply = gs.send_mission(vehicle_id, mission, timeout_s)
    if not reply.accepted:
        return Outcome(EventKind.MISSION_REJECTED, reply, "; ".join(reply.reasons))
    if finish_timeout_s is None:
        return Outcome(EventKind.MISSION_ACCEPTED, reply)
    return follow(inbox.get, mission, reply, finish_timeout_s, on_status=on_status, on_event=on_event)


def follow(get: Callable[..., object], mission: Mission, reply: MissionReply, finish_timeout_s: float, *,
           on_status: Callable[[MissionStatus], None] = lambda s: None,
           on_event: Callable[[Event], None] = lambda e: None) -> Outcome:
    """Follow an accepted ``mission`` to its end. ``get(timeout=s)`` returns the next Event or
    Telemetry the caller's subscriptions received (``queue.Queue.get``; raises ``queue.Empty``).
    The end is seen in an event or, if that was lost, in telemetry; :class:`LinkTimeout` after
    ``finish_timeout_s``. The ground station's one follower: the CLI and the benches use it."""
    deadline = time.monotonic() + finish_timeout_s
    seen_in_telemetry: Outcome | None = None   # the end seen in telemetry, waiting for its event's reason
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            if seen_in_telemetry is not None:
                return seen_in_telemetry
            raise LinkTimeout(f"mission {mission.mission_id!r} did not end within "
                              f"{finish_timeout_s:g} s")
        try:
            item = get(timeout=min(remaining, 0.5))
        except queue.Empty:
            continue
        if isinstance(item, Event):
            if item.mission_id not in (None, mission.mission_id):
                continue
            on_event(item)
            if item.kind in TERMINAL_EVENTS and item.mission_id == mission.mission_id:
                return Outcome(item.kind, reply, item.message)
        elif isinstance(item, Telemetry) and item.mission.mission_id == mission.mission_id:
            on_status(item.mission)
            if item.mission.state in _TERMINAL_STATES and seen_in_telemetry is None:
                # Telemetry can show the end before the event that gives its reason arrives:
                # wait a little for it, then end on the telemetry (the event may have been lost).
                seen_in_telemetry = Outcome(_TERMINAL_STATES[item.mission.state], reply)
                deadline = min(deadline, time.monotonic() + EVENT_GRACE_S)
