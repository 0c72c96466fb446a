"""The servo link as the control loop's ``ServoPort`` (onboard/service/ports.py).

``set_target_size_m`` only drops the value into a latest-value slot (microseconds; it never waits
for the serial line); a sender thread sends the newest value with ``ServoLink.set_target_size_m``
(acknowledged, retried within a short timeout). A value superseded while a send is in flight is
not sent; the loop re-sends its target periodically anyway, which also feeds the board's watchdog.

``available()`` is the loop's "morphing available": link CONNECTED, telemetry fresh and no fault
flag (WATCHDOG hold, SENSOR_FAULT) in the newest state.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time

from onboard.errors import ConfigError, LinkError, ProtocolError
from onboard.servo import protocol as p
from onboard.servo.link import ServoLink, ServoLinkConfig, ServoLinkState

log = logging.getLogger(__name__)

FAULT_FLAGS = p.StateFlag.WATCHDOG | p.StateFlag.SENSOR_FAULT


@dataclasses.dataclass
class ServoPortCounters:
    targets_requested: int = 0   # set_target_size_m calls
    targets_superseded: int = 0  # replaced in the slot by a newer value before being sent
    targets_acked: int = 0
    targets_rejected: int = 0    # error reply from the board (out of range)
    targets_failed: int = 0      # timeout or link down


class ServoPortAdapter:
    """Non-blocking ServoPort over a started ``ServoLink``; owns the link (``close()`` closes it)."""

    def __init__(self, link: ServoLink, *, stale_after_s: float = 0.2, send_timeout_s: float = 0.1):
        if not (math.isfinite(stale_after_s) and stale_after_s > 0 and math.isfinite(send_timeout_s)
                and send_timeout_s > 0):
            raise ConfigError("ServoPortAdapter: stale_after_s and send_timeout_s must be positive")
        self.link = link
        self.stale_after_s = stale_after_s
        self.send_timeout_s = send_timeout_s
        self._cv = threading.Condition()
        self._slot: float | None = None
        self._closed = False
        self._counters = ServoPortCounters()
        self._last_acked_m: float | None = None
        self._last_error: str | None = None
        self._thread = threading.Thread(target=self._send_loop, name="servo-port-sender", daemon=True)
        self._thread.start()

    # -- ServoPort -------------------------------------------------------------------------------
    def set_target_size_m(self, size_m: float) -> None:
        """Latest-value slot: returns at once; the sender thread transmits the newest value."""
        size_m = float(size_m)
        if not math.isfinite(size_m):
            raise ProtocolError(f"servo port: target size {size_m!r} m is not finite")
        with self._cv:
            if self._closed:
                raise LinkError("servo port closed")
            self._counters.targets_requested += 1
            if self._slot is not None:
                self._counters.targets_superseded += 1
            self._slot = size_m
            self._cv.notify()

    def measured_size_m(self) -> float | None:
        sample = self._fresh_sample()
        return sample.state.size_m if sample is not None else None

    def telemetry_age_s(self) -> float | None:
        sample = self.link.latest_state()
        return time.monotonic() - sample.rx_time_s if sample is not None else None

    def available(self) -> bool:
        if self.link.state is not ServoLinkState.CONNECTED:
            return False
        sample = self._fresh_sample()
        return sample is not None and not sample.state.flags & FAULT_FLAGS

    def stats(self) -> dict:
        sample = self.link.latest_state()
        with self._cv:
            counters = dataclasses.asdict(self._counters)
            acked, error = self._last_acked_m, self._last_error
        out = {
            "state": self.link.state.value,
            "available": self.available(),
            "link": dataclasses.asdict(self.link.counters()),
            "port": counters,
            "last_acked_target_m": acked,
            "last_error": error,
            "telemetry_age_s": time.monotonic() - sample.rx_time_s if sample is not None else None,
        }
        if sample is not None:
            s = sample.state
            out["board"] = {"size_m": s.size_m, "target_m": s.target_m, "flags": str(s.flag_set),
                            "rx_frames": s.rx_frames, "rx_crc_errors": s.rx_crc_errors,
                            "rx_framing_errors": s.rx_framing_errors, "rx_rejected": s.rx_rejected,
                            "watchdog_trips": s.watchdog_trips, "tx_dropped": s.tx_dropped}
        return out

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(timeout=self.send_timeout_s + 1.0)
        self.link.close()

    def __enter__(self) -> "ServoPortAdapter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals -------------------------------------------------------------------------------
    def _fresh_sample(self):
        sample = self.link.latest_state()
        if sample is None or time.monotonic() - sample.rx_time_s > self.stale_after_s:
            return None
        return sample

    def _send_loop(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._closed or self._slot is not None)
                if self._closed:
                    return
                size_m, self._slot = self._slot, None
            outcome, error = "targets_acked", None
            try:
                self.link.set_target_size_m(size_m, timeout_s=self.send_timeout_s)
            except p.ServoErrorReply as exc:
                outcome, error = "targets_rejected", str(exc)
            except (LinkError, ProtocolError) as exc:
                outcome, error = "targets_failed", str(exc)
            with self._cv:
                setattr(self._counters, outcome, getattr(self._counters, outcome) + 1)
                if error is None:
                    self._last_acked_m = size_m
                else:
                    self._last_error = error
            if error is not None:
                log.debug("servo port: target %.4f m not applied: %s", size_m, error)


def open_servo_port(config) -> ServoPortAdapter:
    """Build the port from onboard/service/config.py's ``ServoSection`` (url, baud, timeout_s,
    keepalive_hz). The link starts at once and connects (and reconnects) in the background."""
    link = ServoLink(ServoLinkConfig(port_url=config.url, baudrate=config.baud, call_timeout_s=config.timeout_s,
                                     keepalive_period_s=1.0 / config.keepalive_hz))
    link.start()
    return ServoPortAdapter(link, send_timeout_s=min(config.timeout_s, 0.1))
