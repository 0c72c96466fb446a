"""The serial cable of a simulated board: the pty the host opens, a byte-level fault layer, unplug.

``SerialWire`` is the board's end of the cable. The board's I/O thread moves bytes through it:
``read_from_host()`` (host -> board) and ``write_to_host(data)`` (board -> host), each through a
``ByteImpairment`` (corrupt / drop / duplicate single bytes, seeded). ``unplug()`` closes the pty
and removes the symlink, like pulling the USB adapter; ``replug()`` (or the end of a timed unplug,
or the ``unplug_at_s`` schedule) creates a new pty at the same path. Not thread-safe except for
``request_unplug``/``request_replug``, which the I/O thread applies in ``service()``.

``SerialFaultConfig`` is the ``[faults.serial]`` TOML table.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import os
import random
import termios
import threading
import time
import tty
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from onboard.errors import ConfigError
from onboard.servo import protocol
from onboard.interface.missionfile import read_toml

log = logging.getLogger(__name__)

Prob = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
NonNegS = Annotated[float, msgspec.Meta(ge=0.0)]
PosS = Annotated[float, msgspec.Meta(gt=0.0)]
TX_BACKLOG_MAX = 65536  # bytes queued towards a host that does not read; then dropped like a full FIFO


class SerialFaultConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Byte-level impairment of the board's serial line (per byte, independently drawn)."""

    corrupt_byte_prob: Prob = 0.0       # the byte is XORed with a random non-zero mask
    drop_byte_prob: Prob = 0.0          # the byte is lost
    duplicate_byte_prob: Prob = 0.0     # the byte arrives twice
    direction: Literal["both", "to_board", "to_host"] = "both"
    unplug_at_s: list[NonNegS] = []     # seconds after the board started
    unplug_for_s: PosS = 2.0            # duration of each scheduled unplug
    seed: int = 1

    def __post_init__(self) -> None:
        if self.corrupt_byte_prob + self.drop_byte_prob + self.duplicate_byte_prob > 1.0:
            raise ValueError("corrupt_byte_prob + drop_byte_prob + duplicate_byte_prob must not exceed 1")
        starts = sorted(self.unplug_at_s)
        if any(b - a < self.unplug_for_s for a, b in zip(starts, starts[1:])):
            raise ValueError("unplug_at_s: scheduled unplugs overlap (closer than unplug_for_s)")

    @property
    def impairs_bytes(self) -> bool:
        return self.corrupt_byte_prob + self.drop_byte_prob + self.duplicate_byte_prob > 0.0


def serial_faults_from_mapping(table: Mapping, source: str = "faults.serial") -> SerialFaultConfig:
    """Validate a parsed ``[faults.serial]`` table; the error names the field."""
    try:
        return msgspec.convert(dict(table), SerialFaultConfig)
    except (msgspec.ValidationError, ValueError) as exc:
        raise ConfigError(f"{source}: {exc}") from None


def load_serial_faults(path: str | os.PathLike) -> SerialFaultConfig:
    """The ``[faults.serial]`` table of a TOML file (defaults: no faults)."""
    path = Path(path)
    raw = read_toml(path)  # ConfigError naming the file when unreadable or not TOML
    faults = raw.get("faults", {})
    if not isinstance(faults, dict):
        raise ConfigError(f"{path}: faults must be a table holding [faults.serial]")
    return serial_faults_from_mapping(faults.get("serial", {}), f"{path}: faults.serial")


@dataclasses.dataclass
class ImpairmentCounters:
    bytes_in: int = 0
    corrupted: int = 0
    dropped: int = 0
    duplicated: int = 0


@dataclasses.dataclass
class WireCounters:
    to_board: ImpairmentCounters = dataclasses.field(default_factory=ImpairmentCounters)
    to_host: ImpairmentCounters = dataclasses.field(default_factory=ImpairmentCounters)
    unplugs: int = 0
    replugs: int = 0
    tx_backlog_dropped: int = 0


class ByteImpairment:
    """Corrupt, drop or duplicate single bytes with the given probabilities (one RNG draw a byte)."""

    def __init__(self, corrupt_prob: float, drop_prob: float, duplicate_prob: float, rng: random.Random,
                 counters: ImpairmentCounters):
        self._drop = drop_prob
        self._corrupt = drop_prob + corrupt_prob
        self._dup = drop_prob + corrupt_prob + duplicate_prob
        self._rng = rng
        self.counters = counters

    def apply(self, data: bytes) -> bytes:
        c = self.counters
        c.bytes_in += len(data)
        if self._dup <= 0.0 or not data:
            return data
        out = bytearray()
        rnd = self._rng.random
        for b in data:
            r = rnd()
            if r >= self._dup:
                out.append(b)
            elif r < self._drop:
                c.dropped += 1
            elif r < self._corrupt:
                out.append(b ^ self._rng.randrange(1, 256))
                c.corrupted += 1
            else:
                out += bytes((b, b))
                c.duplicated += 1
        return bytes(out)


