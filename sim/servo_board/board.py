"""Simulated servo boards behind one interface, each serving the protocol on a pseudo-terminal.

* ``SimavrServoBoard`` runs the REAL firmware .elf under simavr (``servo_simavr_host``) and
  exchanges pulse width and sensor voltage with the Python mechanics in simulated time.
* ``SharedLibServoBoard`` runs the firmware's portable C core (shared library) in a 400 Hz
  Python thread. ``ServoCoreSim`` is the same without thread or pty, stepped with ``step(dt)``
  (for the in-process closed-loop simulator).

Both boards talk to the host through a ``SerialWire`` (wire.py): ``pty_path`` is a symlink in a
private temporary directory (or the ``pty_link`` you give) to the current /dev/pts/N; the wire
applies the configured ``SerialFaultConfig`` (byte corruption, drops, duplicates, scheduled
unplugs) in both directions; ``unplug(duration_s)`` removes the pty and re-creates it later at the
same path (``replug()`` ends an open-ended unplug), like a USB adapter pulled out and plugged back.
"""
from __future__ import annotations

import abc
import dataclasses
import logging
import math
import os
import select
import shutil
import subprocess
import tempfile
import termios
import threading
import time
import tty
from typing import Literal

from onboard.errors import LinkTimeout, RingRotorError
from onboard.servo import protocol
from sim.servo_board import core_lib
from sim.servo_board.mechanics import MechanicsParams, ServoMechanics
from sim.servo_board.wire import SerialFaultConfig, SerialWire, WireCounters

log = logging.getLogger(__name__)

LOOP_DT_S = 1.0 / 400.0
UART_SILENCE_S = 1.0  # the firmware sends STATE at 50 Hz: this long without a byte means it is stalled
PULSE_FRAME_TICKS = 4  # the firmware latches a new pulse width every 10 ms servo frame
BoardKind = Literal["simavr", "shared-lib"]


class ServoCoreSim:
    """Firmware core + mechanics in simulated time: no threads, no pty, no wall clock."""

    def __init__(self, params: MechanicsParams | None = None, initial_size_m: float | None = None):
        self.mechanics = ServoMechanics(params, initial_size_m)
        self.core = core_lib.CoreBoard()
        self._acc_s = 0.0
        self._ticks = 0
        self._pulse_us = float(self.core.pulse_us())
        self._seq = 0

    @property
    def size_m(self) -> float:
        return self.mechanics.size_m

    @property
    def pulse_us(self) -> float:
        return self._pulse_us

    def adc_count(self) -> int:
        return max(0, min(1023, round(self.mechanics.sensor_adc())))

    def feed(self, data: bytes) -> None:
        """Bytes arriving on the board's UART."""
        self.core.rx(data)

    def read_tx(self) -> bytes:
        """Bytes the board has transmitted since the last call."""
        return self.core.take_tx()

    def tick(self) -> None:
        """One 2.5 ms control period: sample, control, move."""
        self.core.step(self.adc_count())
        if self._ticks % PULSE_FRAME_TICKS == 0:
            self._pulse_us = float(self.core.pulse_us())
        self._ticks += 1
        self.mechanics.step(LOOP_DT_S, self._pulse_us)

    def step(self, dt_s: float) -> None:
        """Advance by dt_s (whole control periods; the remainder is carried over)."""
        self._acc_s += dt_s
        while self._acc_s >= LOOP_DT_S - 1e-12:
            self._acc_s -= LOOP_DT_S
            self.tick()

    def command_target_size_m(self, size_m: float) -> None:
        """Send a SET_TARGET frame through the protocol path (the reply lands in read_tx())."""
        self._seq = (self._seq + 1) & 0xFF
        self.feed(b"\x00" + protocol.encode_message(protocol.SetTarget(round(size_m * 1e6)), self._seq))

    def state(self) -> protocol.State:
        return protocol.State.unpack(self.core.state_payload())

    def set_obstruction_min_size_m(self, value: float | None) -> None:
        self.mechanics.set_obstruction(value)


