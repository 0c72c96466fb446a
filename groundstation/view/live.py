"""The live relay: the fleet's Zenoh telemetry and events as Foxglove channels (the same topics,
schemas and entities as a flight log, docs/flightlog.md), served by foxglove-sdk's WebSocket server.

Zenoh callbacks only queue (never block the network thread); one worker thread builds and
publishes. Per vehicle ``<id>``:
- ``/tf`` world → ``<id>/body`` for every telemetry message; ``/scene`` (entities ``<id>/vehicle``,
  ``<id>/path_ahead``) at most ``scene_rate_hz``; ``/path`` (``<id>/path_flown``) at ``path_rate_hz``;
  ``/log`` events and presence changes (name = the vehicle id);
- plot channels ``/<id>/state``, ``/<id>/size``, ``/<id>/thrusts``, ``/<id>/tracking``,
  ``/<id>/limits``, ``/<id>/mission_status``, ``/<id>/payload``, ``/<id>/links``, and the same
  without the prefix for the focused vehicle (``--vehicle``, default the first seen), so the
  repository's layout works live and on a log alike.
``/world`` (a sim world given with ``--world``) is re-sent every 2 s for clients that join later.
"""
from __future__ import annotations

import logging
import math
import queue
import threading
import time
from dataclasses import dataclass, field

import msgspec
import numpy as np

from onboard.interface import foxglove as fx
from onboard.interface import scene as sc

log = logging.getLogger(__name__)

PLOT_TOPICS = ("state", "size", "thrusts", "tracking", "limits", "mission_status", "payload", "links")


class Publisher:
    """Channels on a foxglove-sdk context, made on first use (JSON encoding, JSON Schema)."""

    def __init__(self, context):
        self.context = context
        self._channels: dict[str, object] = {}
        self._encoder = msgspec.json.Encoder()
        self.published = 0

    def channel(self, topic: str, schema_name: str, schema: bytes):
        """The channel of ``topic`` (advertised to clients from now on)."""
        import foxglove

        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=schema_name, encoding="jsonschema", data=schema),
                message_encoding="json", context=self.context)
        return ch

    def publish(self, topic: str, schema_name: str, schema: bytes, msg, log_time_ns: int) -> None:
        ch = self._channels.get(topic) or self.channel(topic, schema_name, schema)
        ch.log(msg if isinstance(msg, bytes) else self._encoder.encode(msg), log_time=log_time_ns)
        self.published += 1

    def foxglove(self, topic: str, name: str, msg, t_ns: int) -> None:
        self.publish(topic, name, fx.schema_bytes(name), msg, t_ns)

    def json(self, topic: str, msg: dict, t_ns: int) -> None:
        """A JSON channel with the flight log's schema of the same leaf name (``/rr1/size`` → ``/size``)."""
        key = "/" + topic.rsplit("/", 1)[-1]
        self.publish(topic, key.strip("/"), _json_schema_cached(key), msg, t_ns)

    def close(self) -> None:
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()


_SCHEMAS: dict[str, bytes] = {}


def _json_schema_cached(topic: str) -> bytes:
    if topic not in _SCHEMAS:
        from onboard.service.flightlog import CHANNELS, json_schema

        _SCHEMAS[topic] = json_schema(topic, CHANNELS.get(topic, {}))
    return _SCHEMAS[topic]


@dataclass
class _Vehicle:
    scene: sc.VehicleScene
    trail: sc.PathTrail = field(default_factory=sc.PathTrail)
    last_scene_s: float = -math.inf
    last_path_s: float = -math.inf
    path_sent: int = -1
    presence: str = "alive"
    telemetry: int = 0
    last_t_s: float | None = None     # the vehicle clock of its last telemetry


