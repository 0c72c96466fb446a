"""`ringrotor-sim bench table3` at one seed: the JSON interface.

The 10-seed run is the benchmark (docs/sim.md); here one seed at 1.5 m/s, one loop, realistic
profile: every row carries the issue's keys, the plots exist, and the NMPC without observer
tracks within 6 cm (measured 2.3 cm at seed 0).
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


def test_that_the_nmpc_beats_both_paper_baselines_at_one_seed(run):
    """The paper's NMPC < PID and < LQR. (PID > LQR, the rest of Table III's ranking, does not
    hold in this simulator: LQR is 15-24 % worse than PID at every speed over 10 seeds, because
    the rotor drag's nose-down moment (prop discs 47 mm under the COG) tilts the compliant PID
    into the motion and cancels ~30 % of the drag, while the LQR's stiff attitude loop holds;
    with the drag's lever at 0, PID > LQR at every speed. Measured in docs/sim.md.)"""
    _, data = run
    avg = {r["controller"]: r["avg_m"]["mean"] for r in data["rows"]}
    assert avg["nmpc"] < 0.5 * min(avg["pid"], avg["lqr"]), avg
