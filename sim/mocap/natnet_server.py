"""An OptiTrack NatNet server (what Motive streams) for the simulated vehicle's pose, unicast.

Written from the NatNet protocol (bitstream versions 3.0, 3.1, 4.0 and 4.1: Motive 2.x, 3.0 and
3.1+), not from any client's code. Everything is little endian over UDP:

- every message is ``<u16 message id><u16 payload bytes>`` + payload. Ids: 0 CONNECT, 1 SERVERINFO,
  2 REQUEST, 3 RESPONSE, 4 REQUEST_MODELDEF, 5 MODELDEF, 6 REQUEST_FRAMEOFDATA, 7 FRAMEOFDATA,
  8 MESSAGESTRING, 9 DISCONNECT, 10 KEEPALIVE, 100 UNRECOGNIZED_REQUEST.
- the command socket (Motive's port 1510) takes the client's requests. CONNECT registers the
  sender's address as a unicast client and is answered with SERVERINFO: the application name
  (256 bytes, NUL padded), its version and the NatNet version (4 x u8 each), then (NatNet ≥ 3) the
  high-resolution clock frequency (u64, ticks/s), the data port (u16), a multicast flag (u8) and
  the multicast group (4 x u8). KEEPALIVE (or any request) keeps a unicast client alive; a client
  silent for ``CLIENT_TIMEOUT_S`` is dropped, as is one that sends DISCONNECT.
  REQUEST_MODELDEF → MODELDEF (the rigid body's name and id); REQUEST_FRAMEOFDATA → the latest
  frame; REQUEST carries a NUL-terminated command string: ``FrameRate`` and
  ``UnitsToMillimeters`` are answered with an f32, ``CurrentMode`` with an i32 (0: live),
  anything else with UNRECOGNIZED_REQUEST.
- unicast frames go to the address and port the client's CONNECT came from (its command socket:
  where OptiTrack's NatNetClient.py sample and ``natnet`` read unicast frames), one FRAMEOFDATA
  datagram per capture, at the capture rate. Multicast is not served (everything here stays on
  127.0.0.1).
- FRAMEOFDATA: ``<i32 frame number>``, then the data sets, each a ``<i32 count>`` (NatNet 4.1: and
  an ``<i32 bytes>`` of the set) and its items: marker sets (none), legacy other markers (none),
  rigid bodies (one: ``<i32 id><3 x f32 position m><4 x f32 quaternion x y z w><f32 mean marker
  error m><i16 params>``, params bit 0 = tracking valid; an untracked body is sent with the bit
  cleared and a zero pose, as Motive does), skeletons, assets (4.1), labeled markers, force
  plates, devices (all none); then the suffix: ``<u32 timecode><u32 timecode sub><f64 timestamp
  s>``, three u64 high-resolution stamps (camera mid-exposure, data received, transmit), NatNet
  4.1: ``<u32 precision seconds><u32 precision fraction>``, ``<i16 params>`` and the ``<i32 0>``
  end-of-data tag.
- MODELDEF: ``<i32 count>``, per description ``<i32 type>`` (1 = rigid body; NatNet 4.1: then
  ``<i32 bytes>``) and the rigid body: name (NUL-terminated), ``<i32 id><i32 parent id><3 x f32
  offset>``, ``<i32 marker count>``, the markers' positions (3 x f32 each), their active labels
  (i32 each), and (NatNet ≥ 4.0) their names.

Positions are in metres (Motive's default unit) in the lab frame the cameras were calibrated in
(Motive streams Y up by default: ``lab_to_enu_wxyz`` says where it sits; docs/mocap.md).
Single-threaded and non-blocking: the sim loop calls :meth:`NatNetServer.step` every physics step.
"""
from __future__ import annotations

import enum
import logging
import select
import socket
import struct
from dataclasses import dataclass

import numpy as np

from sim.mocap.capture import MocapCapture, MocapFrame, MocapServer
from sim.mocap.config import MocapServerCfg

log = logging.getLogger(__name__)

HEADER = struct.Struct("<HH")
SERVER_INFO_V3 = struct.Struct("<QHB4s")
RIGID_BODY = struct.Struct("<i3f4ffh")
APP_NAME = "Motive (ringrotor-sim)"
APP_VERSION = (3, 1, 0, 0)
CLOCK_HZ = 10_000_000                    # the high-resolution stamps' ticks per second
CLIENT_TIMEOUT_S = 10.0                  # a unicast client silent this long is dropped
POLL_PERIOD_S = 0.004                    # sim time between polls of the command socket
MAX_DATAGRAM = 65507
BODY_ID = 1
# the rigid body's markers in its own frame (m): four on the ring, as defined in Motive
MARKERS_M = ((0.12, 0.0, 0.02), (0.0, 0.12, 0.02), (-0.12, 0.0, 0.02), (0.0, -0.09, 0.03))


