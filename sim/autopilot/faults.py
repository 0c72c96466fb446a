"""Timed fault injection: link loss/delay/reordering/outage, estimate dropout, motor thrust loss,
a stuck size servo (the plant's internal size model; a servo board has its own serial faults).

Faults come from the config's ``[[faults]]`` tables or a ``--faults FILE.toml``; times are sim
seconds since start. Deterministic for a given seed.
"""
from __future__ import annotations

import numpy as np

from sim.autopilot.config import FaultCfg

DROP = None  # packet_fate: the packet is lost


class FaultSchedule:
    def __init__(self, faults: list[FaultCfg], seed: int):
        self.faults = list(faults)
        self._rng = np.random.default_rng(seed + 7919)
        self._announced: set[int] = set()

    def _active(self, kind: str, now_s: float):
        return (f for f in self.faults if f.kind == kind and f.active(now_s))

    def packet_fate(self, link: str, direction: str, now_s: float) -> float | None:
        """Delay (s, 0 = none) for one packet, or DROP."""
        delay = 0.0
        for f in self.faults:
            if not f.active(now_s) or f.link not in (link, "both") or f.direction not in (direction, "both"):
                continue
            if f.kind == "link_down":
                return DROP
            if f.kind == "packet_loss" and self._rng.random() < f.probability:
                return DROP
            if f.kind == "packet_delay":
                delay += f.delay_s
            elif f.kind == "packet_reorder":
                delay += self._rng.uniform(0.0, f.delay_s)
        return delay

    def estimate_dropout(self, now_s: float) -> bool:
        return any(True for _ in self._active("estimate_dropout", now_s))

    def mocap_dropout(self, now_s: float) -> bool:
        """The mocap system loses the body (frames carry NaN, as QTM sends an untracked body)."""
        return any(True for _ in self._active("mocap_dropout", now_s))

    def mocap_freeze(self, now_s: float) -> bool:
        """The mocap pipeline is stuck: it keeps sending its last pose."""
        return any(True for _ in self._active("mocap_freeze", now_s))

    def servo_stuck(self, now_s: float) -> bool:
        return any(True for _ in self._active("servo_stuck", now_s))

    def motor_scale(self, now_s: float) -> np.ndarray:
        scale = np.ones(4)
        for f in self._active("motor_loss", now_s):
            scale[f.motor_index] *= 1.0 - f.thrust_lost_fraction
        return scale

    def newly_active(self, now_s: float) -> list[FaultCfg]:
        """Faults that became active since the last call (for log lines and STATUSTEXT)."""
        out = []
        for i, f in enumerate(self.faults):
            if f.active(now_s) and i not in self._announced:
                self._announced.add(i)
                out.append(f)
        return out
