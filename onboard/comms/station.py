"""The ground station's side of Zenoh: fleet (liveliness), telemetry/events, missions, e-stop.

Subscriber callbacks run on zenoh's Python callback threads: the user callbacks given here
must be quick (store the latest sample, put into a queue), never block.
"""
from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from onboard.comms.config import ZenohConfig, open_session
from onboard.errors import LinkError, LinkTimeout, ProtocolError
from onboard.interface import keys
from onboard.interface.schemas import EStop, Event, EventKind, Mission, MissionReply, Telemetry, decode, encode

log = logging.getLogger(__name__)


class NotDelivered(LinkError):
    """No vehicle answered: nothing serves that vehicle's mission key (zenoh gives zero replies)."""


class Presence(str, enum.Enum):
    ALIVE = "alive"
    LOST = "lost"  # its token went away: the vehicle is gone
    UNKNOWN = "unknown"  # token gone together with our router: maybe only the router is down


@dataclass(frozen=True)
class VehiclePresence:
    vehicle_id: str
    presence: Presence
    since_s: float  # time.monotonic() of the last change


class Fleet:
    """Vehicle presence from a liveliness subscriber (with history). Thread-safe snapshot."""

    def __init__(self, session, on_change: Callable[[VehiclePresence], None] | None = None):
        self._session, self._on_change = session, on_change
        self._lock = threading.Lock()
        self._vehicles: dict[str, VehiclePresence] = {}
        self._via_router = False
        self._sub = session.liveliness().declare_subscriber(keys.ALL_ALIVE, self._cb, history=True)

    def _cb(self, sample) -> None:
        import zenoh

        vid = keys.vehicle_of(sample.key_expr)
        if vid is None:
            return
        routers = bool(self._session.info.routers_zid())
        if sample.kind == zenoh.SampleKind.PUT:
            presence = Presence.ALIVE
            self._via_router = self._via_router or routers
        else:  # a router outage also looks like DELETE: then we cannot tell
            presence = Presence.UNKNOWN if self._via_router and not routers else Presence.LOST
        state = VehiclePresence(vid, presence, time.monotonic())
        with self._lock:
            self._vehicles[vid] = state
        if self._on_change is not None:
            self._on_change(state)

    def snapshot(self) -> dict[str, VehiclePresence]:
        with self._lock:
            return dict(self._vehicles)

    def alive(self) -> list[str]:
        return sorted(v for v, s in self.snapshot().items() if s.presence is Presence.ALIVE)

    def close(self) -> None:
        self._sub.undeclare()


DEFAULT_GS_NAME = "ringrotor-gs"
MAX_STREAM_BYTES = 64 * 1024  # telemetry and events larger than this are dropped undecoded


def default_name(config: ZenohConfig) -> str:
    """The user name, else the mTLS certificate's common name, else ``ringrotor-gs``."""
    if config.user:
        return config.user
    if config.tls is not None and config.tls.enable_mtls and config.tls.connect_certificate:
        from onboard.comms.certs import common_name

        return common_name(config.tls.connect_certificate) or DEFAULT_GS_NAME
    return DEFAULT_GS_NAME


