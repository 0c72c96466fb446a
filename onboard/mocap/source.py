"""The interface every motion-capture system implements, and the sample it produces.

A source runs its own reader (thread or event loop), converts the system's pose to ENU/FLU
through :class:`onboard.frames.MocapAlignment` and hands each frame to the callback. It never
blocks the caller; :meth:`MocapSource.close` stops the reader within its timeout.
"""
from __future__ import annotations

import enum
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

log = logging.getLogger(__name__)


class MocapState(enum.Enum):
    CLOSED = "closed"
    CONNECTING = "connecting"      # no connection to the mocap system (yet, or again)
    STREAMING = "streaming"        # frames arrive
    ERROR = "error"                # the system answered, but the body is unknown


@dataclass(frozen=True)
class MocapSample:
    t_rx_s: float                  # time.monotonic() when the frame arrived
    t_mocap_s: float               # the system's own capture timestamp
    frame_number: int
    tracked: bool                  # False: the system lost the body (all NaN)
    pos_enu_m: np.ndarray | None
    quat_wxyz: np.ndarray | None   # body FLU → world ENU
    residual_m: float = float("nan")


class SourceBase:
    """What every source shares: the client package check, the frame alignment, the connection
    state and counters, and the hand-over of a sample to the consumer (whose bugs must not stop
    the reader)."""

    system = ""          # the [mocap] system value
    package = ""         # the PyPI client it needs, and its import name
    module = ""

    def __init__(self, cfg):
        import importlib

        from onboard.errors import ConfigError
        from onboard.frames import MocapAlignment

        try:
            importlib.import_module(self.module)
        except ImportError as exc:
            raise ConfigError(f"mocap.system {self.system!r} needs the {self.package} package: {exc}") from None
        self.cfg = cfg
        self.alignment = MocapAlignment(cfg.lab_to_enu_wxyz, cfg.lab_origin_enu_m, cfg.flu_to_body_wxyz)
        self.state = MocapState.CLOSED
        self.error: str | None = None
        self._on_sample: Callable[[MocapSample], None] | None = None
        self.connects = 0
        self.disconnects = 0
        self.frames = 0
        self.server = ""     # what the system says it is

    def _stats(self, **extra) -> dict:
        return {"system": self.system, "state": self.state.value, "host": f"{self.cfg.host}:{self.cfg.server_port}",
                "body": self.cfg.body, **extra, "connects": self.connects, "disconnects": self.disconnects,
                "frames_rx": self.frames, "error": self.error, "server": self.server}

    def _emit(self, sample: MocapSample) -> None:
        self.frames += 1
        if self._on_sample is not None:
            try:
                self._on_sample(sample)
            except Exception:  # noqa: BLE001 - a consumer bug must not stop the reader
                log.exception("mocap sample handler failed")


class MocapSource(Protocol):
    state: MocapState

    def start(self, on_sample: Callable[[MocapSample], None]) -> None: ...
    def stats(self) -> dict: ...
    def close(self, timeout_s: float = 2.0) -> None: ...


def open_source(cfg) -> MocapSource:
    """The source for ``cfg.system`` (an :class:`onboard.mocap.config.MocapSection`)."""
    if cfg.system == "qualisys":
        from onboard.mocap.qualisys import QualisysSource

        return QualisysSource(cfg)
    if cfg.system == "natnet":
        from onboard.mocap.natnet import NatNetSource

        return NatNetSource(cfg)
    raise ValueError(f"mocap.system {cfg.system!r} is not supported")
