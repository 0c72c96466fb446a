"""Typed servo link over pyserial: commands with timeouts, a telemetry stream, reconnection.

One reader thread owns the port: it opens it (``serial.serial_for_url``, so ``/dev/ttyUSB0``,
``/dev/ringservo``, a pty symlink or ``loop://`` all work), parses frames, completes pending
requests, publishes telemetry and re-opens the port when the device disappears. Callers' threads
only write. ``close()`` joins the thread; every blocking call has a timeout.

Retries: every request is idempotent (a size target, a read, a config write), so a request
without a reply after ``retry_period_s`` is sent again with the same sequence number, until
its reply arrives or its timeout ends; a late reply to an earlier copy completes it too.

Silent port: a port that opened but delivers no valid frame for ``reopen_after_silence_s``
(a stale pty behind a symlink, a wedged adapter, a board that stopped talking) is closed and
opened again (counted in ``silent_reopens``); keep it above a Nano's ~2 s bootloader, since
opening the port resets it.

Keepalive: with ``keepalive_period_s`` set, the reader thread pings the board so that its
250 ms watchdog stays quiet while the caller is idle. The board never acts on a ping, so a dead
caller cannot leave a stale command running; set it to None to let the watchdog trip.
"""
from __future__ import annotations

import dataclasses
import enum
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import serial

from onboard.errors import ConfigError, LinkError, LinkTimeout, ProtocolError
from onboard.servo import protocol as p
from onboard.threads import join_thread

log = logging.getLogger(__name__)

_BATCH_BYTES = 64      # a read shorter than this waits _BATCH_WAIT_S for the rest of the burst
_BATCH_WAIT_S = 0.001  # at 115200 baud: ~11 bytes; caps the reader's wake-ups near 1 kHz


class ServoLinkState(enum.Enum):
    DISCONNECTED = "disconnected"  # created, not opened yet
    CONNECTING = "connecting"      # port open (or being opened), no valid frame from the board yet
    CONNECTED = "connected"        # frames are arriving
    RECONNECTING = "reconnecting"  # the device went away; re-opening the port periodically
    CLOSED = "closed"


@dataclass(frozen=True)
class ServoLinkConfig:
    port_url: str
    baudrate: int = 115200
    call_timeout_s: float = 0.5
    retry_period_s: float | None = 0.05  # resend an unanswered request this often; None: never
    reconnect_period_s: float = 0.1
    keepalive_period_s: float | None = 0.1
    silence_timeout_s: float = 0.5  # no frame this long while open -> CONNECTING
    reopen_after_silence_s: float | None = 3.0  # no frame this long while open -> re-open; None: never
    read_timeout_s: float = 0.02

    def __post_init__(self) -> None:
        if not isinstance(self.port_url, str) or not self.port_url:
            raise ConfigError("servo link: port_url must be a non-empty string")
        if not isinstance(self.baudrate, int) or self.baudrate <= 0:
            raise ConfigError(f"servo link: baudrate must be a positive integer, got {self.baudrate!r}")
        for name in ("call_timeout_s", "reconnect_period_s", "silence_timeout_s", "read_timeout_s",
                     "keepalive_period_s", "retry_period_s", "reopen_after_silence_s"):
            v = getattr(self, name)
            if v is None and name in ("keepalive_period_s", "retry_period_s", "reopen_after_silence_s"):
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"servo link: {name} must be a positive number of seconds, got {v!r}")

    @classmethod
    def from_mapping(cls, data: Mapping) -> "ServoLinkConfig":
        """From a parsed TOML table; unknown keys are errors naming the key."""
        known = {f.name for f in dataclasses.fields(cls)}
        for key in data:
            if key not in known:
                raise ConfigError(f"servo link: unknown field {key!r}")
        return cls(**dict(data))


@dataclass
class ServoLinkCounters:
    frames_rx: int = 0
    frames_tx: int = 0
    crc_errors: int = 0
    framing_errors: int = 0  # COBS, short, overflow, version, undecodable payload
    resyncs: int = 0         # times the parser dropped bytes and resynchronised at a delimiter
    timeouts: int = 0        # requests without a reply in time
    retries: int = 0         # requests sent again because no reply came within retry_period_s
    error_replies: int = 0
    reconnects: int = 0
    silent_reopens: int = 0  # port re-opened because it delivered no valid frame for reopen_after_silence_s
    open_failures: int = 0   # attempts to open the port that failed (missing device, permissions, ...)
    telemetry_gaps: int = 0  # STATE frames missing according to their sequence numbers


