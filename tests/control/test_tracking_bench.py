"""`ringrotor-sim bench tracking --quick`: JSON shape and the NMPC's tracking of the 1.5 m/s 8-figure.

Bounds: this quick run (1 loop, -O1, seeded noise: deterministic, 2 runs identical) measures NMPC
avg 1.51 mm, max 3.74 mm (morph-aware 1.51 / 3.75 mm), PID 2.55 / 4.47 mm, LQR 2.31 / 4.13 mm; the
NMPC bounds are 2x that. Every flight must end without a crash, a failed solver or a degraded step.
"""
from __future__ import annotations

import json

import pytest

from sim.cli import main

pytestmark = pytest.mark.timeout(180)
METRICS = {"avg_m", "max_m", "saturated_fraction"}
CONTROLLERS = {"pid", "lqr", "nmpc", "nmpc_morph_aware"}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench_tracking")
    out = root / "bench_tracking.json"
    # the standard solver cache: the -O1 library is compiled once per machine (60-160 s on 2 cores)
    rc = main(["bench", "tracking", "--quick", "--json", "--workers", "2", "--opt=-O1", "--out", str(out)])
    assert rc == 0
    return root, json.loads(out.read_text())


def test_that_the_quick_bench_writes_the_table_iii_shape(quick_run):
    root, data = quick_run
    assert set(data["1.5"]) == CONTROLLERS
    for metrics in data["1.5"].values():
        assert set(metrics) == METRICS
        assert all(isinstance(v, float) for v in metrics.values())
    assert data["config"]["mismatch"]["mass_scale"] != 1.0
    for png in ("tracking_paths.png", "tracking_rates.png", "tracking_thrusts.png"):
        assert (root / png).stat().st_size > 10_000


def test_that_every_quick_flight_ends_without_a_crash_a_failed_solver_or_a_degraded_step(quick_run):
    _, data = quick_run
    details = data["details"]
    assert {k.split("/")[1] for k in details} == CONTROLLERS
    for key, d in details.items():
        assert d["failed"] is None and d["crashed"] is False and d["degraded_steps"] == 0, (key, d)


def test_that_the_nmpc_tracks_the_1_5_m_s_figure_8_within_twice_the_measured_error(quick_run):
    _, data = quick_run
    for name in ("nmpc", "nmpc_morph_aware"):
        assert data["1.5"][name]["avg_m"] < 0.0031, data["1.5"][name]
        assert data["1.5"][name]["max_m"] < 0.0075, data["1.5"][name]


def test_that_the_nmpc_beats_both_baselines_on_average_error(quick_run):
    _, data = quick_run
    row = data["1.5"]
    assert row["nmpc"]["avg_m"] < min(row["pid"]["avg_m"], row["lqr"]["avg_m"])
