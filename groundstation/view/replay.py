"""``ringrotor-gs view --log FILE.mcap``: a recorded flight served like a live one.

Every channel of the log is published with its own schema, at the recorded pace (``speed``),
with the recorded log times; the server's clock (the WebSocket ``time`` capability) follows the
log, so Foxglove shows the flight's own time. A world given with ``--world`` joins the log's
``/world`` entities. Reads a log cut short by a kill up to its last complete chunk.
"""
from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

from onboard.interface import foxglove as fx
from onboard.service.flightlog import read_records

log = logging.getLogger(__name__)
WORLD_EVERY_S = 2.0


def replay(path: Path, context, server, *, world=(), speed: float = 1.0, loop: bool = False,
           stop: threading.Event | None = None, duration_s: float | None = None,
           subscribed: threading.Event | None = None, hold: bool = False, on_done=None) -> int:
    """Publish the log's messages; returns how many were published. Every channel is advertised
    first; with ``subscribed``, the replay starts once a client has subscribed (plus 0.5 s for
    its other subscriptions). At the end ``on_done()``; with ``hold`` the channels stay
    advertised (the last world re-sent) until ``stop``."""
    from groundstation.view.live import Publisher

    stop = stop or threading.Event()
    schemas, channels, messages = read_records(Path(path))
    if not messages:
        return 0
    pub = Publisher(context)
    for ch in channels.values():
        schema = schemas.get(ch.schema_id)
        pub.channel(ch.topic, schema.name if schema else "", schema.data if schema else b"")
    if world:
        pub.channel("/world", fx.SCENE_UPDATE, fx.schema_bytes(fx.SCENE_UPDATE))
    start = time.monotonic()

    def out_of_time() -> bool:
        return stop.is_set() or (duration_s is not None and time.monotonic() - start > duration_s)

    if subscribed is not None:
        log.info("waiting for a Foxglove client to subscribe")
        while not subscribed.wait(0.1):
            if out_of_time():
                pub.close()
                return 0
        stop.wait(0.5)
    world = list(world)
    last_world: dict | None = {"deletions": [], "entities": world} if world else None
    published = 0
    try:
        while True:
            t0_log, t0_wall, last_world_sent = messages[0][1], time.monotonic(), -1e9
            if last_world is not None:
                pub.foxglove("/world", fx.SCENE_UPDATE, last_world, t0_log)
            for cid, t_ns, data in messages:
                due = t0_wall + (t_ns - t0_log) / 1e9 / speed
                while (wait := due - time.monotonic()) > 0:
                    if stop.wait(min(wait, 0.05)):
                        return published
                if out_of_time():
                    return published
                ch = channels[cid]
                schema = schemas.get(ch.schema_id)
                if ch.topic == "/world" and world:
                    msg = json.loads(data)
                    msg["entities"] = msg.get("entities", []) + world
                    last_world = msg
                    data = json.dumps(msg).encode()
                elif ch.topic == "/world":
                    last_world = json.loads(data)
                pub.publish(ch.topic, schema.name if schema else "", schema.data if schema else b"", data, t_ns)
                server.broadcast_time(t_ns)
                published += 1
                if last_world is not None and time.monotonic() - last_world_sent > WORLD_EVERY_S:
                    last_world_sent = time.monotonic()
                    pub.foxglove("/world", fx.SCENE_UPDATE, last_world, t_ns)
            if not loop:
                break
        if on_done is not None:
            on_done()
        while hold and not stop.wait(WORLD_EVERY_S):
            if last_world is not None:
                pub.foxglove("/world", fx.SCENE_UPDATE, last_world, messages[-1][1])
        return published
    finally:
        pub.close()