class FleetRelay:
    """Telemetry/events/presence in (any thread), Foxglove messages out (one worker thread)."""

    def __init__(self, publisher: Publisher, model, *, focus: str | None = None, world_entities=None,
                 scene_rate_hz: float = 10.0, path_rate_hz: float = 2.0, queue_size: int = 8192):
        self.pub = publisher
        self.model = model
        self.focus = focus
        self.world = world_entities or []
        self.scene_period_s = 1.0 / scene_rate_hz
        self.path_period_s = 1.0 / path_rate_hz
        self.vehicles: dict[str, _Vehicle] = {}
        self.dropped = 0
        self.handled = 0
        self._limits = {"thrust_max_n": model.config.rotor.thrust_max_n, "size_min_m": model.size_min_m,
                        "size_max_m": model.size_max_m}
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._stop = threading.Event()
        self._last_world = -math.inf
        # Channels exist before any client connects (a subscription sent right after a late
        # advertisement can be refused by the server); a vehicle's own appear when it does.
        for topic, name in (("/tf", fx.FRAME_TRANSFORMS), ("/scene", fx.SCENE_UPDATE), ("/path", fx.SCENE_UPDATE),
                            ("/log", fx.LOG), ("/world", fx.SCENE_UPDATE)):
            self.pub.channel(topic, name, fx.schema_bytes(name))
        for topic in PLOT_TOPICS:
            self.pub.channel(f"/{topic}", topic, _json_schema_cached(f"/{topic}"))
        self._thread = threading.Thread(target=self._run, name="foxglove-relay", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------ inputs (Zenoh threads)
    def _put(self, item) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def on_telemetry(self, tel) -> None:
        self._put(("tel", time.time_ns(), tel))

    def on_event(self, ev) -> None:
        self._put(("event", time.time_ns(), ev))

    def on_presence(self, presence) -> None:
        self._put(("presence", time.time_ns(), presence))

    # ------------------------------------------------------------ worker
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                kind, t_ns, item = self._queue.get(timeout=0.2)
            except queue.Empty:
                kind = None
            try:
                if kind == "tel":
                    self._telemetry(item, t_ns)
                elif kind == "event":
                    self._event(item, t_ns)
                elif kind == "presence":
                    self._presence(item, t_ns)
                if kind is not None:
                    self.handled += 1
                if self.world and time.monotonic() - self._last_world >= 2.0:
                    self._last_world = time.monotonic()
                    self.pub.foxglove("/world", fx.SCENE_UPDATE, fx.scene_update(self.world), time.time_ns())
            except Exception:  # noqa: BLE001 - one bad message must not stop the relay
                log.exception("foxglove relay: message not relayed")

    def _vehicle(self, vid: str) -> _Vehicle:
        v = self.vehicles.get(vid)
        if v is None:
            v = self.vehicles[vid] = _Vehicle(sc.VehicleScene(self.model, vid))
            for topic in PLOT_TOPICS:
                self.pub.channel(f"/{vid}/{topic}", topic, _json_schema_cached(f"/{topic}"))
            if self.focus is None:
                self.focus = vid
            log.info("view: vehicle %s", vid)
        return v

    def _plot(self, vid: str, topic: str, msg: dict, t_ns: int) -> None:
        self.pub.json(f"/{vid}/{topic}", msg, t_ns)
        if vid == self.focus:
            self.pub.json(f"/{topic}", msg, t_ns)

    def _telemetry(self, tel, t_ns: int) -> None:
        vid = tel.vehicle_id
        v = self._vehicle(vid)
        v.telemetry += 1
        v.last_t_s = tel.t_s
        pos, quat = tel.pose.pos_enu_m, tel.pose.quat_wxyz
        self.pub.foxglove("/tf", fx.FRAME_TRANSFORMS, v.scene.transforms(t_ns, pos, quat), t_ns)
        v.trail.add(pos)
        now = t_ns / 1e9
        ahead = list(getattr(tel, "path_ahead_enu_m", ()) or ())
        if now - v.last_scene_s >= self.scene_period_s - 1e-6:
            v.last_scene_s = now
            p = tel.payload
            dims = getattr(p, "dimensions_m", None)
            view = sc.PayloadView(getattr(p, "shape", "") or "box", tuple(dims), tuple(p.offset_body_m or (0, 0, 0))) \
                if p.attached and dims else None
            self.pub.foxglove("/scene", fx.SCENE_UPDATE, fx.scene_update([
                v.scene.vehicle_entity(t_ns, tel.size_m, tel.thrusts_n, view),
                v.scene.path_entity(t_ns, "path_ahead", ahead, sc.PATH_AHEAD_RGBA)]), t_ns)
        if now - v.last_path_s >= self.path_period_s - 1e-6 and (v.trail.version != v.path_sent
                                                                   or now - v.last_path_s >= 5.0):
            v.last_path_s, v.path_sent = now, v.trail.version   # unchanged: every 5 s, for late clients
            self.pub.foxglove("/path", fx.SCENE_UPDATE, fx.scene_update([
                v.scene.path_entity(t_ns, "path_flown", v.trail.with_current(pos), sc.PATH_FLOWN_RGBA)]), t_ns)
        t = tel.t_s
        self._plot(vid, "state", {"t_s": t, "pos_enu_m": pos, "vel_enu_m_s": tel.vel_enu_m_s, "quat_wxyz": quat}, t_ns)
        self._plot(vid, "size", {"t_s": t, "size_m": tel.size_m, "target_m": tel.size_target_m}, t_ns)
        self._plot(vid, "thrusts", {"t_s": t, "thrusts_n": tel.thrusts_n}, t_ns)
        if ahead:
            err = np.subtract(pos, ahead[0])
            self._plot(vid, "tracking", {"t_s": t, "error_m": float(np.linalg.norm(err)), "error_enu_m": err.tolist()},
                       t_ns)
        self._plot(vid, "limits", {"t_s": t, **self._limits}, t_ns)
        self._plot(vid, "mission_status", {"t_s": t, **msgspec.to_builtins(tel.mission)}, t_ns)
        self._plot(vid, "payload", {"t_s": t, "attached": tel.payload.attached, "mass_kg": tel.payload.mass_kg,
                                    "mass_estimate_kg": tel.payload.mass_estimate_kg}, t_ns)
        self._plot(vid, "links", {"t_s": t, "mavlink": msgspec.to_builtins(tel.mavlink),
                                  "servo": msgspec.to_builtins(tel.servo), "zenoh": {"state": v.presence}}, t_ns)

    def _event(self, ev, t_ns: int) -> None:
        self._vehicle(ev.vehicle_id)
        text = " ".join(x for x in (ev.kind.value + ":", ev.mission_id or "", ev.message) if x)
        self.pub.foxglove("/log", fx.LOG, fx.log_message(t_ns, fx.log_level(ev.kind.value), text, ev.vehicle_id), t_ns)

    def _presence(self, p, t_ns: int) -> None:
        v = self._vehicle(p.vehicle_id)
        v.presence = p.presence.value
        self.pub.foxglove("/log", fx.LOG, fx.log_message(t_ns, fx.log_level(v.presence),
                                                        f"link: vehicle {p.presence.value}", p.vehicle_id), t_ns)
        if v.last_t_s is not None:
            self._plot(p.vehicle_id, "links", {"t_s": v.last_t_s, "zenoh": {"state": v.presence}}, t_ns)

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)
