"""The vehicle's side of Zenoh: liveliness token, telemetry and events, the mission queryable,
the e-stop subscribers, and the watch on the ground stations' liveliness tokens.

Zenoh callbacks never block: a mission query is queued (bounded) and a worker thread decodes,
validates, calls ``on_mission`` and replies on the concrete key. E-stops call ``on_estop`` at
once, from the callback: it must be quick and idempotent. ANY sample on an e-stop key stops
the vehicle, even an undecodable or oversized one (fail safe). ``on_gs_lost``/``on_gs_back``
run on a watcher thread of their own.
"""
from __future__ import annotations

import enum
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from onboard.comms.config import ZenohConfig, open_session
from onboard.errors import ProtocolError
from onboard.interface import keys
from onboard.interface.schemas import (
    MAX_MISSION_BYTES, EStop, Event, EventKind, Mission, MissionReply, Telemetry, decode, encode,
    event_data, one_line,
)
from onboard.interface.validation import validate_mission

log = logging.getLogger(__name__)

MissionHandler = Callable[[Mission], MissionReply]
Validator = Callable[[Mission], list[str]]
MAX_ESTOP_BYTES = 4096  # larger e-stops still stop the vehicle, undecoded


class GsLink(str, enum.Enum):
    NONE_YET = "none_yet"  # no ground station seen since the endpoint opened
    PRESENT = "present"
    LOST = "lost"  # none present for gs_loss_timeout_s


@dataclass(frozen=True)
class GsStatus:
    state: GsLink
    stations: tuple[str, ...]  # ground stations whose token is present now
    absent_s: float  # how long none has been present (0 when one is)
    router_down: bool  # we reached them through a router and that link is gone as well


GsCallback = Callable[[GsStatus], None]


