"""The simulated cameras, shared by every mocap protocol server (QTM RT, NatNet): capture a frame
of the rigid body at ``rate_hz`` (the truth pose taken into the lab frame, plus position and
attitude noise), hold it for ``latency_s`` (capture → on the wire), and the faults: a hidden body
(untracked frames) and a frozen pipeline (the last pose resent).
"""
from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np

from onboard.frames import MocapAlignment, quat_multiply
from sim.mocap.config import MocapServerCfg


@dataclass(frozen=True)
class MocapFrame:
    """One capture: the rigid body's lab-frame pose (None: not tracked)."""

    frame_number: int
    timestamp_us: int
    pos_lab_mm: np.ndarray | None
    q_lab_body: np.ndarray | None
    residual_mm: float = 0.3


class MocapCapture:
    """Call :meth:`step` every sim step; it returns the frames whose latency has passed."""

    def __init__(self, cfg: MocapServerCfg, seed: int = 1, clock=None):
        """``clock() -> s``: the mocap computer's clock for the frame timestamps (wall time; None:
        the sim time passed to :meth:`step`)."""
        self.cfg = cfg
        self._clock = clock
        self.alignment = MocapAlignment(cfg.lab_to_enu_wxyz, cfg.lab_origin_enu_m, cfg.flu_to_body_wxyz)
        self._rng = np.random.default_rng(seed + 4243)
        self._pending: collections.deque[tuple[float, MocapFrame]] = collections.deque()
        self._frame_number = 0
        self._next_capture_s = 0.0
        self._frozen: MocapFrame | None = None
        self.latest: MocapFrame | None = None       # the newest frame on the wire
        self.frames_captured = 0
        self.frames_untracked = 0                   # captured while the body was hidden (dropout fault)
        # (capture time, the reported pose in ENU) of recent frames: lets the sim match a vision
        # sample that comes back over MAVLink to its capture (end-to-end latency)
        self.captures: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=200)

    def step(self, now_s: float, pos_enu_m, quat_enu_flu, tracked: bool = True,
             frozen: bool = False) -> list[MocapFrame]:
        """Capture when a frame is due; the frames released now (their latency has passed)."""
        if now_s + 1e-9 >= self._next_capture_s:
            self._next_capture_s = max(self._next_capture_s + 1.0 / self.cfg.rate_hz, now_s)
            self._capture(now_s, pos_enu_m, quat_enu_flu, tracked, frozen)
        out = []
        while self._pending and self._pending[0][0] <= now_s:
            out.append(self._pending.popleft()[1])
        if out:
            self.latest = out[-1]
        return out

    def _capture(self, now_s: float, pos_enu_m, quat_enu_flu, tracked: bool, frozen: bool) -> None:
        self._frame_number += 1
        self.frames_captured += 1
        t_us = int(round((self._clock() if self._clock is not None else now_s) * 1e6))
        if frozen and self._frozen is not None:
            f = self._frozen
            frame = MocapFrame(self._frame_number, t_us, f.pos_lab_mm, f.q_lab_body, f.residual_mm)
        elif not tracked:
            self.frames_untracked += 1
            frame = MocapFrame(self._frame_number, t_us, None, None)
        else:
            c = self.cfg
            pos_lab, q_lab = self.alignment.enu_to_lab(pos_enu_m, quat_enu_flu)
            n = self._rng.standard_normal(6)
            half = 0.5 * c.att_noise_rad * n[3:6]
            q_lab = quat_multiply(q_lab, np.array([1.0, *half]))
            q_lab /= np.linalg.norm(q_lab)
            frame = MocapFrame(self._frame_number, t_us, (pos_lab + c.pos_noise_m * n[0:3]) * 1000.0, q_lab)
            reported = np.asarray(frame.pos_lab_mm, dtype=np.float32).astype(float) / 1000.0
            self.captures.append((now_s, self.alignment.lab_to_enu(reported, q_lab)[0]))
        if not frozen:
            self._frozen = frame if frame.pos_lab_mm is not None else self._frozen
        self._pending.append((now_s + self.cfg.latency_s, frame))


class MocapServer:
    """What the simulated mocap servers (QTM RT, NatNet) share: a context manager over
    ``close()`` and the number of connected clients (``self._clients``)."""

    _clients: list

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        raise NotImplementedError

    @property
    def clients(self) -> int:
        return len(self._clients)