class ServoBoardSim(abc.ABC):
    """A simulated board on a pty; thread-safe accessors; start()/stop() or a with-block."""

    kind: BoardKind

    def __init__(self, params: MechanicsParams | None = None, *, initial_size_m: float | None = None,
                 pty_link: str | os.PathLike | None = None, faults: SerialFaultConfig | None = None):
        self._mech = ServoMechanics(params, initial_size_m)
        self._lock = threading.Lock()
        self._tmpdir = tempfile.mkdtemp(prefix="ringservo-")
        self.pty_path = str(pty_link) if pty_link else os.path.join(self._tmpdir, "ringservo")
        self._pty_ready = threading.Event()
        self._wire = SerialWire(self.pty_path, faults, on_ready=self._on_wire)
        self._stop_evt = threading.Event()
        self._started = False

    # -- the common interface ------------------------------------------------------------
    def size_m(self) -> float:
        with self._lock:
            return self._mech.size_m

    def cord_tension_n(self) -> float:
        with self._lock:
            return self._mech.cord_tension_n()

    def set_obstruction_min_size_m(self, value: float | None) -> None:
        with self._lock:
            self._mech.set_obstruction(value)

    @property
    def faults(self) -> SerialFaultConfig:
        return self._wire.faults

    def unplug(self, duration_s: float | None = None) -> None:
        """Close the pty now; a new one appears at ``pty_path`` after duration_s (None: at replug())."""
        self._pty_ready.clear()
        self._wire.request_unplug(duration_s)

    def replug(self) -> None:
        self._wire.request_replug()

    def serial_counters(self) -> WireCounters:
        """Bytes through the fault layer and what it did to them, unplugs and replugs."""
        return dataclasses.replace(self._wire.counters, to_board=dataclasses.replace(self._wire.counters.to_board),
                                   to_host=dataclasses.replace(self._wire.counters.to_host))

    def record_sent_frames(self, maxlen: int | None = 10000) -> None:
        """Record every frame the board sends, as it left the board (before the fault layer)."""
        self._wire.record_sent_frames(maxlen)

    def sent_frames(self) -> list[protocol.Frame]:
        return self._wire.sent_frames()

    def start(self, timeout_s: float = 5.0) -> "ServoBoardSim":
        if self._started:
            return self
        self._started = True
        try:
            self._start()
            if not self._pty_ready.wait(timeout_s):
                raise LinkTimeout(f"{self.kind} servo board: no pty within {timeout_s} s")
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        self._stop()
        self._wire.close()
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> "ServoBoardSim":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @abc.abstractmethod
    def pulse_us(self) -> float:
        """Last servo pulse width seen by the mechanics (0: none)."""

    @abc.abstractmethod
    def _start(self) -> None: ...

    @abc.abstractmethod
    def _stop(self) -> None: ...

    def _on_wire(self, plugged: bool) -> None:
        (self._pty_ready.set if plugged else self._pty_ready.clear)()

    def _exchange(self, rfds: list[int], timeout_s: float, wfds: list[int] = ()) -> list[int]:
        """Wait up to timeout_s for host bytes or the given fds; flushes the host backlog.

        Returns the readable fds (the wire's own fd among them when the host wrote)."""
        wire_fd = self._wire.fileno()
        rfds = rfds + ([wire_fd] if wire_fd is not None else [])
        wfds = list(wfds) + ([wire_fd] if self._wire.wants_write() else [])
        if not rfds and not wfds:
            self._stop_evt.wait(timeout_s)
            return []
        readable, writable, _ = select.select(rfds, wfds, [], timeout_s)
        if wire_fd in writable:
            self._wire.write_to_host(b"")
        return readable