class VehicleEndpoint:
    """Open with a config; :meth:`close` (or ``with``) joins the threads and closes the session.

    Ground-station loss: once a ground station has been seen, ``on_gs_lost`` is called when no
    ``ringrotor/gs/<name>`` token has been present for ``gs_loss_timeout_s``, and ``on_gs_back``
    when one returns. A killed GS or a closed session is seen at once, a frozen one after the
    zenoh lease (``lease_ms`` on both sides).
    """

    def __init__(self, vehicle_id: str, config: ZenohConfig, on_mission: MissionHandler,
                 on_estop: Callable[[EStop], None], *, validator: Validator | None = None,
                 max_mission_bytes: int = MAX_MISSION_BYTES, queue_size: int = 8,
                 clock: Callable[[], float] = time.monotonic, worker_join_timeout_s: float = 5.0,
                 telemetry_rate_hz: float | None = None, on_gs_lost: GsCallback | None = None,
                 on_gs_back: GsCallback | None = None, gs_loss_timeout_s: float = 3.0,
                 announce_replies: bool = True):
        import zenoh

        self.vehicle_id = keys.check_vehicle_id(vehicle_id)
        self._on_mission, self._on_estop = on_mission, on_estop
        self._announce_replies = announce_replies
        self._validate = validator or validate_mission
        self._max_bytes, self._clock = max_mission_bytes, clock
        self._join_timeout_s = worker_join_timeout_s
        self._tel_period_s = 1.0 / telemetry_rate_hz if telemetry_rate_hz else 0.0
        self._tel_next_s = 0.0
        self._queries: queue.Queue = queue.Queue(maxsize=queue_size)
        self._closed = threading.Event()
        self.counters = {"missions": 0, "rejected": 0, "busy": 0, "estops": 0, "bad_estops": 0,
                         "gs_lost": 0, "gs_back": 0}
        if not gs_loss_timeout_s > 0:
            raise ValueError("gs_loss_timeout_s must be positive")
        self._on_gs_lost, self._on_gs_back = on_gs_lost, on_gs_back
        self._gs_timeout_s = gs_loss_timeout_s
        self._gs_lock, self._gs_changed = threading.Lock(), threading.Event()
        self._gs_present: set[str] = set()
        self._gs_empty_since = time.monotonic()
        self._gs_state, self._gs_via_router = GsLink.NONE_YET, False
        self._session = open_session(config, vehicle_id)
        try:
            s = self._session
            self._token = s.liveliness().declare_token(keys.alive(vehicle_id))
            self._gs_watcher = threading.Thread(target=self._watch_gs, name=f"gs-watch-{vehicle_id}",
                                                daemon=True)  # joined in close()
            self._gs_watcher.start()
            self._gs_sub = s.liveliness().declare_subscriber(keys.ALL_GS, self._gs_cb, history=True)
            self._tel_pub = s.declare_publisher(keys.telemetry(vehicle_id))  # DROP: latest matters
            self._evt_pub = s.declare_publisher(
                keys.events(vehicle_id), congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE)
            self._estop_subs = [s.declare_subscriber(k, self._estop_cb)
                                for k in (keys.estop(None), keys.estop(vehicle_id))]
            self._worker = threading.Thread(target=self._serve, name=f"mission-{vehicle_id}",
                                            daemon=True)  # joined in close()
            self._worker.start()
            self._queryable = s.declare_queryable(keys.mission(vehicle_id), self._query_cb)
        except BaseException:
            self._closed.set()
            self._gs_changed.set()
            self._session.close()
            raise

    # ------------------------------------------------------------------ publishing
    def publish_telemetry(self, telemetry: Telemetry) -> bool:
        """Publish, or skip (False) when called faster than ``telemetry_rate_hz``."""
        if self._tel_period_s:
            now = self._clock()
            if now < self._tel_next_s:
                return False
            self._tel_next_s = max(self._tel_next_s + self._tel_period_s, now + self._tel_period_s / 2)
        self._tel_pub.put(encode(telemetry))
        return True

    def publish_event(self, kind: EventKind, message: str = "", mission_id: str | None = None,
                      data: dict[str, Any] | None = None) -> None:
        """Reliable, congestion control BLOCK: may wait briefly when the link is saturated."""
        evt = Event(vehicle_id=self.vehicle_id, kind=kind, t_s=self._clock(), message=message,
                    mission_id=mission_id, data=event_data(data))
        self._evt_pub.put(encode(evt))

    # ------------------------------------------------------------------ e-stop
    def _estop_cb(self, sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), EStop, MAX_ESTOP_BYTES)
        except ProtocolError as exc:
            self.counters["bad_estops"] += 1
            log.warning("e-stop with an undecodable payload (%s): stopping anyway", exc)
            msg = EStop(reason="undecodable e-stop", sender="?")
        self.counters["estops"] += 1
        try:
            self._on_estop(msg)
        except Exception:  # the callback must never kill zenoh's thread
            log.exception("on_estop raised")
        if not self._closed.is_set():
            self.publish_event(EventKind.ESTOP, msg.reason, data={"sender": msg.sender,
                                                                   "key": str(sample.key_expr)})

    # ------------------------------------------------------------------ missions
    def _query_cb(self, query) -> None:
        try:
            self._queries.put_nowait(query)
        except queue.Full:
            self.counters["busy"] += 1
            self._reply(query, MissionReply(False, "", ["vehicle busy: too many pending missions"],
                                            self.vehicle_id))

    def _serve(self) -> None:
        while True:
            query = self._queries.get()
            if query is None:
                return
            try:
                self._reply(query, self._handle(query))
            except Exception:
                log.exception("mission query failed")

    def _handle(self, query) -> MissionReply:
        self.counters["missions"] += 1
        payload = query.payload
        try:  # the size is checked before anything is decoded
            mission = decode(b"" if payload is None else payload.to_bytes(), Mission,
                             self._max_bytes)
        except ProtocolError as exc:
            return self._rejected("", [str(exc)])
        try:
            reasons = list(self._validate(mission))
        except Exception as exc:  # a validator bug must still give a clear answer
            log.exception("mission validator raised")
            reasons = [f"vehicle error while validating: {exc}"]
        if reasons:
            return self._rejected(mission.mission_id, reasons)
        try:
            reply = self._on_mission(mission)
        except Exception as exc:
            log.exception("on_mission raised")
            return self._rejected(mission.mission_id, [f"vehicle error: {exc}"])
        kind = EventKind.MISSION_ACCEPTED if reply.accepted else EventKind.MISSION_REJECTED
        if not reply.accepted:
            self.counters["rejected"] += 1
        if self._announce_replies:  # else the handler publishes its own accepted/rejected event
            self.publish_event(kind, "; ".join(reply.reasons), reply.mission_id)
        return reply

    def _rejected(self, mission_id: str, reasons: list[str]) -> MissionReply:
        reasons = [one_line(r) for r in reasons]  # shown to the operator: one line each
        self.counters["rejected"] += 1
        log.info("mission %r rejected: %s", mission_id, "; ".join(reasons))
        self.publish_event(EventKind.MISSION_REJECTED, "; ".join(reasons), mission_id or None)
        return MissionReply(False, mission_id, reasons, self.vehicle_id)

    def _reply(self, query, reply: MissionReply) -> None:
        try:
            query.reply(keys.mission(self.vehicle_id), encode(reply))
        finally:
            query.drop()  # finalise now: the caller's get() ends without waiting for GC

    # ------------------------------------------------------------------ ground stations
    def _gs_cb(self, sample) -> None:
        import zenoh

        name = keys.gs_of(sample.key_expr)
        if name is None:
            return
        with self._gs_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._gs_present.add(name)
            else:
                self._gs_present.discard(name)
                if not self._gs_present:
                    self._gs_empty_since = time.monotonic()
        self._gs_changed.set()

    def gs_status(self) -> GsStatus:
        with self._gs_lock:
            present, since = tuple(sorted(self._gs_present)), self._gs_empty_since
            state = self._gs_state
        return GsStatus(state, present, 0.0 if present else time.monotonic() - since,
                        bool(not present and self._gs_via_router
                             and not self._session.info.routers_zid()))

    def _watch_gs(self) -> None:
        """Turn token changes into lost/back transitions, on this thread (never zenoh's)."""
        while not self._closed.is_set():
            wait_s = 1.0
            with self._gs_lock:
                present = bool(self._gs_present)
                remaining = self._gs_empty_since + self._gs_timeout_s - time.monotonic()
                previous = self._gs_state
                if present:
                    self._gs_state = GsLink.PRESENT
                elif previous is GsLink.PRESENT:
                    if remaining <= 0:
                        self._gs_state = GsLink.LOST
                    else:
                        wait_s = remaining
            if present and not self._gs_via_router:
                self._gs_via_router = bool(self._session.info.routers_zid())
            if previous is GsLink.LOST and present:
                self._gs_event("gs_back", self._on_gs_back)
            elif previous is GsLink.PRESENT and self._gs_state is GsLink.LOST:
                self._gs_event("gs_lost", self._on_gs_lost)
            self._gs_changed.wait(wait_s)
            self._gs_changed.clear()

    def _gs_event(self, what: str, callback: GsCallback | None) -> None:
        status = self.gs_status()
        self.counters[what] += 1
        log.warning("%s: ground station %s (%s)", self.vehicle_id,
                    "lost" if what == "gs_lost" else "back",
                    "router link down" if status.router_down else ", ".join(status.stations) or
                    f"none for {status.absent_s:.1f} s")
        if callback is not None:
            try:
                callback(status)
            except Exception:
                log.exception("%s callback raised", what)

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        self._gs_changed.set()
        self._gs_watcher.join(self._join_timeout_s)
        for entity in (self._gs_sub,):
            try:
                entity.undeclare()
            except Exception:
                log.debug("already undeclared", exc_info=True)
        try:
            self._queryable.undeclare()
        except Exception:
            log.debug("queryable already gone", exc_info=True)
        try:  # the queue may hold queries: the sentinel goes after them
            self._queries.put(None, timeout=self._join_timeout_s)
        except queue.Full:
            log.error("mission queue still full at close")
        self._worker.join(self._join_timeout_s)
        if self._worker.is_alive():
            log.error("mission worker still busy after %.1f s", self._join_timeout_s)
        self._session.close()

    def __enter__(self) -> "VehicleEndpoint":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
