"""A minimal client of Foxglove's WebSocket protocol (ws-protocol spec: serverInfo, advertise,
subscribe, binary message data frames), for the tests and the benchmark. Offers both subprotocol
names (``foxglove.sdk.v1``, ``foxglove.websocket.v1``). Needs the ``websockets`` package."""
from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 0x01


class FoxgloveClient:
    """``with FoxgloveClient(url) as c: c.run(on_message, until)``: subscribes to every channel
    advertised (or those ``topics`` accepts) and calls ``on_message(topic, log_time_ns, payload,
    rx_wall_s)`` for each message."""

    def __init__(self, url: str, topics: Callable[[str], bool] | None = None, open_timeout_s: float = 5.0):
        from websockets.sync.client import connect

        self._connection = connect(url, subprotocols=SUBPROTOCOLS, open_timeout=open_timeout_s,
                                   close_timeout=1.0, max_size=2**24)
        self.ws = self._connection.__enter__()
        self.accept = topics or (lambda topic: True)
        self.channels: dict[int, dict] = {}      # advertised now
        self.advertised: dict[str, str] = {}     # topic -> schema name, of every channel ever advertised
        self._subs: dict[int, int] = {}
        self.server_info: dict | None = None
        self.bytes_rx = 0
        self.resubscribed = 0
        self.messages = 0

    def _control(self, msg: dict) -> None:
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            new = []
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
                self.advertised[ch["topic"]] = ch.get("schemaName", "")
                if self.accept(ch["topic"]) and ch["id"] not in self._subs.values():
                    sub_id = max(self._subs, default=0) + 1
                    self._subs[sub_id] = ch["id"]
                    new.append({"id": sub_id, "channelId": ch["id"]})
            if new:
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
        elif op == "status" and "unknown channel" in msg.get("message", ""):
            # foxglove-sdk may refuse a subscription sent right after a channel's advertisement
            # (a race in the server): subscribe to it again.
            cid = int(msg["message"].rsplit(":", 1)[1])
            for sub_id, c in list(self._subs.items()):
                if c == cid:
                    time.sleep(0.02)
                    self.ws.send(json.dumps({"op": "unsubscribe", "subscriptionIds": [sub_id]}))
                    del self._subs[sub_id]
                    new_id = max(self._subs, default=0) + 1 + sub_id
                    self._subs[new_id] = cid
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": new_id, "channelId": cid}]}))
            self.resubscribed += 1
        elif op == "unadvertise":
            for cid in msg.get("channelIds", []):
                self.channels.pop(cid, None)

    def run(self, on_message, until: Callable[[], bool], timeout_s: float = 0.2) -> None:
        while not until():
            try:
                frame = self.ws.recv(timeout=timeout_s)
            except TimeoutError:
                continue
            rx = time.time()
            if isinstance(frame, str):
                self._control(json.loads(frame))
                continue
            self.bytes_rx += len(frame)
            if frame[0] != OP_MESSAGE_DATA:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            cid = self._subs.get(sub_id)
            ch = self.channels.get(cid)
            if ch is None:
                continue
            self.messages += 1
            if on_message is not None:
                on_message(ch["topic"], log_time, frame[13:], rx)

    def close(self) -> None:
        self._connection.__exit__(None, None, None)

    def __enter__(self) -> "FoxgloveClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
