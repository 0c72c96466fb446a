"""`ringrotor-sim bench solver` (short run): every controller is measured on the morphing
8-figure (no hover fallback, no dropped baseline) and the JSON has the documented shape."""
from __future__ import annotations

import json

import pytest

from sim.cli import main

pytestmark = pytest.mark.timeout(300)
DURATION_S = 1.0
STEPS = int(DURATION_S * 100) - 10   # 100 Hz, the first 10 steps left out (one-off allocations)
DIST_KEYS = {"median", "p90", "p99", "max", "n"}


def test_that_the_solver_bench_measures_the_nmpc_and_both_baselines_on_the_morphing_figure_8(tmp_path, capsys,
                                                                                             monkeypatch):
    monkeypatch.setenv("RINGROTOR_RESULTS_DIR", str(tmp_path))
    out = tmp_path / "bench_solver.json"
    assert main(["bench", "solver", "--duration-s", str(DURATION_S), "--json", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    data = json.loads(out.read_text())
    assert json.loads(printed[printed.index("{"):]) == data
    assert data["scenario"] == "figure8 2.5 m/s + morph" and data["duration_s"] == DURATION_S
    for key in ("nmpc_solve_ms", "nmpc_step_ms", "pid_step_ms", "lqr_step_ms"):
        d = data[key]
        assert set(d) == DIST_KEYS, (key, d)
        assert d["n"] == STEPS and 0.0 < d["median"] <= d["p90"] <= d["p99"] <= d["max"], (key, d)
    assert set(data["realtime_factor_by_controller"]) == set(data["tracking_error_m"]) == {"nmpc", "pid", "lqr"}
    assert data["nmpc_degraded_steps"] == 0
    # the first second on the figure (deterministic: identical in 3 runs): mean / max NMPC 0.74 / 1.27 mm,
    # PID 2.6 / 6.6 mm, LQR 3.1 / 6.1 mm; bounds 2x that
    bounds_m = {"nmpc": (0.0015, 0.0026), "pid": (0.0053, 0.0132), "lqr": (0.0063, 0.0123)}
    for name, err in data["tracking_error_m"].items():
        mean_m, max_m = bounds_m[name]
        assert 0.0 < err["mean"] < mean_m and err["mean"] <= err["max"] < max_m, (name, err)
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