class MessageId(enum.IntEnum):
    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    UNRECOGNIZED_REQUEST = 100


def message(msg_id: MessageId, payload: bytes) -> bytes:
    return HEADER.pack(int(msg_id), len(payload)) + payload


def _version(text: str) -> tuple[int, int]:
    major, minor = (int(x) for x in text.split("."))
    return major, minor


def _dataset(version: tuple[int, int], items: list[bytes]) -> bytes:
    body = b"".join(items)
    head = struct.pack("<i", len(items))
    if version >= (4, 1):
        head += struct.pack("<i", len(body))
    return head + body


def _cstr(text: str) -> bytes:
    return text.encode("utf-8") + b"\0"


def encode_server_info(version: tuple[int, int], data_port: int) -> bytes:
    payload = APP_NAME.encode("utf-8")[:255].ljust(256, b"\0") + bytes(APP_VERSION) + bytes((*version, 0, 0))
    if version >= (3, 0):
        payload += SERVER_INFO_V3.pack(CLOCK_HZ, data_port, 0, bytes(4))
    return message(MessageId.SERVERINFO, payload)


def encode_model_def(version: tuple[int, int], body_name: str) -> bytes:
    rb = _cstr(body_name) + struct.pack("<ii3f", BODY_ID, -1, 0.0, 0.0, 0.0)
    rb += struct.pack("<i", len(MARKERS_M)) + b"".join(struct.pack("<3f", *m) for m in MARKERS_M)
    rb += b"".join(struct.pack("<i", 0) for _ in MARKERS_M)
    if version >= (4, 0):
        rb += b"".join(_cstr(f"Marker{i + 1}") for i in range(len(MARKERS_M)))
    head = struct.pack("<i", 1)                   # rigid-body description
    if version >= (4, 1):
        head += struct.pack("<i", len(rb))
    return message(MessageId.MODELDEF, struct.pack("<i", 1) + head + rb)


