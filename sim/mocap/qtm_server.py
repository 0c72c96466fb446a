"""A Qualisys Track Manager real-time (QTM RT) server for the simulated vehicle's pose.

It speaks the part of the QTM RT protocol (TCP, little endian, protocol versions 1.8-1.25) that
``qtm-rt`` and the Qualisys C++ SDK use for rigid bodies:

- framing: every packet is ``<u32 size incl. header><u32 type>`` + payload; types 0 error,
  1 command, 2 XML, 3 data, 4 no more data, 6 event. Command/error/XML payloads are
  NUL-terminated ASCII.
- on connect the server sends the command string ``QTM RT Interface connected``.
- commands (case-insensitive): ``Version n.m`` → ``Version set to n.m``; ``QTMVersion``;
  ``ByteOrder``; ``GetState`` (an event packet); ``GetParameters General|6D|All ...`` (XML with
  the capture frequency and the rigid bodies' names); ``GetCurrentFrame <components>`` (one data
  packet); ``StreamFrames AllFrames|Frequency:n|FrequencyDivisor:n <components>`` (data packets
  over the same TCP connection at that rate, no reply: the first frame is the answer) and
  ``StreamFrames Stop``; ``TakeControl``/``ReleaseControl``. Anything else → an error packet.
- data packets: ``<i64 timestamp_us><u32 frame_number><u32 component_count>``, then per
  component ``<u32 size incl. these 8 bytes><u32 type>`` and its body. 6D (type 5):
  ``<u32 body_count><u16 2D drop rate><u16 2D out-of-sync rate>`` then per body position (3 x f32,
  mm) and rotation (9 x f32, the matrix column by column); 6D residual (11) adds an f32 residual;
  6D Euler (6) has 3 x f32 angles in degrees (QTM's default "Qualisys standard" definition)
  instead of the matrix; 6D Euler residual (12). A body that is not tracked is all NaN.

Single-threaded and non-blocking: the sim loop calls :meth:`QtmRtServer.step` every physics step.
A client whose socket buffer is full loses frames (counted), as a slow TCP reader of QTM does.
"""
from __future__ import annotations

import enum
import logging
import math
import select
import socket
import struct
from dataclasses import dataclass, field

import numpy as np

from onboard.frames import qtm_euler_deg_from_quat, qtm_floats_from_rotmat, rotmat_from_quat
from sim.mocap.capture import MocapCapture, MocapFrame, MocapServer
from sim.mocap.config import MocapServerCfg

log = logging.getLogger(__name__)

HEADER = struct.Struct("<II")
DATA_HEADER = struct.Struct("<qII")
COMPONENT_HEADER = struct.Struct("<II")
SIXDOF_HEADER = struct.Struct("<IHH")
PROTOCOL_VERSIONS = (1, 8), (1, 25)     # oldest, newest supported
MAX_PENDING_BYTES = 256 * 1024            # per client; beyond: frames are dropped
MAX_COMMAND_BYTES = 64 * 1024
# Commands QTM answers with a fixed text.
_FIXED_REPLIES = {"qtmversion": "QTM Version is 2.25 (ringrotor-sim)", "byteorder": "Byte order is little endian",
                  "takecontrol": "You are now master", "releasecontrol": "You are now a regular client"}
POLL_PERIOD_S = 0.004                     # sim time between polls for commands and new clients


class PacketType(enum.IntEnum):
    ERROR = 0
    COMMAND = 1
    XML = 2
    DATA = 3
    NO_MORE_DATA = 4
    EVENT = 6


class Component(enum.IntEnum):
    SIXDOF = 5
    SIXDOF_EULER = 6
    SIXDOF_RES = 11
    SIXDOF_EULER_RES = 12


COMPONENT_NAMES = {"6d": Component.SIXDOF, "6deuler": Component.SIXDOF_EULER, "6dres": Component.SIXDOF_RES,
                   "6deulerres": Component.SIXDOF_EULER_RES}
EVENT_CONNECTED = 1


def packet(kind: PacketType, payload: bytes) -> bytes:
    return HEADER.pack(HEADER.size + len(payload), int(kind)) + payload


