"""The interface every motion-capture system implements, and the sample it produces.

A source runs its own reader (thread or event loop), converts the system's pose to ENU/FLU
through :class:`onboard.frames.MocapAlignment` and hands each frame to the callback. It never
blocks the caller; :meth:`MocapSource.close` stops the reader within its timeout.
"""
from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np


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
