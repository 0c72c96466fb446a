"""Size (morph) profiles L_ref(t): anything with ``sample(t_s) -> sizes_m`` (vectorised).

S size is 0.284 m, L size 0.414 m (REFERENCE.md); profiles start at L (springs relaxed) unless told.
"""
from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from onboard.control.trajectories.smoothstep import smoothstep
from onboard.control.trajectories.template import as_times
from onboard.errors import ConfigError

SIZE_S_M = 0.284
SIZE_L_M = 0.414


@runtime_checkable
class SizeProfile(Protocol):
    def sample(self, t_s) -> np.ndarray:
        """Planned size (m) at the times ``t_s``, shape (M,)."""
        ...


def _check(name: str, value: float, positive: bool = True) -> float:
    if not math.isfinite(value) or (positive and value <= 0):
        raise ConfigError(f"{name} must be {'> 0' if positive else 'finite'}, got {value!r}")
    return float(value)


class ConstantSize:
    def __init__(self, size_m: float = SIZE_L_M):
        self.size_m = _check("size_m", size_m)

    def sample(self, t_s) -> np.ndarray:
        return np.full(as_times(t_s).shape[0], self.size_m)


class PeriodicMorph:
    """Constant morphing: L(t) = mid + amp cos(2π (t − t0) / period), from ``size_a`` to ``size_b``
    and back every ``period_s`` (a cosine: smooth, with peak rate π·|b − a| / period)."""

    def __init__(self, period_s: float = 4.0, size_a_m: float = SIZE_L_M, size_b_m: float = SIZE_S_M,
                 start_s: float = 0.0):
        self.period_s = _check("period_s", period_s)
        self.size_a_m = _check("size_a_m", size_a_m)
        self.size_b_m = _check("size_b_m", size_b_m)
        self.start_s = _check("start_s", start_s, positive=False)

    def sample(self, t_s) -> np.ndarray:
        t = np.maximum(as_times(t_s) - self.start_s, 0.0)
        mid, amp = 0.5 * (self.size_a_m + self.size_b_m), 0.5 * (self.size_a_m - self.size_b_m)
        return mid + amp * np.cos(2 * math.pi * t / self.period_s)


class FastMorph:
    """Fast morphing: hold ``size_a`` for ``hold_s``, move to ``size_b`` in ``transition_s``
    (degree-7 smoothstep), hold, move back, repeat. Period = 2 (hold + transition)."""

    def __init__(self, transition_s: float = 0.5, hold_s: float = 1.5, size_a_m: float = SIZE_L_M,
                 size_b_m: float = SIZE_S_M, start_s: float = 0.0):
        self.transition_s = _check("transition_s", transition_s)
        self.hold_s = _check("hold_s", hold_s, positive=False)
        self.size_a_m = _check("size_a_m", size_a_m)
        self.size_b_m = _check("size_b_m", size_b_m)
        self.start_s = _check("start_s", start_s, positive=False)

    def sample(self, t_s) -> np.ndarray:
        half = self.hold_s + self.transition_s
        t = np.mod(np.maximum(as_times(t_s) - self.start_s, 0.0), 2 * half)
        going = smoothstep((t - self.hold_s) / self.transition_s, 7, 0)[0]
        back = smoothstep((t - half - self.hold_s) / self.transition_s, 7, 0)[0]
        frac = np.where(t < half, going, 1.0 - back)
        return self.size_a_m + (self.size_b_m - self.size_a_m) * frac


class SizeRamp:
    """One move from ``size_from`` to ``size_to`` starting at ``start_s`` over ``duration_s``."""

    def __init__(self, size_from_m: float, size_to_m: float, start_s: float = 0.0, duration_s: float = 0.5):
        self.size_from_m = _check("size_from_m", size_from_m)
        self.size_to_m = _check("size_to_m", size_to_m)
        self.start_s = _check("start_s", start_s, positive=False)
        self.duration_s = _check("duration_s", duration_s)

    def sample(self, t_s) -> np.ndarray:
        s = smoothstep((as_times(t_s) - self.start_s) / self.duration_s, 7, 0)[0]
        return self.size_from_m + (self.size_to_m - self.size_from_m) * s
