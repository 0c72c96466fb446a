"""The truth log tells how fast the simulator ran against the host clock (HIL validity)."""
from __future__ import annotations

import numpy as np
import pytest

from sim.truth_log import TruthLogWriter, read_truth_log


class _State:
    pos_enu_m = np.zeros(3)
    quat_wxyz = np.array([1.0, 0, 0, 0])
    size_m = 0.414


def test_that_the_sim_speed_is_the_fraction_of_real_time_with_the_slowest_second(tmp_path, monkeypatch):
    import sim.truth_log as tl

    clock = {"t": 100.0}
    monkeypatch.setattr(tl.time, "monotonic", lambda: clock["t"])
    w = TruthLogWriter(tmp_path / "truth.csv", physics_dt_s=0.01)
    t_sim = 0.0
    for k in range(1, 401):   # 4 s of host time: 2 s at real time, then 2 s at 25 %
        clock["t"] += 0.01
        t_sim += 0.01 if k <= 200 else 0.0025
        w.record(0, t_sim, lambda: _State)
    w.close()
    speed, slowest = read_truth_log(tmp_path / "truth.csv").sim_speed()
    assert speed == pytest.approx((2.0 + 0.5) / 4.0, abs=0.01)
    assert slowest == pytest.approx(0.25, abs=0.01)
