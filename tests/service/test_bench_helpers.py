"""The soak's figures over a rotated flight log and its last 30 minutes (sim/bench/hil.py,
sim/bench/soak.py), without flying: a log written in three parts, an RSS series with a step."""
from __future__ import annotations

import time

import numpy as np
import pytest

from onboard.service.flightlog import FlightLogWriter
from sim.bench.hil import loop_figures, read_topics
from sim.bench.soak import _rss_slope


def test_that_every_part_of_a_rotated_log_is_read_in_order(tmp_path):
    writer = FlightLogWriter(tmp_path / "flight.mcap", flush_interval_s=0.02, max_file_s=0.05)
    for k in range(30):
        writer.log("/solver", float(k), {"controller": "nmpc", "status": "ok", "solve_ms": 0.5, "step_ms": 1.0,
                                         "period_ms": 10.0, "latency_ms": None if k % 10 == 0 else 1.0,
                                         "predicted": k % 10 == 0, "deadline_misses": k // 15})
        time.sleep(0.01)
    writer.close()
    assert len(writer.paths) >= 3
    rows = read_topics(writer.paths, ("/solver",))["/solver"]
    assert [r["t_s"] for r in rows] == [float(k) for k in range(30)]
    fig = loop_figures(rows)
    assert fig["steps"] == 30 and fig["predicted_steps"] == 3 and fig["deadline_misses"] == 1
    assert fig["latency_ms"]["n"] == 27          # a predicted step has no latency


def test_that_the_rss_slope_of_the_last_30_minutes_ignores_the_warm_up():
    t = np.arange(0.0, 75 * 60.0, 5.0)
    rss = np.where(t < 20 * 60.0, 100.0 + t / 60.0, 120.0) + 0.001 * (t - t[0]) / 3600.0
    assert _rss_slope(t, rss, 1800.0) == pytest.approx(0.001, abs=1e-4)     # flat after warm-up
    assert _rss_slope(t, rss) == pytest.approx(0.001, abs=1e-4)             # the second half too
    assert _rss_slope(t[:200], rss[:200], 1800.0) > 50.0                    # a short run: its second half
