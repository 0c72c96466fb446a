"""The onboard MAVLink link on a pseudo-terminal shaped like the flight controller's UART.

On the vehicle the Jetson reaches the autopilot over a UART (e.g. 921600 baud, 8N1: 10 bits a
byte, 92 160 B/s). :class:`PtyEndpoint` serves the onboard link on a pty instead of UDP, with the
same signing policy, counters and injected faults as :class:`sim.autopilot.endpoint.UdpEndpoint`:

- autopilot → onboard: every message goes into a bounded TX buffer (``tx_buffer_bytes``, like
  the autopilot's serial driver); a message that does not fit is dropped whole and counted
  (``tx_dropped_full``), as PX4's mavlink module does when the port's buffer is full. The sim
  loop drains the buffer at baud/10 bytes per second into the pty, so each message
  waits its serialisation time and the queue ahead of it (``tx_latency_ms``: from send to its
  last byte on the wire, quantised to the physics step). The line never waits for the reader:
  bytes the pty cannot take (its 4 KB buffer is full: the reader is behind) are lost at the
  receiver (``lost_at_receiver_bytes``; before the onboard side's first message:
  ``lost_before_peer_bytes``).
- onboard → autopilot: bytes are taken from the pty at baud/10 bytes per second; the rest waits
  in the pty (the sender's tty buffer, then its ``write`` blocks, as on a real UART).
- The byte stream is parsed continuously (frames may span reads), unlike UDP datagrams.
- Each direction is paced on its sender's clock: the autopilot's messages on sim time (the
  autopilot's clock: its stream rates and the latency it would see), the onboard computer's on
  the wall clock (it sends in real time). So a sim that falls behind real time on a loaded
  machine neither starves the onboard side's line nor bunches its own messages.

``load`` in the status: bytes moved over the last ``LOAD_WINDOW_S`` (of sim time) in % of what
the baud rate carries, per direction, each on its sender's clock. The pty path is published as a symlink (``link_path``) when given, so
the onboard service connects with a serial URL such as ``serial:/dev/ttyTHS1:921600``.
"""
from __future__ import annotations

import collections
import logging
import os
import termios
import time
import tty

import numpy as np

from sim.autopilot.endpoint import UdpEndpoint

log = logging.getLogger(__name__)

BITS_PER_BYTE = 10      # 8N1: start bit, 8 data bits, stop bit
LOAD_WINDOW_S = 5.0
_MAX_READ = 4096


