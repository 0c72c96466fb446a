"""One MAVLink 2 endpoint of the simulated autopilot on UDP: bytes in/out, signing policy,
counters and injected link faults. Non-blocking; the sim loop polls it.

Addressing (PX4 SITL style): the endpoint binds its own local port and sends to the configured
target until a valid message arrives; from then on it answers to whoever last sent one. Only
messages the server accepted (:meth:`UdpEndpoint.accept_peer`) move the peer: junk, unknown ids
and rejected values never redirect telemetry.

Bad input: each datagram is parsed on its own (:func:`onboard.mavlink.wire.parse_datagram`);
oversized datagrams, bad CRCs, unknown message ids and other undecodable bytes are dropped and
counted (``rx_oversized``, ``rx_bad_crc``, ``rx_unknown_msgid``, ``rx_bad_other``); at most
``MAX_DATAGRAMS_PER_POLL`` are read per physics step so a flood cannot stall the loop.

Signing policy (when a key is set): signed messages with a good signature pass; messages that
carry a bad signature (wrong key, replayed or tampered) are dropped and counted as forged;
unsigned messages pass only when an ``allow_unsigned`` rule names their sender's system id and
their kind (kill, disarm, land, hold, heartbeat); all other unsigned ones are dropped and counted.
"""
from __future__ import annotations

import heapq
import itertools
import logging
import socket
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from onboard.mavlink.signing import SigningMAVLink, signing_timestamp_now
from onboard.mavlink.wire import DatagramTooLarge, bad_kind, parse_datagram
from onboard.mavlink.px4 import KILL_MAGIC, MAIN_AUTO, SUB_AUTO_LOITER, param_or
from sim.autopilot.config import UnsignedRule
from sim.autopilot.faults import DROP, FaultSchedule

log = logging.getLogger(__name__)

MAX_DATAGRAMS_PER_POLL = 64


def unsigned_kind(msg) -> str | None:
    """What an unsigned-message rule can name: kill, disarm, land, hold, heartbeat (else None)."""
    mtype = msg.get_type()
    if mtype == "HEARTBEAT":
        return "heartbeat"
    if mtype != "COMMAND_LONG":
        return None
    cmd = msg.command
    if cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and param_or(msg.param1, 1.0) == 0.0:
        return "kill" if param_or(msg.param2, 0.0) == KILL_MAGIC else "disarm"
    if cmd == mavlink2.MAV_CMD_NAV_LAND:
        return "land"
    if (cmd == mavlink2.MAV_CMD_DO_SET_MODE and param_or(msg.param2, 0) == MAIN_AUTO
            and param_or(msg.param3, 0) == SUB_AUTO_LOITER):
        return "hold"
    return None


@dataclass
class EndpointStats:
    rx_packets: int = 0
    rx_messages: int = 0
    tx_messages: int = 0
    rx_bad_crc: int = 0
    rx_bad_other: int = 0
    rx_unknown_msgid: int = 0
    rx_oversized: int = 0
    rx_rejected: int = 0          # decoded, but refused by the server (NaN/inf/out-of-range fields)
    fault_dropped_rx: int = 0
    fault_dropped_tx: int = 0
    signing_good: int = 0
    signing_forged_rejected: int = 0
    signing_unsigned_rejected: int = 0
    signing_unsigned_accepted: int = 0