def text_packet(kind: PacketType, text: str) -> bytes:
    return packet(kind, text.encode("ascii", "replace") + b"\0")


def encode_frame(frame: MocapFrame, components: tuple[Component, ...]) -> bytes:
    """A QTM RT data packet with one rigid body in each requested 6D component."""
    parts = []
    tracked = frame.pos_lab_mm is not None
    for comp in components:
        pos = frame.pos_lab_mm.tolist() if tracked else [math.nan] * 3
        if comp in (Component.SIXDOF, Component.SIXDOF_RES):
            rot = qtm_floats_from_rotmat(rotmat_from_quat(frame.q_lab_body)) if tracked else [math.nan] * 9
        else:
            rot = qtm_euler_deg_from_quat(frame.q_lab_body).tolist() if tracked else [math.nan] * 3
        body = struct.pack(f"<{3 + len(rot)}f", *pos, *rot)
        if comp in (Component.SIXDOF_RES, Component.SIXDOF_EULER_RES):
            body += struct.pack("<f", frame.residual_mm if tracked else math.nan)
        data = SIXDOF_HEADER.pack(1, 0, 0) + body
        parts.append(COMPONENT_HEADER.pack(COMPONENT_HEADER.size + len(data), int(comp)) + data)
    return packet(PacketType.DATA, DATA_HEADER.pack(frame.timestamp_us, frame.frame_number, len(parts))
                  + b"".join(parts))


@dataclass
class ServerStats:
    clients_accepted: int = 0
    clients_rejected: int = 0
    commands: int = 0
    command_errors: int = 0
    frames_captured: int = 0
    frames_sent: int = 0
    frames_dropped: int = 0          # a client's socket buffer was full
    frames_untracked: int = 0        # captured while the body was hidden (dropout fault)


@dataclass
class _Client:
    sock: socket.socket
    addr: tuple
    rx: bytes = b""
    tx: bytearray = field(default_factory=bytearray)
    version: tuple[int, int] = PROTOCOL_VERSIONS[1]
    stream: tuple[Component, ...] = ()
    every_n: int = 1                  # stream every n-th capture frame
    closed: bool = False