class SerialWire:
    """The board's end of the serial cable, published as a pty symlink at ``pty_path``."""

    def __init__(self, pty_path: str, faults: SerialFaultConfig | None = None,
                 on_ready: Callable[[bool], None] | None = None):
        self.pty_path = pty_path
        self.faults = faults or SerialFaultConfig()
        self.counters = WireCounters()
        self._on_ready = on_ready
        f = self.faults
        zero = (0.0, 0.0, 0.0)
        probs = (f.corrupt_byte_prob, f.drop_byte_prob, f.duplicate_byte_prob)
        self._to_board = ByteImpairment(*(probs if f.direction != "to_host" else zero),
                                        random.Random(f"{f.seed}:to_board"), self.counters.to_board)
        self._to_host = ByteImpairment(*(probs if f.direction != "to_board" else zero),
                                       random.Random(f"{f.seed}:to_host"), self.counters.to_host)
        self._fds: tuple[int, int] | None = None
        self._backlog = b""
        self._t0: float | None = None
        self._schedule = collections.deque(sorted(f.unplug_at_s))
        self._replug_at: float | None = None
        self._req_lock = threading.Lock()
        self._requests: list[tuple[str, float | None]] = []
        self._tap: collections.deque[protocol.Frame] | None = None
        self._tap_parser = protocol.StreamParser()
        self._tap_lock = threading.Lock()

    # -- lifecycle (I/O thread) ----------------------------------------------------------------
    def open(self) -> None:
        self._t0 = time.monotonic()
        self._plug_in()

    def close(self) -> None:
        self._pull_out(count=False)
        remove_symlink(self.pty_path)

    @property
    def plugged(self) -> bool:
        return self._fds is not None

    def fileno(self) -> int | None:
        return self._fds[0] if self._fds is not None else None

    def wants_write(self) -> bool:
        return bool(self._backlog) and self._fds is not None

    # -- unplug / replug -------------------------------------------------------------------------
    def request_unplug(self, duration_s: float | None) -> None:
        """Thread-safe: unplug at the next service(); None = until request_replug()."""
        with self._req_lock:
            self._requests.append(("unplug", duration_s))
        if self._on_ready is not None:
            self._on_ready(False)
        remove_symlink(self.pty_path)  # gone for the host at once

    def request_replug(self) -> None:
        with self._req_lock:
            self._requests.append(("replug", None))

    def service(self) -> None:
        """Apply unplug/replug requests and the schedule (call often from the I/O thread)."""
        with self._req_lock:
            requests, self._requests = self._requests, []
        now = time.monotonic()
        for kind, duration_s in requests:
            if kind == "unplug":
                self._pull_out()
                self._replug_at = None if duration_s is None else now + max(0.0, duration_s)
            elif self._fds is None:
                self._replug_at = now
        if self._schedule and self._t0 is not None and now - self._t0 >= self._schedule[0]:
            self._schedule.popleft()
            log.info("serial fault: scheduled unplug for %.2f s", self.faults.unplug_for_s)
            remove_symlink(self.pty_path)
            self._pull_out()
            self._replug_at = now + self.faults.unplug_for_s
        if self._replug_at is not None and now >= self._replug_at:
            self._replug_at = None
            self._plug_in()

    # -- bytes ---------------------------------------------------------------------------------
    def read_from_host(self) -> bytes:
        """Bytes the host wrote (after impairment); b"" when none or unplugged."""
        if self._fds is None:
            return b""
        try:
            data = os.read(self._fds[0], 4096)
        except (BlockingIOError, OSError):
            return b""
        return self._to_board.apply(data)

    def write_to_host(self, data: bytes) -> None:
        """Queue board bytes for the host (impaired); flushes what the pty takes."""
        if data and self._tap is not None:
            with self._tap_lock:
                self._tap.extend(ev for ev in self._tap_parser.feed(data) if isinstance(ev, protocol.Frame))
        if self._fds is None:
            return  # unplugged: the bytes go nowhere
        self._backlog += self._to_host.apply(data)
        if not self._backlog:
            return
        try:
            n = os.write(self._fds[0], self._backlog)
            self._backlog = self._backlog[n:]
        except (BlockingIOError, OSError):
            if len(self._backlog) > TX_BACKLOG_MAX:  # nobody reads: drop like a full UART buffer
                self.counters.tx_backlog_dropped += len(self._backlog)
                self._backlog = b""

    def record_sent_frames(self, maxlen: int | None = 10000) -> None:
        """Start recording every frame the board sends, as it left the board (before impairment)."""
        with self._tap_lock:
            self._tap = collections.deque(maxlen=maxlen)
            self._tap_parser = protocol.StreamParser()

    def sent_frames(self) -> list[protocol.Frame]:
        """Thread-safe copy of the recorded frames."""
        with self._tap_lock:
            return list(self._tap) if self._tap is not None else []

    # -- pty -----------------------------------------------------------------------------------
    def _plug_in(self) -> None:
        if self._fds is not None:
            return
        master, slave = os.openpty()
        tty.setraw(slave, termios.TCSANOW)
        os.set_blocking(master, False)
        self._fds = (master, slave)  # the slave stays open: no hang-up between clients
        publish_symlink(os.ttyname(slave), self.pty_path)
        if self.counters.unplugs:
            self.counters.replugs += 1
        if self._on_ready is not None:
            self._on_ready(True)

    def _pull_out(self, count: bool = True) -> None:
        if self._fds is None:
            return
        for fd in self._fds:
            os.close(fd)
        self._fds = None
        self._backlog = b""
        self.counters.unplugs += count
        if self._on_ready is not None:
            self._on_ready(False)


def publish_symlink(target: str, link: str) -> None:
    """Atomically point ``link`` at ``target``."""
    tmp = f"{link}.{os.getpid()}.tmp"
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass
    os.symlink(target, tmp)
    os.replace(tmp, link)
    log.debug("serial wire: %s -> %s", link, target)


def remove_symlink(link: str) -> None:
    try:
        if os.path.islink(link):
            os.unlink(link)
    except OSError:
        pass