class SimavrServoBoard(ServoBoardSim):
    """The real firmware under simavr; mechanics integrated in simulated time.

    The host program's own pty carries the firmware's UART; a relay thread joins it to the wire.
    """

    kind: BoardKind = "simavr"

    def __init__(self, params: MechanicsParams | None = None, **kw):
        super().__init__(params, **kw)
        self._proc: subprocess.Popen | None = None
        self._threads: list[threading.Thread] = []
        self._stdin_lock = threading.Lock()
        self._pulse_us = 0.0
        self._last_sim_us: int | None = None
        self._last_mv = -1
        self._uart_path: str | None = None
        self._uart_ready = threading.Event()
        self.uart_silences = 0  # times the firmware's UART was silent for UART_SILENCE_S (host program stalled)

    @staticmethod
    def available() -> bool:
        return core_lib.simavr_host_program().exists() and core_lib.firmware_elf().exists()

    def pulse_us(self) -> float:
        with self._lock:
            return self._pulse_us

    @property
    def host_pid(self) -> int | None:
        """The simavr host program's process id (None when not running)."""
        proc = self._proc
        return proc.pid if proc is not None else None

    def _start(self) -> None:
        host = core_lib.require(core_lib.simavr_host_program())
        elf = core_lib.require(core_lib.firmware_elf())
        self._proc = subprocess.Popen([str(host), str(elf)], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0)
        self._send(f"A {self._millivolts()}")
        for target, name in ((self._read_events, "events"), (self._read_stderr, "stderr"),
                             (self._relay, "relay")):
            t = threading.Thread(target=target, name=f"simavr-board-{name}", daemon=True)
            t.start()
            self._threads.append(t)

    def _stop(self) -> None:
        self._stop_evt.set()
        proc, self._proc = self._proc, None
        if proc is not None:
            self._send_to(proc, "Q")
            try:
                proc.stdin.close()
            except OSError:
                pass
            try:
                proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                proc.terminate()
                try:
                    proc.wait(timeout=2.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        self._uart_ready.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        if proc is not None:
            for f in (proc.stdout, proc.stderr):
                f.close()

    def _send(self, line: str) -> None:
        if self._proc is not None:
            self._send_to(self._proc, line)

    def _send_to(self, proc: subprocess.Popen, line: str) -> None:
        with self._stdin_lock:
            try:
                proc.stdin.write(line.encode() + b"\n")
            except (OSError, ValueError):
                pass  # the host program is gone; _stop() reaps it

    def _millivolts(self) -> int:
        """Sensor voltage that simavr (ADC = floor(mV * 1023 / 5000)) turns into the nearest count."""
        count = max(0, min(1023, round(self._mech.sensor_adc())))
        return math.floor((count + 0.5) * 5000 / 1023)

    def _read_events(self) -> None:
        proc = self._proc
        for raw in proc.stdout:
            parts = raw.split()
            if not parts:
                continue
            if parts[0] == b"S" and len(parts) == 3:
                t_us, pulse_ns = int(parts[1]), int(parts[2])
                with self._lock:
                    self._pulse_us = pulse_ns * 1e-3
                    if self._last_sim_us is not None:
                        self._mech.step((t_us - self._last_sim_us) * 1e-6, self._pulse_us)
                    self._last_sim_us = t_us
                    mv = self._millivolts()
                if mv != self._last_mv:
                    self._last_mv = mv
                    self._send_to(proc, f"A {mv}")
            elif parts[0] == b"P" and len(parts) == 2:
                self._uart_path = parts[1].decode()
                self._uart_ready.set()

    def _read_stderr(self) -> None:
        for raw in self._proc.stderr:
            log.debug("servo_simavr_host: %s", raw.decode(errors="replace").rstrip())

    def _relay(self) -> None:
        """Firmware UART (the host program's pty) <-> the wire, until stop or the program exits."""
        if not self._uart_ready.wait(10.0) or self._stop_evt.is_set() or self._uart_path is None:
            return
        uart = os.open(self._uart_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(uart, termios.TCSANOW)
            self._wire.open()
            to_uart = b""
            last_uart_s, silent = time.monotonic(), False
            while not self._stop_evt.is_set():
                self._wire.service()
                readable = self._exchange([uart], 0.02, [uart] if to_uart else [])
                now = time.monotonic()
                if uart in readable:
                    try:
                        self._wire.write_to_host(os.read(uart, 4096))
                        last_uart_s = now
                    except BlockingIOError:
                        pass
                    except OSError:  # the host program closed its pty: it is exiting
                        break
                if not silent and now - last_uart_s > UART_SILENCE_S:
                    silent = True
                    self.uart_silences += 1
                    log.warning("simavr board: no byte from the firmware's UART for %.1f s (host program "
                                "stalled?)", UART_SILENCE_S)
                elif silent and last_uart_s == now:
                    silent = False
                    log.info("simavr board: the firmware's UART is talking again")
                if self._wire.fileno() in readable:
                    to_uart += self._wire.read_from_host()
                if to_uart:
                    try:
                        to_uart = to_uart[os.write(uart, to_uart):]
                    except BlockingIOError:
                        pass
                    except OSError:
                        break
        finally:
            os.close(uart)


class SharedLibServoBoard(ServoBoardSim):
    """The firmware's C core (shared library) in a real-time 400 Hz thread, bridged to the wire."""

    kind: BoardKind = "shared-lib"

    def __init__(self, params: MechanicsParams | None = None, *, initial_size_m: float | None = None, **kw):
        super().__init__(params, initial_size_m=initial_size_m, **kw)
        self._sim = ServoCoreSim(params, initial_size_m)
        self._mech = self._sim.mechanics  # one model: the base class's accessors lock around it
        self._thread: threading.Thread | None = None

    def pulse_us(self) -> float:
        with self._lock:
            return self._sim.pulse_us

    def _start(self) -> None:
        self._wire.open()
        self._thread = threading.Thread(target=self._run, name="shared-lib-board", daemon=True)
        self._thread.start()

    def _stop(self) -> None:
        self._stop_evt.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._sim.core.close()

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop_evt.is_set():
            self._wire.service()
            if self._exchange([], max(0.0, next_t - time.monotonic())):
                data = self._wire.read_from_host()
                with self._lock:
                    self._sim.feed(data)
            now = time.monotonic()
            if now >= next_t:
                with self._lock:
                    self._sim.tick()
                next_t += LOOP_DT_S
                if now - next_t > 0.1:  # overloaded: slip rather than race
                    next_t = now
            with self._lock:
                tx = self._sim.read_tx()
            self._wire.write_to_host(tx)


def open_board(kind: Literal["auto", "simavr", "shared-lib"] = "auto", **kw) -> ServoBoardSim:
    """Create (not start) a board; "auto" picks simavr when its build is available (a warning
    says so when it falls back). The board's ``kind`` is the one that really runs: outputs name it."""
    if kind == "auto":
        kind = "simavr" if SimavrServoBoard.available() else "shared-lib"
        if kind == "shared-lib":
            log.warning("servo board auto: the simavr host program is not built (%s), running the firmware's "
                        "C core (shared-lib) instead of the real firmware", core_lib.simavr_host_program())
    if kind == "simavr":
        return SimavrServoBoard(**kw)
    if kind == "shared-lib":
        return SharedLibServoBoard(**kw)
    raise RingRotorError(f"unknown servo board kind {kind!r} (auto, simavr, shared-lib)")
