"""``ringrotor-sim bench zenoh --quick``: the bench runs end to end and reports its keys."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_that_the_quick_zenoh_bench_runs_and_reports_rtt_and_telemetry(tmp_path):
    res = subprocess.run([sys.executable, "-m", "sim.cli", "bench", "zenoh", "--quick", "--json"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env={**os.environ, "RINGROTOR_RESULTS_DIR": str(tmp_path)})
    assert res.returncode == 0, res.stderr[-2000:]
    printed = json.loads(res.stdout)
    assert json.loads((tmp_path / "bench_zenoh.json").read_text()) == printed
    rtt, tel = printed["mission_rtt_ms"], printed["telemetry"]
    assert printed["quick"] is True and rtt["queries"] == 30
    # 5 quick runs on the 2-core machine at load average 13-15: median 0.55-5.2 ms, p99 6-47 ms;
    # bounds 2x the worst
    assert 0 < rtt["median"] < 10.5 and rtt["median"] <= rtt["p99"] < 95.0, rtt
    assert (tel["vehicles"], tel["rate_hz"]) == (2, 20.0)
    assert abs(tel["sent"] - 2 * 20) <= 2  # 2 x 20 Hz x 1 s
    # reliable Zenoh over loopback TCP with a 0.5 s drain: 5 runs of 5 lost nothing, so any loss
    # (or a duplicate) is a bug
    assert tel["received"] == tel["sent"] and tel["loss_frac"] == 0.0, tel
    assert tel["received_per_s"] == pytest.approx(tel["sent"] / tel["duration_s"])