class PtyEndpoint(UdpEndpoint):
    def __init__(self, name: str, baud: int, system_id: int, component_id: int, faults, signing_key=None,
                 link_id: int = 0, unsigned_rules=(), tx_buffer_bytes: int = 4096, link_path: str | None = None):
        self._init_common(name, ("pty", 0), system_id, component_id, faults, signing_key, link_id, unsigned_rules)
        self.baud = int(baud)
        self.bytes_per_s = self.baud / BITS_PER_BYTE
        self.tx_buffer_bytes = int(tx_buffer_bytes)
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave   # the slave stays open: no hang-up between clients
        self.pty_path = os.ttyname(slave)
        self.link_path = link_path
        if link_path:
            from sim.servo_board.wire import publish_symlink

            publish_symlink(self.pty_path, link_path)
        self.local_port = 0
        self.target = ("pty", 0)
        self._tx = bytearray()                      # the TX buffer, in wire order
        self._tx_ends: collections.deque = collections.deque()   # (end offset in the stream, enqueue time)
        self._tx_written = 0                        # bytes of the stream on the wire so far
        self._tx_queued = 0                         # bytes of the stream queued so far
        self._tx_budget = 0.0
        self._rx_budget = 0.0
        self._last_rx_s: float | None = None      # wall clock (the onboard side's)
        self._last_tx_s: float | None = None      # sim time (the autopilot's)
        self.tx_bytes = self.rx_bytes = 0
        self.tx_dropped_full = 0
        self.lost_at_receiver_bytes = 0
        self.lost_before_peer_bytes = 0
        self.tx_queue_max = 0
        self._latency_s: collections.deque = collections.deque(maxlen=20000)
        self._load_samples: collections.deque = collections.deque()   # (t, tx_bytes, rx_bytes)

    def fileno(self) -> int:
        return self._master

    @property
    def destination(self):
        return ("pty", self.pty_path)

    # ------------------------------------------------------------------ transport
    def _sendto(self, buf: bytes, to=None) -> None:
        if len(self._tx) + len(buf) > self.tx_buffer_bytes:
            self.tx_dropped_full += 1
            return
        self._tx += buf
        self._tx_queued += len(buf)
        self._tx_ends.append((self._tx_queued, self._now_s))
        self.tx_queue_max = max(self.tx_queue_max, len(self._tx))

    _now_s = 0.0

    def _receive(self, now_s: float) -> list:
        self._advance_rx(time.monotonic())
        n = int(self._rx_budget)
        if n <= 0:
            return []
        try:
            data = os.read(self._master, min(n, _MAX_READ))
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:   # EIO while nobody has the slave open: nothing to read
            log.debug("%s: pty read: %s", self.name, exc)
            return []
        self._rx_budget = 0.0 if len(data) < n else self._rx_budget - len(data)   # short read: the line idled
        self.rx_bytes += len(data)
        return [(data, ("pty", self.pty_path))] if data else []

    def _decode(self, data: bytes) -> list:
        return self.mav.parse_buffer(data) or []   # a byte stream: frames continue across reads

    def _grow(self, budget: float, last: float | None, now: float) -> float:
        """A direction's byte budget after the time since ``last``. An idle line banks nothing (the
        TX budget drops to zero when its buffer is empty, the RX one on a short read); the cap
        (100 ms of bytes) only bounds a catch-up after a stall."""
        dt = 0.0 if last is None else max(0.0, now - last)
        return min(budget + dt * self.bytes_per_s, max(64.0, self.bytes_per_s * 0.1))

    def _advance_rx(self, now_wall_s: float) -> None:
        self._rx_budget = self._grow(self._rx_budget, self._last_rx_s, now_wall_s)
        self._last_rx_s = now_wall_s

    def poll(self, now_s: float):
        self._now_s = now_s        # enqueue time (sim) of this step's sends
        out = super().poll(now_s)   # reads (paced, wall clock) and releases fault-delayed sends into the TX buffer
        self._tx_budget = self._grow(self._tx_budget, self._last_tx_s, now_s)
        self._last_tx_s = now_s
        self._pump(now_s)
        self._sample_load(now_s, time.monotonic())
        return out

    def _pump(self, now_s: float) -> None:
        n = min(int(self._tx_budget), len(self._tx))
        if n <= 0:
            if not self._tx:
                self._tx_budget = 0.0   # idle line: no banked bytes
            return
        try:
            written = os.write(self._master, bytes(self._tx[:n]))
        except (BlockingIOError, InterruptedError, OSError):
            written = 0
        # A UART never waits for its receiver: what the far end cannot take (its buffer, the pty,
        # is full because nobody reads) went over the wire and is lost there.
        if self.peer is None:
            self.lost_before_peer_bytes += n - written   # nobody has opened the port yet
        else:
            self.lost_at_receiver_bytes += n - written
        del self._tx[:n]
        self._tx_budget -= n
        self._tx_written += n
        self.tx_bytes += n
        while self._tx_ends and self._tx_ends[0][0] <= self._tx_written:
            _, t_enq = self._tx_ends.popleft()
            self._latency_s.append(now_s - t_enq)

    def _sample_load(self, now_s: float, wall_s: float) -> None:
        samples = self._load_samples
        if not samples or now_s - samples[-1][0] >= 0.25:
            samples.append((now_s, wall_s, self.tx_bytes, self.rx_bytes))
            while len(samples) > 2 and now_s - samples[1][0] >= LOAD_WINDOW_S:
                samples.popleft()

    # ------------------------------------------------------------------ report
    def uart_status(self) -> dict:
        s = self._load_samples
        load = {"tx_pct": None, "rx_pct": None}
        if len(s) >= 2 and s[-1][0] > s[0][0] and s[-1][1] > s[0][1]:
            sim_span, wall_span = s[-1][0] - s[0][0], s[-1][1] - s[0][1]   # each direction on its clock
            load = {"tx_pct": round(100.0 * (s[-1][2] - s[0][2]) / (sim_span * self.bytes_per_s), 2),
                    "rx_pct": round(100.0 * (s[-1][3] - s[0][3]) / (wall_span * self.bytes_per_s), 2)}
        lat = np.asarray(self._latency_s) * 1000.0
        return {
            "pty": self.pty_path, "link": self.link_path, "baud": self.baud, "bytes_per_s": self.bytes_per_s,
            "tx_buffer_bytes": self.tx_buffer_bytes, "tx_bytes": self.tx_bytes, "rx_bytes": self.rx_bytes,
            "tx_dropped_full": self.tx_dropped_full, "lost_at_receiver_bytes": self.lost_at_receiver_bytes,
            "lost_before_peer_bytes": self.lost_before_peer_bytes,
            "tx_queue_max_bytes": self.tx_queue_max,
            "load_window_s": LOAD_WINDOW_S, "load": load,
            "tx_latency_ms": ({"p50": round(float(np.percentile(lat, 50)), 3),
                               "p99": round(float(np.percentile(lat, 99)), 3),
                               "max": round(float(lat.max()), 3), "n": int(lat.size)} if lat.size else None),
        }

    def close(self) -> None:
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link_path:
            from sim.servo_board.wire import remove_symlink

            remove_symlink(self.link_path)
