"""The grasp's contact detector (onboard/missions/programs/grasp.py): a size that stops moving
above its target is a contact; a size that stops coming in (the board's telemetry late) is not."""
from __future__ import annotations

import types
from collections import deque

import numpy as np

from onboard.missions.config import ExecutorConfig
from onboard.missions.programs.grasp import contact_detected


def run_detector(age_s: float, duration_s: float = 0.3, period_s: float = 0.01) -> float | None:
    """The ring held at 0.40 m while its target ramps down from 0.39 m at the servo's speed,
    every measurement ``age_s`` old; the size at which a contact was detected (None: none)."""
    ctx = types.SimpleNamespace(cfg=ExecutorConfig(), size_hist=deque(maxlen=100))
    out: dict = {}
    for t in np.arange(0.0, duration_s, period_s):
        ctx.size_hist.append((float(t), 0.40, 0.39 - 0.08 * float(t), age_s))
        if contact_detected(ctx, types.SimpleNamespace(t_s=float(t), size_m=0.40), out):
            return out["size_m"]
    return None


def test_that_a_size_stalled_above_its_target_on_fresh_telemetry_is_a_contact():
    assert run_detector(age_s=0.01) == 0.40


def test_that_a_size_frozen_because_the_telemetry_stopped_is_not_a_contact():
    assert run_detector(age_s=0.3) is None
    # and just at the limit it still is (50 Hz telemetry, 2.5 periods)
    assert run_detector(age_s=ExecutorConfig().contact_max_telemetry_age_s) == 0.40
