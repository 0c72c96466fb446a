"""``ringrotor-sim bench hil`` and ``bench soak`` in quick mode: real processes, the JSON they
write and that its figures are sane (a 100 Hz loop, a completed flight, plausible CPU/RSS)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from .conftest import REPO_ROOT

pytestmark = pytest.mark.hil

# Bounds: 2x the worst of 5 runs of each bench (2026-12-18, the rig pinned and SCHED_RR, on the
# 2-core machine while two other jobs and a pytest run loaded it, load average 3-5):
# `bench hil --duration-s 15`: misses 0.13 / 1.07 / 0.47 / 1.55 / 0.52 % (a command > 5 ms after
# its state, or none within 15 ms), latency p99 3.7-5.3 ms, period median 10.00-10.03 ms (std
# <= 1.0, |period - 10 ms| p99 <= 3.8 ms), tracking 18-19 mm mean / 94 mm max against the sim's
# truth; `bench soak --minutes 0.5` of hops: misses 2.81 / 0.39 / 1.13 / 0.13 / 0.24 %.
# Before the rig ran SCHED_RR, the same quick bench inside a full CI run missed 36 % (0.68 m max).
MAX_MISS_FRACTION = 0.032
MAX_SOAK_MISS_FRACTION = 0.057
MAX_TRACKING_M = 0.19
MAX_LATENCY_P99_MS = 10.6

HOP = """schema_version = 1
mission_id = "hop"
[[steps]]
type = "takeoff"
altitude_m = 0.6
[[steps]]
type = "morph"
size_m = 0.30
[[steps]]
type = "land"
"""


def bench(tmp_path, *args: str, timeout_s: float = 240.0) -> dict:
    out = tmp_path / "result.json"
    proc = subprocess.run([sys.executable, "-m", "sim.cli", "bench", *args, "--json", "--out", str(out)],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, "RINGROTOR_RESULTS_DIR": str(tmp_path / "results")})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    printed = json.loads(proc.stdout)
    assert printed == json.loads(out.read_text())
    assert (tmp_path / "result.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    return printed


def check_processes(processes: dict) -> None:
    for name in ("sim", "onboard", "bench"):
        p = processes[name]
        assert 0.0 < p["cpu_pct_mean"] <= p["cpu_pct_max"] <= 100.0 * (os.cpu_count() or 1), (name, p)
        assert 10.0 < p["rss_mb_mean"] <= p["rss_mb_max"] < 2000.0, (name, p)



def check_scheduling(rt: dict) -> None:
    """The rig's SCHED_RR (sim/hil.py RigConfig.realtime) is reported, and what ran is what was
    asked; under make test (RINGROTOR_REQUIRE_REALTIME=1) it must have run."""
    assert set(rt) >= {"asked", "policy", "refused", "service_got"}, rt
    if rt["asked"] and not rt["refused"]:
        assert rt["policy"] == "rr" and rt["service_got"] and "rr priority" in rt["service_got"], rt
    if os.environ.get("RINGROTOR_REQUIRE_REALTIME") == "1":
        assert rt["policy"] == "rr", rt

def test_that_the_quick_hil_bench_reports_a_100_hz_loop_and_its_latency(tmp_path):
    r = bench(tmp_path, "hil", "--duration-s", "15")
    assert r["mission"]["outcome"] == "completed"
    assert 12.0 < r["flight_s"] < 45.0
    lp = r["loop"]
    assert lp["steps"] > 100 * 10
    # the loop steps on the sim's 100 Hz states: their period is the sim's, which keeps real time
    # on its pinned core at SCHED_RR (measured 10.00-10.03 ms median)
    assert 9.8 < lp["period_ms"]["median"] < 10.2
    assert lp["period_ms"]["std"] < 2.0 and lp["jitter_abs_ms"]["p99"] < 7.6
    print(f"\n[bench hil] misses {lp['deadline_misses']} of {lp['steps']}, latency {lp['latency_ms']}, "
          f"tracking {r['tracking_error_m']}")
    assert 0 <= lp["deadline_misses"] < MAX_MISS_FRACTION * lp["steps"], (lp["deadline_misses"], lp["steps"])
    assert 0.0 < lp["latency_ms"]["median"] <= lp["latency_ms"]["p99"] < MAX_LATENCY_P99_MS
    assert 0.0 < lp["solve_ms"]["median"] < 10.0
    assert r["sim_state_age_ms"]["estimator_latency"] > 0
    assert r["sim_state_age_ms"]["delay_above_running_min"]["n"] > 50
    # the sim's TRUE position against the reference (its truth log), over the whole flight
    tr = r["tracking_error_m"]
    assert tr["source"] == "sim truth" and tr["covered"] > 0.98, tr
    assert tr["mean"] <= tr["max"] < MAX_TRACKING_M, tr
    assert r["servo_board"] in ("simavr", "shared-lib")   # the board that ran, never "auto"
    check_scheduling(r["realtime"])
    assert not r["sim"]["crashed"]
    check_processes(r["processes"])
    assert r["service"]["fallback_steps"] == 0


def test_that_the_quick_soak_repeats_the_mission_and_reports_memory_over_time(tmp_path):
    mission = tmp_path / "hop.toml"
    mission.write_text(HOP)
    r = bench(tmp_path, "soak", "--minutes", "0.5", "--mission", str(mission), "--sample-s", "1")
    m = r["missions"]
    assert m["sent"] >= 2 and m["completed"] == m["sent"]
    assert [f["mission_id"] for f in m["list"]] == [f"hop-{k}" for k in range(1, m["sent"] + 1)]
    assert 30.0 <= r["duration_s"] < 90.0
    assert set(r["reconnects"]) >= {"servo_link", "mavlink_not_connected_samples", "zenoh_telemetry_gaps",
                                    "zenoh_presence_lost", "gs_lost_events"}
    assert r["servo_board"] in ("simavr", "shared-lib")   # the board that ran, never "auto"
    check_scheduling(r["realtime"])
    # the servo link was really watched: rows logged (1 Hz+) and no reconnect among them
    assert r["reconnects"]["servo_link_samples"] >= 20 and r["reconnects"]["servo_link"] == 0
    assert r["reconnects"]["zenoh_telemetry_gaps"] == 0
    assert isinstance(r["deadline_misses"]["total"], int)
    assert r["deadline_misses"]["total"] < MAX_SOAK_MISS_FRACTION * r["deadline_misses"]["steps"], r["deadline_misses"]
    check_processes(r["processes"])
    series = r["series"]["onboard"]
    assert len(series) >= 20 and series[0]["t_s"] < series[-1]["t_s"]
    assert r["sim"]["battery_remaining"] > 0.95   # the big sim battery: no mission runs it down


def test_that_a_bench_flight_longer_than_one_battery_is_planned_as_successive_missions_the_service_accepts():
    """--duration-s 600 (issue 12's 10-minute flight): one mission that long is beyond the
    vehicle's endurance, so the service would refuse it; the bench flies equal ones back to back."""
    from onboard.interface.validation import check_mission
    from sim.bench.hil import flight_missions, flight_windows

    single = flight_missions(30.0)
    assert len(single) == 1 and single[0][0].mission_id == "bench-hil"
    plan = flight_missions(600.0)
    assert len(plan) > 1
    assert len({m.mission_id for m, _ in plan}) == len(plan)
    for mission, estimate_s in plan:
        reasons, est = check_mission(mission)
        assert reasons == [] and est.duration_s == pytest.approx(estimate_s)
    assert 600.0 <= sum(e for _, e in plan) <= 1.15 * 600.0
    # ... and the loop figures come from the flying phases only, one window per mission.
    rows = [{"t_s": t, "phase": "flying" if (1 <= t <= 3 or 5 <= t <= 6) else "idle"} for t in np.arange(0, 8, 0.01)]
    w = flight_windows(rows)
    assert len(w) == 2 and w[0][0] == pytest.approx(1.0) and w[1][1] == pytest.approx(6.0)
