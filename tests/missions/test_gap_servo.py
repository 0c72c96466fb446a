"""The gap plan's shrink against the servo board the sim runs (the firmware's C core and the sim's
own mechanics, in process): the planner must not assume a faster servo than the board is."""
from __future__ import annotations

import numpy as np

from onboard.missions.planning import ServoPlanModel, SizeSchedule
from onboard.servo.protocol import SetTarget, encode_message
from sim.servo_board.board import ServoCoreSim


def _follow(profile, duration_s: float, dt_s: float = 0.01) -> np.ndarray:
    board = ServoCoreSim(None, 0.414)
    rows = []
    for k in range(round(duration_s / dt_s)):
        t = k * dt_s
        board.feed(encode_message(SetTarget(target_um=round(float(profile.sample(t)[0]) * 1e6)), k))
        board.step(dt_s)
        board.read_tx()
        rows.append((t + dt_s, board.size_m))
    return np.array(rows)


def test_that_the_board_follows_the_gap_plans_shrink_as_the_planners_servo_model_predicts():
    servo = ServoPlanModel()
    plan = SizeSchedule(0.414, (servo.ramp(0.0, 0.297 - 0.414),))   # L to the 0.30 m slot's aim
    rows = _follow(plan, plan.end_time_s + 1.0)
    t, size = rows[:, 0], rows[:, 1]
    pred = servo.predict(plan, 0.414, t)
    # measured 0.7 mm: the board at the planned 65 mm/s is within its loaded speed (71 mm/s near S)
    assert np.abs(size - pred).max() < 0.002
    ready = t[np.argmax(pred <= 0.297 + 0.0015)]
    assert size[t >= ready].max() <= 0.297 + 0.002
    # the springs slow the winding near S (71 mm/s, 12 mm before the P law takes over): the plan stays below
    step = _follow(SizeSchedule(0.284, ()), 2.0)
    rate_near_s = -np.diff(step[:, 1])[(step[1:, 1] > 0.30) & (step[1:, 1] < 0.32)] / 0.01
    assert rate_near_s.min() > servo.plan_rate_m_s * 1.05
