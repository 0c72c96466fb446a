"""The sim's truth log (sim/truth_log.py): what the HIL tests judge tracking with."""
from __future__ import annotations

import time

import numpy as np
import pytest

from sim.truth_log import COLUMNS, RATE_HZ, TruthLogWriter, read_truth_log, tracking_error_m


class _State:
    def __init__(self, x):
        self.pos_enu_m = np.array([x, 0.0, 1.0])
        self.quat_wxyz = np.array([1.0, 0.0, 0.0, 0.0])
        self.size_m = 0.414


def test_that_the_truth_log_is_written_at_100_hz_and_read_back_on_the_monotonic_clock(tmp_path):
    dt = 0.002
    w = TruthLogWriter(tmp_path / "truth.csv", dt)
    t_before = time.monotonic()
    for step in range(1, 501):                       # 1 s of sim time at 500 Hz
        w.record(step, step * dt, lambda: _State(step * dt))
    w.close()
    track = read_truth_log(tmp_path / "truth.csv")
    assert (tmp_path / "truth.csv").read_text().splitlines()[0] == ",".join(COLUMNS)
    assert len(track) == int(RATE_HZ) == w.rows
    assert t_before <= track.t_mono_s[0] <= track.t_mono_s[-1] <= time.monotonic()
    assert np.allclose(track.pos_enu_m[:, 0], track.t_sim_s) and np.all(track.size_m == 0.414)


def test_that_the_tracking_error_is_the_truth_against_the_reference_and_nan_outside_the_log(tmp_path):
    path = tmp_path / "truth.csv"
    rows = [",".join(COLUMNS)] + [f"{10 + k * 0.01:.6f},{k * 0.01:.4f},{k * 0.01:.5f},0,1,1,0,0,0,0.4"
                                  for k in range(101)]
    path.write_text("\n".join(rows) + "\n" + "10.5,0.5,9")   # a cut-off last line is dropped
    track = read_truth_log(path)
    assert len(track) == 101
    t = np.array([10.005, 10.5, 11.5])
    ref = np.array([[0.005, 0.0, 1.0], [0.5, 0.3, 1.0], [0.0, 0.0, 1.0]])
    err = tracking_error_m(track, t, ref)
    assert err[0] == pytest.approx(0.0, abs=1e-9) and err[1] == pytest.approx(0.3) and np.isnan(err[2])


def test_that_nothing_onboard_imports_the_simulator_or_reads_its_truth_log():
    """The simulator is the judge: the onboard side never sees its truth (imports or the file)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "onboard"
    offenders = []
    for path in sorted(root.rglob("*.py")):
        text = path.read_text()
        for node in ast.walk(ast.parse(text)):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            offenders += [f"{path.relative_to(root.parent)}: import {n}" for n in names if n.split(".")[0] == "sim"]
        if "truth_log" in text or "truth-log" in text:
            offenders.append(f"{path.relative_to(root.parent)}: mentions the truth log")
    assert offenders == [], offenders
