"""`ringrotor-sim bench table3` at one seed: the JSON interface.

The 10-seed run is the benchmark (docs/sim.md); here one seed at 1.5 m/s, one loop, realistic
profile: every row carries the issue's keys, the plots exist, and the NMPC without observer
tracks within 6 cm (measured 2.7 cm at seed 0).
"""
from __future__ import annotations

import json

import pytest

from sim.cli import main

pytestmark = pytest.mark.timeout(300)
ROW_KEYS = {"controller", "v_max_m_s", "avg_m", "max_m", "rms_m", "saturated_frac", "peak_thrust_n"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench_table3")
    out = root / "bench_table3.json"
    rc = main(["bench", "table3", "--seeds", "1", "--speeds", "1.5", "--controllers", "pid,lqr,nmpc", "--json",
               "--workers", "2", "--opt=-O1", "--out", str(out)])   # the standard solver cache (-O1 built once)
    assert rc == 0
    return root, json.loads(out.read_text())


def test_that_table3_writes_the_issue_keys_and_reports_the_profile(run):
    root, data = run
    assert data["profile"]["name"] == "realistic" and 20 <= data["profile"]["sensor_to_actuator_delay_ms"] <= 40
    assert {r["controller"] for r in data["rows"]} == {"pid", "lqr", "nmpc"}
    for r in data["rows"]:
        assert ROW_KEYS <= set(r)
        assert set(r["avg_m"]) == {"mean", "sd"} and r["failed"] == 0
    nmpc = next(r for r in data["rows"] if r["controller"] == "nmpc")
    assert 0.005 < nmpc["avg_m"]["mean"] < 0.06
    assert len(data["paper"]) == 9
    for png in ("table3_paths.png", "table3_error.png", "table3_thrusts.png"):
        assert (root / png).stat().st_size > 10_000


def test_that_table3_ranks_pid_above_lqr_above_nmpc_at_one_seed(run):
    """Table III's ranking, PID > LQR > NMPC, at seed 0 (1.5 m/s). It failed before the rotor's
    blow-back moment (realistic.toml aero.flapping_k_flap_kg_m_rad < 0) was in the plant: the
    rotor drag's nose-down moment (prop discs 47 mm under the COG) tilted the compliant PID into
    the motion and cancelled ~30 % of the drag, so the stiff LQR was 15-24 % worse than PID.
    The NMPC stays below half of either baseline (measured in docs/sim.md)."""
    _, data = run
    avg = {r["controller"]: r["avg_m"]["mean"] for r in data["rows"]}
    assert avg["pid"] > 1.05 * avg["lqr"], avg
    assert avg["lqr"] > avg["nmpc"], avg
    assert avg["nmpc"] < 0.5 * min(avg["pid"], avg["lqr"]), avg