class QtmRtServer(MocapServer):
    """Use as a context manager; :attr:`port` is the bound TCP port."""

    def __init__(self, cfg: MocapServerCfg, seed: int = 1, clock=None):
        """``clock() -> s``: the QTM computer's clock for the frame timestamps (wall time; None:
        the sim time passed to :meth:`step`)."""
        self.cfg = cfg
        self.stats = ServerStats()
        self.capture = MocapCapture(cfg, seed, clock)   # the simulated cameras (rate, noise, latency, faults)
        self.captures = self.capture.captures
        self._clients: list[_Client] = []
        self._next_poll_s = 0.0
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.listener.bind((cfg.bind_host, cfg.port))
        except OSError:
            self.listener.close()
            raise
        self.listener.listen(cfg.max_clients)
        self.listener.setblocking(False)
        self.port = self.listener.getsockname()[1]


    # --------------------------------------------------------------- capture
    def step(self, now_s: float, pos_enu_m: np.ndarray, quat_enu_flu: np.ndarray, tracked: bool = True,
             frozen: bool = False) -> None:
        """One sim step: capture a frame when one is due, send the frames whose latency has passed,
        serve the clients' commands. ``tracked=False``: the body is hidden (NaN frames);
        ``frozen=True``: the cameras keep sending the last pose (a stuck pipeline)."""
        released = self.capture.step(now_s, pos_enu_m, quat_enu_flu, tracked, frozen)
        # One zero-timeout select per step for the listener and every client (no exception-driven
        # accept()/recv() polling: this runs at the physics rate).
        # Commands and new clients are served every POLL_PERIOD_S, not every physics step.
        readable = set()
        if now_s + 1e-9 >= self._next_poll_s:
            self._next_poll_s = now_s + POLL_PERIOD_S
            socks = [self.listener, *(c.sock for c in self._clients)]
            try:
                readable = set(select.select(socks, [], [], 0.0)[0])
            except (OSError, ValueError):     # a socket closed under us: poll them one by one
                readable = set(socks)
        if self.listener in readable:
            self._accept()
        for c in list(self._clients):
            if c.sock in readable:
                self._read(c, now_s)
        for frame in released:
            for c in self._clients:
                if c.stream and frame.frame_number % c.every_n == 0:
                    self._queue_frame(c, frame, c.stream)
        for c in list(self._clients):
            self._flush(c)

    # ------------------------------------------------------------ connections
    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.debug("accept failed: %s", exc)
                return
            if len(self._clients) >= self.cfg.max_clients:
                self.stats.clients_rejected += 1
                sock.close()
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock, addr)
            self._clients.append(client)
            self.stats.clients_accepted += 1
            log.info("mocap: QTM RT client %s:%d connected", *addr[:2])
            client.tx += text_packet(PacketType.COMMAND, "QTM RT Interface connected")

    def _drop(self, c: _Client, why: str) -> None:
        if not c.closed:
            c.closed = True
            log.info("mocap: client %s:%d %s", c.addr[0], c.addr[1], why)
            c.sock.close()
            self._clients.remove(c)

    def _read(self, c: _Client, now_s: float) -> None:
        while True:
            try:
                data = c.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._drop(c, f"lost: {exc}")
                return
            if not data:
                self._drop(c, "disconnected")
                return
            c.rx += data
            if len(c.rx) > MAX_COMMAND_BYTES:
                self._drop(c, "sent an oversized command")
                return
        while len(c.rx) >= HEADER.size:
            size, kind = HEADER.unpack_from(c.rx)
            if size < HEADER.size or size > MAX_COMMAND_BYTES:
                self._drop(c, f"sent a bad packet size {size}")
                return
            if len(c.rx) < size:
                break
            payload, c.rx = c.rx[HEADER.size:size], c.rx[size:]
            self.stats.commands += 1
            if kind != PacketType.COMMAND:
                self._error(c, "Setting parameters is not supported" if kind == PacketType.XML else "Parse error")
                continue
            self._command(c, payload.rstrip(b"\0").decode("ascii", "replace").strip(), now_s)

    def _error(self, c: _Client, text: str) -> None:
        self.stats.command_errors += 1
        c.tx += text_packet(PacketType.ERROR, text)

    def _reply(self, c: _Client, text: str) -> None:
        c.tx += text_packet(PacketType.COMMAND, text)

    # -------------------------------------------------------------- commands
    def _command(self, c: _Client, text: str, now_s: float) -> None:
        words = text.split()
        if not words:
            self._error(c, "Parse error")
            return
        cmd, args = words[0].lower(), [w.lower() for w in words[1:]]
        if cmd in _FIXED_REPLIES:
            self._reply(c, _FIXED_REPLIES[cmd])
        elif cmd == "version":
            self._version(c, args)
        elif cmd == "getstate":
            c.tx += packet(PacketType.EVENT, bytes([EVENT_CONNECTED]))
        elif cmd == "getparameters":
            self._parameters(c, args)
        elif cmd == "getcurrentframe":
            comps = self._components(c, args)
            if comps is None:
                return
            if self.capture.latest is None:
                c.tx += packet(PacketType.NO_MORE_DATA, b"")
            else:
                self._queue_frame(c, self.capture.latest, comps)
        elif cmd == "streamframes":
            self._stream(c, args)
        elif cmd in ("new", "start", "stop", "close", "load", "save", "loadproject", "trig", "event",
                     "calibrate", "setqtmevent"):
            self._error(c, "Not supported by the simulated QTM")
        else:
            self._error(c, "Parse error")

    def _version(self, c: _Client, args: list[str]) -> None:
        try:
            major, minor = (int(x) for x in args[0].split("."))
        except (IndexError, ValueError):
            self._error(c, "Parse error")
            return
        if not PROTOCOL_VERSIONS[0] <= (major, minor) <= PROTOCOL_VERSIONS[1]:
            self._error(c, "Version NOT supported")
            return
        c.version = (major, minor)
        self._reply(c, f"Version set to {major}.{minor}")

    def _parameters(self, c: _Client, args: list[str]) -> None:
        known = {"all", "general", "3d", "6d", "analog", "force", "gazevector", "eyetracker", "image", "skeleton",
                 "skeleton:global", "calibration"}
        if not args or any(a not in known for a in args):
            self._error(c, "Parse error")
            return
        want = set(args)
        ver = f"{c.version[0]}.{c.version[1]}"
        xml = [f"<QTM_Parameters_Ver_{ver}>"]
        if want & {"all", "general"}:
            xml.append(f"<General><Frequency>{int(round(self.cfg.rate_hz))}</Frequency>"
                       "<Capture_Time>3600.000000</Capture_Time><Start_On_External_Trigger>false"
                       "</Start_On_External_Trigger></General>")
        if want & {"all", "6d"}:
            name = _xml_escape(self.cfg.body_name)
            legacy = "<Bodies>1</Bodies>" if c.version < (1, 21) else ""
            xml.append(f"<The_6D>{legacy}<Body><Name>{name}</Name><Enabled>true</Enabled>"
                       "<Color R=\"255\" G=\"0\" B=\"0\"/><MaximumResidual>10.000000</MaximumResidual>"
                       "<MinimumMarkersInBody>3</MinimumMarkersInBody><Points></Points>"
                       "<Data_origin X=\"0.000000\" Y=\"0.000000\" Z=\"0.000000\" Relative_body=\"0\">0</Data_origin>"
                       "</Body><Euler><First>X</First><Second>Y</Second><Third>Z</Third>"
                       "<Type>Local</Type></Euler></The_6D>")
        xml.append(f"</QTM_Parameters_Ver_{ver}>")
        c.tx += text_packet(PacketType.XML, "".join(xml))

    def _components(self, c: _Client, names: list[str]) -> tuple[Component, ...] | None:
        comps = []
        for n in names:
            if n not in COMPONENT_NAMES:
                self._error(c, f"Unknown or unsupported component {n}")
                return None
            comps.append(COMPONENT_NAMES[n])
        if not comps:
            self._error(c, "No components")
            return None
        return tuple(comps)

    def _stream(self, c: _Client, args: list[str]) -> None:
        if args == ["stop"]:
            c.stream = ()
            return
        if not args:
            self._error(c, "Parse error")
            return
        rate, rest = args[0], args[1:]
        if rest and rest[0].startswith("udp"):
            self._error(c, "UDP streaming is not supported by the simulated QTM")
            return
        if rate == "allframes":
            every = 1
        elif rate.startswith("frequency:") or rate.startswith("frequencydivisor:"):
            try:
                n = float(rate.partition(":")[2])
            except ValueError:
                n = 0.0
            if not (math.isfinite(n) and n > 0):
                self._error(c, "Parse error")
                return
            every = max(1, int(round(self.cfg.rate_hz / n))) if rate.startswith("frequency:") else max(1, int(n))
        else:
            self._error(c, "Parse error")
            return
        comps = self._components(c, rest)
        if comps is None:
            return
        c.stream, c.every_n = comps, every

    # ------------------------------------------------------------------ send
    def _queue_frame(self, c: _Client, frame: MocapFrame, comps: tuple[Component, ...]) -> None:
        if len(c.tx) > MAX_PENDING_BYTES:
            self.stats.frames_dropped += 1
            return
        c.tx += encode_frame(frame, comps)
        self.stats.frames_sent += 1

    def _flush(self, c: _Client) -> None:
        if not c.tx:
            return
        try:
            n = c.sock.send(c.tx)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(c, f"lost: {exc}")
            return
        del c.tx[:n]

    def status(self) -> dict:
        self.stats.frames_captured, self.stats.frames_untracked = self.capture.frames_captured, self.capture.frames_untracked
        return {"protocol": "qtm", "port": self.port, "clients": self.clients, "rate_hz": self.cfg.rate_hz,
                "latency_s": self.cfg.latency_s, "body": self.cfg.body_name, **vars(self.stats)}

    def close(self) -> None:
        for c in list(self._clients):
            self._drop(c, "closed by the server")
        self.listener.close()


def _xml_escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