class UdpEndpoint:
    def __init__(self, name: str, bind_host: str, bind_port: int, target: tuple[str, int], system_id: int,
                 component_id: int, faults: FaultSchedule, signing_key: bytes | None = None, link_id: int = 0,
                 unsigned_rules: list[UnsignedRule] = ()):
        self._init_common(name, target, system_id, component_id, faults, signing_key, link_id, unsigned_rules)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((bind_host, bind_port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.local_port = self.sock.getsockname()[1]

    def _init_common(self, name, target, system_id, component_id, faults, signing_key, link_id,
                     unsigned_rules) -> None:
        """Everything but the transport (shared with :class:`sim.autopilot.uart.PtyEndpoint`)."""
        self.name = name
        self.target = target
        self.peer: tuple[str, int] | None = None
        self.stats = EndpointStats()
        self._faults = faults
        self._rules = {r.sysid: frozenset(r.allow) for r in unsigned_rules}
        self.mav = SigningMAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._signing = signing_key is not None
        if signing_key is not None:
            s = self.mav.signing
            s.secret_key = signing_key
            s.sign_outgoing = True
            s.link_id = link_id
            s.timestamp = signing_timestamp_now()
            s.allow_unsigned_callback = lambda _mav, _msgid: True  # decided per message in _accept
        self._rx_delayed: list = []
        self._tx_delayed: list = []
        self._order = itertools.count()

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def destination(self) -> tuple[str, int]:
        return self.peer or self.target

    # ------------------------------------------------------------------- send
    def send(self, msg, now_s: float, to: tuple[str, int] | None = None) -> None:
        """Send (through the injected tx faults) to the peer/target, or to ``to``."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.tx_messages += 1
        fate = self._faults.packet_fate(self.name, "tx", now_s)
        if fate is DROP:
            self.stats.fault_dropped_tx += 1
        elif fate > 0:
            heapq.heappush(self._tx_delayed, (now_s + fate, next(self._order), buf, to))
        else:
            self._sendto(buf, to)

    def _sendto(self, buf: bytes, to: tuple[str, int] | None = None) -> None:
        try:
            self.sock.sendto(buf, to or self.destination)
        except OSError as exc:  # nobody listening (ECONNREFUSED) or a full buffer: UDP drops it
            log.debug("%s: send failed: %s", self.name, exc)

    # ---------------------------------------------------------------- receive
    def _receive(self, now_s: float) -> list[tuple[bytes, tuple[str, int]]]:
        """(datagram, sender) pairs waiting on the socket (at most MAX_DATAGRAMS_PER_POLL)."""
        out = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                out.append(self.sock.recvfrom(65535))
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # ICMP port unreachable from an earlier send
                log.debug("%s: recv failed: %s", self.name, exc)
        return out

    def _decode(self, data: bytes) -> list:
        return parse_datagram(self.mav, data)

    def poll(self, now_s: float) -> list[tuple[object, tuple[str, int]]]:
        """Read pending datagrams; return (message, sender) pairs after injected rx faults."""
        for data, addr in self._receive(now_s):
            self.stats.rx_packets += 1
            fate = self._faults.packet_fate(self.name, "rx", now_s)
            if fate is DROP:
                self.stats.fault_dropped_rx += 1
            else:
                heapq.heappush(self._rx_delayed, (now_s + fate, next(self._order), data, addr))
        out = []
        while self._rx_delayed and self._rx_delayed[0][0] <= now_s:
            _, _, data, addr = heapq.heappop(self._rx_delayed)
            out.extend((m, addr) for m in self._parse(data))
        while self._tx_delayed and self._tx_delayed[0][0] <= now_s:
            _, _, buf, to = heapq.heappop(self._tx_delayed)
            self._sendto(buf, to)
        return out

    def accept_peer(self, addr: tuple[str, int]) -> None:
        """The server took a message from ``addr``: answer there from now on."""
        self.peer = addr

    def _parse(self, data: bytes) -> list:
        s = self.stats
        try:
            msgs = self._decode(data)
        except DatagramTooLarge:
            s.rx_oversized += 1
            return []
        except mavlink2.MAVError as exc:
            s.rx_bad_other += 1
            log.debug("%s: undecodable packet: %s", self.name, exc)
            return []
        out = []
        for msg in msgs:
            kind = bad_kind(msg)
            if kind == "crc":
                s.rx_bad_crc += 1
            elif kind == "unknown":
                s.rx_unknown_msgid += 1
            elif kind is not None:
                s.rx_bad_other += 1
            elif self._accept(msg):
                s.rx_messages += 1
                out.append(msg)
        return out

    def _accept(self, msg) -> bool:
        if not self._signing:
            return True
        s = self.stats
        if msg.get_signed():
            s.signing_good += 1
            return True
        if msg.get_header().incompat_flags & mavlink2.MAVLINK_IFLAG_SIGNED:
            s.signing_forged_rejected += 1
            log.warning("%s: dropped %s with an invalid signature from sysid %d", self.name, msg.get_type(),
                        msg.get_srcSystem())
            return False
        kind = unsigned_kind(msg)
        if kind is not None and kind in self._rules.get(msg.get_srcSystem(), ()):
            s.signing_unsigned_accepted += 1
            return True
        s.signing_unsigned_rejected += 1
        if msg.get_type() != "HEARTBEAT":
            log.info("%s: dropped unsigned %s from sysid %d", self.name, msg.get_type(), msg.get_srcSystem())
        return False

    def close(self) -> None:
        self.sock.close()

