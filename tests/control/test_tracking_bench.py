"""`ringrotor-sim bench tracking --quick`: JSON shape and the NMPC's tracking of the 1.5 m/s 8-figure.

Bounds from the full bench (docs/nmpc.md): NMPC avg 1.4 mm, max 4.1 mm at 1.5 m/s with the
disturbance observer; the test allows 1 cm / 3 cm.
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
    rc = main(["bench", "tracking", "--quick", "--json", "--workers", "2", "--opt=-O1",
               "--cache-dir", str(root / "cache"), "--out", str(out)])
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


def test_that_the_nmpc_tracks_the_1_5_m_s_figure_8_within_a_centimetre(quick_run):
    _, data = quick_run
    for name in ("nmpc", "nmpc_morph_aware"):
        assert data["1.5"][name]["avg_m"] < 0.01
        assert data["1.5"][name]["max_m"] < 0.03


def test_that_the_nmpc_beats_both_baselines_on_average_error(quick_run):
    _, data = quick_run
    row = data["1.5"]
    assert row["nmpc"]["avg_m"] < min(row["pid"]["avg_m"], row["lqr"]["avg_m"])