class GroundStation:
    """A Zenoh session for the operator's tools. Use as a context manager.

    While open it holds the liveliness token ``ringrotor/gs/<name>``: vehicles watch it to
    detect the loss of their ground station. ``name`` defaults to the zenoh user name, else the
    common name of the mTLS certificate: the names access control knows it by.
    Undecodable or oversized telemetry/events are dropped and counted in :attr:`dropped`.
    """

    def __init__(self, config: ZenohConfig, name: str | None = None,
                 max_message_bytes: int = MAX_STREAM_BYTES, announce: bool = True):
        """``announce=False``: hold no liveliness token (a passive viewer: vehicles neither count
        it as their ground station nor hold when it goes)."""
        self.name = keys.check_gs_name(name or default_name(config))
        self._max_bytes = max_message_bytes
        self._subs: list = []
        self._fleet: Fleet | None = None
        self._drop_lock = threading.Lock()
        self.dropped = {"telemetry": 0, "events": 0}
        self.session = open_session(config)
        self._token = None
        try:
            if announce:
                self._token = self.session.liveliness().declare_token(keys.gs_alive(self.name))
        except BaseException:
            self.session.close()
            raise

    @property
    def decode_errors(self) -> int:
        with self._drop_lock:
            return sum(self.dropped.values())

    # ------------------------------------------------------------------ fleet
    def vehicles(self, timeout_s: float = 1.0) -> list[str]:
        """Ids of vehicles whose liveliness token answers now (a one-off query)."""
        ids = set()
        for reply in self.session.liveliness().get(keys.ALL_ALIVE, timeout=timeout_s):
            if reply.ok is not None:
                vid = keys.vehicle_of(reply.ok.key_expr)
                if vid:
                    ids.add(vid)
        return sorted(ids)

    def fleet(self, on_change: Callable[[VehiclePresence], None] | None = None) -> Fleet:
        """Start (once) following the fleet's presence."""
        if self._fleet is None:
            self._fleet = Fleet(self.session, on_change)
        return self._fleet

    # ------------------------------------------------------------------ streams
    def _subscribe(self, key: str, cls, callback, counter: str) -> None:
        def cb(sample):
            try:
                msg = decode(sample.payload.to_bytes(), cls, self._max_bytes)
            except ProtocolError as exc:
                with self._drop_lock:
                    self.dropped[counter] += 1
                    n = self.dropped[counter]
                if n & (n - 1) == 0:  # 1st, 2nd, 4th, 8th...: a flood must not flood the log
                    log.warning("%s: dropped (%d so far): %s", sample.key_expr, n, exc)
                return
            callback(msg)

        self._subs.append(self.session.declare_subscriber(key, cb))

    def subscribe_telemetry(self, vehicle_id: str | None, callback: Callable[[Telemetry], None]):
        """Telemetry of one vehicle, or of all when ``vehicle_id`` is None."""
        self._subscribe(keys.telemetry(vehicle_id or "*"), Telemetry, callback, "telemetry")

    def subscribe_events(self, vehicle_id: str | None, callback: Callable[[Event], None]):
        self._subscribe(keys.events(vehicle_id or "*"), Event, callback, "events")

    # ------------------------------------------------------------------ missions
    def send_mission(self, vehicle_id: str, mission: Mission, timeout_s: float = 2.0) -> MissionReply:
        return self.send_mission_bytes(vehicle_id, encode(mission), timeout_s)

    def send_mission_bytes(self, vehicle_id: str, payload: bytes, timeout_s: float = 2.0) -> MissionReply:
        """Query the vehicle's mission key. Zero replies raise :class:`NotDelivered`; an
        answer later than ``timeout_s`` raises :class:`LinkTimeout`."""
        import zenoh

        replies = list(self.session.get(
            keys.mission(vehicle_id), payload=payload, timeout=timeout_s,
            congestion_control=zenoh.CongestionControl.BLOCK))
        if not replies:
            raise NotDelivered(f"mission not delivered: no vehicle {vehicle_id!r} is reachable")
        reply = replies[0]
        if reply.ok is None:
            text = reply.err.payload.to_string()
            if "timeout" in text.lower():
                raise LinkTimeout(f"vehicle {vehicle_id!r} did not answer within {timeout_s:g} s")
            raise ProtocolError(f"vehicle {vehicle_id!r} answered with an error: {text}")
        return decode(reply.ok.payload.to_bytes(), MissionReply)

    # ------------------------------------------------------------------ e-stop
    def estop(self, vehicle_id: str | None = None, reason: str = "operator e-stop",
              wait_match_s: float = 0.5) -> bool:
        """Publish one e-stop (reliable, congestion control BLOCK, real-time priority). Waits up
        to ``wait_match_s`` for a matching subscriber first (the declaration race); returns
        whether one matched."""
        import zenoh

        pub = self.session.declare_publisher(
            keys.estop(vehicle_id), congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME, express=True, reliability=zenoh.Reliability.RELIABLE)
        try:
            deadline = time.monotonic() + wait_match_s
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.005)
            pub.put(encode(EStop(reason=reason, sender=self.name)))
            return pub.matching_status.matching
        finally:
            pub.undeclare()

    def estop_confirmed(self, vehicle_id: str | None = None, reason: str = "operator e-stop",
                        timeout_s: float = 2.0, expected: set[str] | None = None,
                        ) -> tuple[set[str], set[str]]:
        """E-stop, repeated every 0.1 s until every expected vehicle (default: those alive now)
        acknowledged with an ``estop`` event, or ``timeout_s``. Returns (acked, expected)."""
        acked: set[str] = set()
        lock = threading.Lock()

        def on_event(evt: Event) -> None:
            if evt.kind == EventKind.ESTOP:
                with lock:
                    acked.add(evt.vehicle_id)

        self.subscribe_events(vehicle_id, on_event)
        deadline = time.monotonic() + timeout_s
        if expected is None:
            expected = ({vehicle_id} if vehicle_id else
                        set(self.vehicles(timeout_s=min(0.5, timeout_s))))
        while True:
            self.estop(vehicle_id, reason, wait_match_s=0.1)
            end = min(time.monotonic() + 0.1, deadline)
            while time.monotonic() < end:
                with lock:
                    if expected and expected <= acked:
                        return set(acked), expected
                time.sleep(0.005)
            if time.monotonic() >= deadline:
                with lock:
                    return set(acked), expected

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        if self.session.is_closed():
            return
        if self._fleet is not None:
            self._fleet.close()
        for entity in (*self._subs, self._token):
            if entity is not None:
                entity.undeclare()
        self.session.close()

    def __enter__(self) -> "GroundStation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