def encode_frame(version: tuple[int, int], frame: MocapFrame) -> bytes:
    """A FRAMEOFDATA message with the one rigid body (positions in metres)."""
    tracked = frame.pos_lab_mm is not None
    if tracked:
        pos = (np.asarray(frame.pos_lab_mm, dtype=float) / 1000.0).tolist()
        w, x, y, z = (float(v) for v in frame.q_lab_body)
        rb = RIGID_BODY.pack(BODY_ID, *pos, x, y, z, w, frame.residual_mm / 1000.0, 0x01)
    else:
        rb = RIGID_BODY.pack(BODY_ID, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0x00)
    out = [struct.pack("<i", frame.frame_number),
           _dataset(version, []),                 # marker sets
           _dataset(version, []),                 # legacy other markers
           _dataset(version, [rb]),               # rigid bodies
           _dataset(version, [])]                 # skeletons
    if version >= (4, 1):
        out.append(_dataset(version, []))         # assets
    out += [_dataset(version, []), _dataset(version, []), _dataset(version, [])]   # markers, plates, devices
    t_s = frame.timestamp_us * 1e-6
    ticks = int(frame.timestamp_us * (CLOCK_HZ // 1_000_000))
    suffix = struct.pack("<IId", 0, 0, t_s)
    if version >= (3, 0):
        suffix += struct.pack("<QQQ", ticks, ticks, ticks)
    if version >= (4, 1):
        sec = int(t_s)
        suffix += struct.pack("<II", sec, int((t_s - sec) * 2**32) & 0xFFFFFFFF)
    suffix += struct.pack("<hi", 0, 0)            # frame params, end-of-data tag
    out.append(suffix)
    return message(MessageId.FRAMEOFDATA, b"".join(out))


@dataclass
class ServerStats:
    clients_accepted: int = 0
    clients_dropped: int = 0         # silent past CLIENT_TIMEOUT_S, or DISCONNECT
    requests: int = 0
    keepalives: int = 0
    unrecognized: int = 0
    frames_captured: int = 0
    frames_sent: int = 0
    frames_dropped: int = 0          # the send failed (the client's socket buffer is full)
    frames_untracked: int = 0        # captured while the body was hidden (dropout fault)


class NatNetServer(MocapServer):
    """Use as a context manager; :attr:`port` is the bound UDP command port."""

    def __init__(self, cfg: MocapServerCfg, seed: int = 1, clock=None):
        """``clock() -> s``: Motive's clock for the frame timestamps (wall time; None: the sim
        time passed to :meth:`step`)."""
        self.cfg = cfg
        self.version = _version(cfg.natnet_version)
        self.stats = ServerStats()
        self.capture = MocapCapture(cfg, seed, clock)
        self.captures = self.capture.captures
        self._clients: dict[tuple, float] = {}      # address → last heard (sim time)
        self._next_poll_s = 0.0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((cfg.bind_host, cfg.port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]


    def step(self, now_s: float, pos_enu_m: np.ndarray, quat_enu_flu: np.ndarray, tracked: bool = True,
             frozen: bool = False) -> None:
        """One sim step: capture a frame when one is due, send the frames whose latency has passed
        to every unicast client, serve the requests. ``tracked=False``: the body is hidden;
        ``frozen=True``: the cameras keep sending the last pose (a stuck pipeline)."""
        released = self.capture.step(now_s, pos_enu_m, quat_enu_flu, tracked, frozen)
        if now_s + 1e-9 >= self._next_poll_s:
            self._next_poll_s = now_s + POLL_PERIOD_S
            self._serve(now_s)
        for frame in released:
            data = encode_frame(self.version, frame)
            for addr in list(self._clients):
                self._send(addr, data, frame=True)

    # -------------------------------------------------------------- requests
    def _serve(self, now_s: float) -> None:
        try:
            ready = select.select([self.sock], [], [], 0.0)[0]
        except (OSError, ValueError):
            return
        while ready:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:        # e.g. ICMP port unreachable from a client that left
                log.debug("natnet: recv failed: %s", exc)
                continue
            self._request(data, addr, now_s)
        for addr, seen in list(self._clients.items()):
            if now_s - seen > CLIENT_TIMEOUT_S:
                self._forget(addr, "silent")

    def _request(self, data: bytes, addr: tuple, now_s: float) -> None:
        if len(data) < HEADER.size:
            return
        msg_id, size = HEADER.unpack_from(data)
        payload = data[HEADER.size:HEADER.size + size]
        self.stats.requests += 1
        if msg_id == MessageId.CONNECT:
            if addr not in self._clients:
                self.stats.clients_accepted += 1
                log.info("mocap: NatNet client %s:%d connected", *addr[:2])
            self._clients[addr] = now_s
            self._send(addr, encode_server_info(self.version, self.port))
            return
        if addr in self._clients:
            self._clients[addr] = now_s
        if msg_id == MessageId.KEEPALIVE:
            self.stats.keepalives += 1
        elif msg_id == MessageId.DISCONNECT:
            self._forget(addr, "disconnected")
        elif msg_id == MessageId.REQUEST_MODELDEF:
            self._send(addr, encode_model_def(self.version, self.cfg.body_name))
        elif msg_id == MessageId.REQUEST_FRAMEOFDATA:
            if self.capture.latest is not None:
                self._send(addr, encode_frame(self.version, self.capture.latest), frame=True)
        elif msg_id == MessageId.REQUEST:
            self._command(addr, payload.partition(b"\0")[0].decode("utf-8", "replace").strip())
        else:
            self._unrecognized(addr)

    def _command(self, addr: tuple, text: str) -> None:
        name = text.split(",")[0].strip().lower()
        if name == "framerate":
            self._send(addr, message(MessageId.RESPONSE, struct.pack("<f", self.cfg.rate_hz)))
        elif name == "unitstomillimeters":
            self._send(addr, message(MessageId.RESPONSE, struct.pack("<f", 1000.0)))
        elif name == "currentmode":
            self._send(addr, message(MessageId.RESPONSE, struct.pack("<i", 0)))
        else:
            self._unrecognized(addr)

    def _unrecognized(self, addr: tuple) -> None:
        self.stats.unrecognized += 1
        self._send(addr, message(MessageId.UNRECOGNIZED_REQUEST, b""))

    def _forget(self, addr: tuple, why: str) -> None:
        if self._clients.pop(addr, None) is not None:
            self.stats.clients_dropped += 1
            log.info("mocap: NatNet client %s:%d %s", addr[0], addr[1], why)

    def _send(self, addr: tuple, data: bytes, frame: bool = False) -> None:
        try:
            self.sock.sendto(data, addr)
        except (BlockingIOError, InterruptedError):
            if frame:
                self.stats.frames_dropped += 1
            return
        except OSError as exc:
            log.debug("natnet: send to %s:%d failed: %s", addr[0], addr[1], exc)
            if frame:
                self.stats.frames_dropped += 1
            return
        if frame:
            self.stats.frames_sent += 1

    def status(self) -> dict:
        self.stats.frames_captured, self.stats.frames_untracked = self.capture.frames_captured, self.capture.frames_untracked
        return {"protocol": "natnet", "natnet_version": self.cfg.natnet_version, "port": self.port,
                "clients": self.clients, "rate_hz": self.cfg.rate_hz, "latency_s": self.cfg.latency_s,
                "body": self.cfg.body_name, **vars(self.stats)}

    def close(self) -> None:
        self._clients.clear()
        self.sock.close()
