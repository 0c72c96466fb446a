"""A simulated mocap server (QTM RT or NatNet) stepped in a thread, for the client tests."""
from __future__ import annotations

import threading
import time

import numpy as np

from onboard.frames import quat_from_qtm_euler_deg


class ServerThread:
    """Steps ``server_cls(cfg)`` at 500 Hz with ``pose(t) -> (pos, quat, tracked, frozen)``; the
    server's clock (its frame timestamps) is ``t``."""

    def __init__(self, cfg, pose, server_cls=None):
        if server_cls is None:
            from sim.mocap.qtm_server import QtmRtServer as server_cls
        self.server = server_cls(cfg)
        self.pose = pose
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.t0 = time.monotonic()      # the server's clock is time.monotonic() - t0

    def _run(self):
        self.t0 = t0 = time.monotonic()
        while not self._stop.is_set():
            t = time.monotonic() - t0
            pos, quat, tracked, frozen = self.pose(t)
            self.server.step(t, pos, quat, tracked, frozen)
            time.sleep(0.002)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)
        self.server.close()


def truth(t):
    """A moving, turning pose: ENU position (m) and attitude (FLU → ENU)."""
    pos = np.array([0.5 * np.sin(t), 0.3 * t, 1.0])
    quat = quat_from_qtm_euler_deg(5.0, -3.0, 20.0 + 10.0 * t)
    return pos, quat