@dataclass(frozen=True)
class ServoStateSample:
    state: p.State
    seq: int
    rx_time_s: float  # time.monotonic() at reception


@dataclass
class _Pending:
    expect: tuple[int, ...]
    done: threading.Event = dataclasses.field(default_factory=threading.Event)
    reply: p.Message | None = None
    error: Exception | None = None


class ServoLink:
    """The servo board, seen from the onboard computer."""

    def __init__(self, config: ServoLinkConfig,
                 on_state: Callable[[ServoStateSample], None] | None = None):
        self.config = config
        self._on_state = on_state
        self._state = ServoLinkState.DISCONNECTED
        self._lock = threading.Lock()           # state, counters, pending, telemetry
        self._state_cv = threading.Condition(self._lock)
        self._port_lock = threading.Lock()      # port object and writes
        self._port: serial.SerialBase | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: dict[int, _Pending] = {}
        self._seq = 0
        self._counters = ServoLinkCounters()
        self._latest: ServoStateSample | None = None
        self._queues: list[queue.Queue] = []
        self._ever_connected = False
        self._last_rx_s = 0.0
        self._last_tx_s = 0.0
        self._opened_s = 0.0  # when the current port was opened
        self._open_failing = False  # the last open attempt failed (log only the first of a series)

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> "ServoLink":
        """Start the reader thread without waiting for the board (it may be plugged in later)."""
        if self._state is ServoLinkState.CLOSED:
            raise LinkError("servo link: closed links cannot be reopened")
        if self._thread is None:
            self._set_state(ServoLinkState.CONNECTING)
            self._thread = threading.Thread(target=self._run, name="servo-link-reader", daemon=True)
            self._thread.start()
        return self

    def open(self, timeout_s: float | None = None) -> "ServoLink":
        """start() and wait until the board talks; on LinkTimeout the link is closed."""
        self.start()
        try:
            self.wait_for_state(ServoLinkState.CONNECTED, timeout_s or self.config.call_timeout_s * 4)
        except LinkTimeout:
            self.close()
            raise
        return self

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        join_thread(self._thread, timeout_s, "servo link: reader thread")
        self._thread = None
        self._drop_port()
        self._fail_pending(LinkError("servo link closed"))
        self._set_state(ServoLinkState.CLOSED)

    def __enter__(self) -> "ServoLink":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def state(self) -> ServoLinkState:
        return self._state

    def wait_for_state(self, state: ServoLinkState, timeout_s: float) -> None:
        with self._state_cv:
            if not self._state_cv.wait_for(lambda: self._state is state, timeout_s):
                raise LinkTimeout(f"servo link: still {self._state.value} after {timeout_s} s "
                                  f"(waiting for {state.value}) on {self.config.port_url}")

    def counters(self) -> ServoLinkCounters:
        with self._lock:
            return dataclasses.replace(self._counters)

    # -- telemetry ------------------------------------------------------------------------------
    def latest_state(self) -> ServoStateSample | None:
        with self._lock:
            return self._latest

    def wait_state(self, timeout_s: float | None = None,
                   predicate: Callable[[p.State], bool] | None = None) -> ServoStateSample:
        """The next telemetry sample (that satisfies predicate), or LinkTimeout."""
        timeout_s = self.config.call_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout_s
        with self._state_cv:
            last = self._latest
            while True:
                cur = self._latest
                if cur is not last and cur is not None and (predicate is None or predicate(cur.state)):
                    return cur
                last = cur
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._state is ServoLinkState.CLOSED:
                    raise LinkTimeout(f"servo link: no matching telemetry within {timeout_s} s")
                self._state_cv.wait(remaining)

    def subscribe(self, maxsize: int = 256) -> "queue.Queue[ServoStateSample]":
        """A queue receiving every telemetry sample; the oldest is dropped when it is full."""
        q: queue.Queue = queue.Queue(maxsize)
        with self._lock:
            self._queues.append(q)
        return q

    # -- commands -------------------------------------------------------------------------------
    def set_target_size_m(self, size_m: float, timeout_s: float | None = None) -> None:
        """Command a ring size. The board range-checks it (ServoErrorReply OUT_OF_RANGE)."""
        if not math.isfinite(size_m) or not 0 <= size_m < 4294.0:
            raise ProtocolError(f"servo link: target size {size_m!r} m cannot be encoded")
        self._request(p.SetTarget(round(size_m * 1e6)), (p.MsgType.ACK,), timeout_s)

    def ping(self, timeout_s: float | None = None) -> float:
        """Round-trip time in seconds."""
        t0 = time.perf_counter()
        token = int(t0 * 1e6) & 0xFFFFFFFF
        reply = self._request(p.Ping(token), (p.MsgType.PONG,), timeout_s)
        if reply.token != token:
            raise ProtocolError("servo link: pong token mismatch")
        return time.perf_counter() - t0

    def get_config(self, timeout_s: float | None = None) -> p.BoardConfig:
        return self._request(p.GetConfig(), (p.MsgType.CONFIG,), timeout_s)

    def set_config(self, config: p.BoardConfig, timeout_s: float | None = None) -> p.BoardConfig:
        """Apply a configuration; returns what the board applied (ServoErrorReply BAD_CONFIG)."""
        msg = p.SetConfig(*dataclasses.astuple(config))
        return self._request(msg, (p.MsgType.CONFIG,), timeout_s)

    def get_version(self, timeout_s: float | None = None) -> p.Version:
        return self._request(p.GetVersion(), (p.MsgType.VERSION,), timeout_s)

    def send_raw(self, data: bytes) -> None:
        """Write raw bytes to the port (fault injection and diagnostics)."""
        self._write(data)

    def _request(self, msg: p.Message, expect: tuple[int, ...], timeout_s: float | None):
        timeout_s = self.config.call_timeout_s if timeout_s is None else timeout_s
        pending = _Pending(expect)
        with self._lock:
            self._seq = self._seq % 255 + 1  # 1..255; 0 is the keepalive's
            seq = self._seq
            self._pending[seq] = pending
        wire = b"\x00" + p.encode_message(msg, seq)
        deadline = time.monotonic() + timeout_s
        period = self.config.retry_period_s or math.inf
        try:
            self._write(wire)
            while not pending.done.wait(min(period, max(0.0, deadline - time.monotonic()))):
                if time.monotonic() >= deadline:
                    with self._lock:
                        self._counters.timeouts += 1
                    raise LinkTimeout(f"servo link: no reply to {type(msg).__name__} within {timeout_s} s")
                with self._lock:
                    self._counters.retries += 1
                self._write(wire)
            if pending.error is not None:
                raise pending.error
            return pending.reply
        finally:
            with self._lock:
                self._pending.pop(seq, None)

    def _write(self, data: bytes) -> None:
        with self._port_lock:
            port = self._port
            if port is None:
                raise LinkError(f"servo link: not connected ({self._state.value}) on {self.config.port_url}")
            try:
                port.write(data)
            except serial.SerialTimeoutException as exc:
                raise LinkTimeout(f"servo link: write timed out: {exc}") from exc
            except (serial.SerialException, OSError) as exc:
                raise LinkError(f"servo link: write failed: {exc}") from exc
        with self._lock:
            self._counters.frames_tx += 1
            self._last_tx_s = time.monotonic()

    # -- reader thread --------------------------------------------------------------------------
    def _set_state(self, state: ServoLinkState) -> None:
        with self._state_cv:
            if self._state is state or self._state is ServoLinkState.CLOSED:
                return
            log.info("servo link %s: %s -> %s", self.config.port_url, self._state.value, state.value)
            self._state = state
            self._state_cv.notify_all()

    def _drop_port(self) -> None:
        with self._port_lock:
            port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def _fail_pending(self, error: Exception) -> None:
        with self._lock:
            for pending in self._pending.values():
                pending.error = error
                pending.done.set()

    def _try_open(self) -> serial.SerialBase | None:
        cfg = self.config
        try:
            port = serial.serial_for_url(cfg.port_url, baudrate=cfg.baudrate, timeout=cfg.read_timeout_s,
                                         write_timeout=cfg.call_timeout_s)
            port.reset_input_buffer()
            port.write(b"\x00")  # terminate whatever half frame the board may hold
        except (serial.SerialException, OSError, ValueError) as exc:
            with self._lock:
                self._counters.open_failures += 1
            (log.debug if self._open_failing else log.info)("servo link: cannot open %s: %s (retrying every "
                                                            "%.2f s)", cfg.port_url, exc, cfg.reconnect_period_s)
            self._open_failing = True
            return None
        self._open_failing = False
        return port

    def _run(self) -> None:
        parser = p.StreamParser()
        while not self._stop.is_set():
            if self._port is None:
                port = self._try_open()
                if port is None:
                    self._set_state(ServoLinkState.RECONNECTING if self._ever_connected
                                    else ServoLinkState.CONNECTING)
                    self._stop.wait(self.config.reconnect_period_s)
                    continue
                with self._port_lock:
                    self._port = port
                parser = p.StreamParser()
                self._last_rx_s = self._opened_s = time.monotonic()
                with self._lock:
                    if self._ever_connected:
                        self._counters.reconnects += 1
            try:
                data = self._port.read(max(1, self._port.in_waiting))
                if data and len(data) < _BATCH_BYTES:
                    # The UART trickles a frame in byte by byte: let the rest of it arrive
                    # rather than wake (and take the GIL from the control loop) per byte.
                    self._stop.wait(_BATCH_WAIT_S)
                    if self._port.in_waiting:
                        data += self._port.read(self._port.in_waiting)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                log.warning("servo link %s: device lost: %s", self.config.port_url, exc)
                self._drop_port()
                self._fail_pending(LinkError(f"servo link: device lost: {exc}"))
                self._set_state(ServoLinkState.RECONNECTING)
                continue
            if data:
                self._dispatch(parser.feed(data))
            self._housekeeping()

    def _housekeeping(self) -> None:
        now = time.monotonic()
        reopen_s = self.config.reopen_after_silence_s
        if reopen_s is not None and self._port is not None and now - self._last_rx_s > reopen_s:
            since = "it opened" if self._last_rx_s <= self._opened_s else "the last one"
            log.warning("servo link %s: no valid frame for %.1f s (since %s): re-opening the port",
                        self.config.port_url, now - self._last_rx_s, since)
            self._drop_port()
            with self._lock:
                self._counters.silent_reopens += 1
            self._set_state(ServoLinkState.RECONNECTING if self._ever_connected else ServoLinkState.CONNECTING)
            return
        if self._state is ServoLinkState.CONNECTED and now - self._last_rx_s > self.config.silence_timeout_s:
            log.warning("servo link %s: board silent for %.2f s", self.config.port_url, now - self._last_rx_s)
            self._set_state(ServoLinkState.CONNECTING)
        period = self.config.keepalive_period_s
        if period is not None and self._state is ServoLinkState.CONNECTED and now - self._last_tx_s >= period:
            try:
                self._write(b"\x00" + p.encode_message(p.Ping(0), 0))
            except LinkError as exc:
                log.debug("servo link: keepalive failed: %s", exc)

    def _dispatch(self, events: list) -> None:
        for ev in events:
            if isinstance(ev, p.Frame):
                self._handle_frame(ev)
                continue
            with self._lock:
                self._counters.resyncs += 1
                if ev is p.ParseError.CRC:
                    self._counters.crc_errors += 1
                else:
                    self._counters.framing_errors += 1

    def _handle_frame(self, frame: p.Frame) -> None:
        try:
            msg = p.decode_message(frame)
        except ProtocolError as exc:
            log.debug("servo link: %s", exc)
            with self._lock:
                self._counters.framing_errors += 1
            return
        now = time.monotonic()
        self._last_rx_s = now
        if self._state is not ServoLinkState.CONNECTED:
            self._ever_connected = True
            self._set_state(ServoLinkState.CONNECTED)
        if isinstance(msg, p.State):
            self._publish(ServoStateSample(msg, frame.seq, now))
            return
        with self._lock:
            self._counters.frames_rx += 1
            pending = self._pending.get(frame.seq)
            if isinstance(msg, p.ErrorReply):
                self._counters.error_replies += 1
            if pending is None or pending.done.is_set():
                return
            if isinstance(msg, p.ErrorReply):
                pending.error = p.ServoErrorReply(msg.code, msg.request_type)
            elif frame.type in pending.expect:
                pending.reply = msg
            else:
                return
            pending.done.set()

    def _publish(self, sample: ServoStateSample) -> None:
        with self._state_cv:
            self._counters.frames_rx += 1
            if self._latest is not None:
                self._counters.telemetry_gaps += (sample.seq - self._latest.seq - 1) % 256
            self._latest = sample
            queues = list(self._queues)
            self._state_cv.notify_all()
        for q in queues:
            while True:
                try:
                    q.put_nowait(sample)
                    break
                except queue.Full:
                    try:
                        q.get_nowait()
                    except queue.Empty:
                        pass
        if self._on_state is not None:
            try:
                self._on_state(sample)
            except Exception:  # a user callback must not kill the reader thread
                log.exception("servo link: on_state callback failed")
