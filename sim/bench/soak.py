"""``ringrotor-sim bench soak --minutes N``: the HIL rig flying missions again and again.

One rig for the whole soak (sim vehicle with a battery no soak runs down, onboard service with
the NMPC, servo board under simavr where built). The bench is the operator: a ground station
that stays connected and sends the mission file (default missions/morph_figure8.toml) over
Zenoh, waits for its end and for the vehicle to disarm, and sends it again, until N minutes
have passed (the mission running then finishes). Every ``--sample-s`` it samples CPU and RSS
of each process. Reported: RSS/CPU over time per process (and RSS growth), deadline misses
(total and over time, from the flight log), reconnects and interruptions (servo link
reconnects and MAVLink link-state changes from the log and telemetry, telemetry gaps and
presence losses seen over Zenoh, the service's ground-station-lost events), missions
completed/failed. Writes results/bench_soak.json and results/bench_soak.png; the run (process
logs, MCAP) stays in results/bench_soak/. Exit 1 when a mission did not complete.
"""
from __future__ import annotations

import argparse
import math
import os
import time
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np

from onboard.clitools import positive_float
from onboard.interface.missionfile import load_mission_file
from onboard.interface.validation import check_mission
from sim.bench.common import print_table, results_dir
from sim.bench.hil import (
    Operator, add_pin_arguments, column, fly_on_rig, loop_figures, process_rows, realtime_summary, report,
    wait_disarmed, warnings,
)
from sim.hil import REPO_ROOT

DEFAULT_MISSION = REPO_ROOT / "missions" / "morph_figure8.toml"
REJECTED_RETRY_S = 2.0   # after a rejection, try again this much later ...
MAX_REJECTIONS = 5       # ... and stop after this many rejections in a row


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=positive_float, required=True, help="how long to keep sending missions")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.add_argument("--mission", type=Path, default=DEFAULT_MISSION,
                   help="mission file flown again and again (default missions/morph_figure8.toml)")
    p.add_argument("--sample-s", type=positive_float, default=5.0, help="CPU/memory sampling period (default 5 s)")
    p.add_argument("--servo-board", choices=("auto", "simavr", "shared-lib"), default="auto")
    p.add_argument("--out", type=Path, default=None, help="JSON path (default results/bench_soak.json)")
    add_pin_arguments(p)


def _fly_missions(op: Operator, rig, mission, minutes: float, estimate_s: float, update) -> list[dict]:
    t_start = time.monotonic()
    total_s = minutes * 60.0
    flights: list[dict] = []
    while time.monotonic() - t_start < total_s:
        if not wait_disarmed(rig, 30.0):
            flights.append({"mission_id": None, "outcome": "not_ready", "message": "vehicle still armed after 30 s",
                            "t_start_s": time.monotonic(), "duration_s": 0.0})
            break
        m = msgspec.structs.replace(mission, mission_id=f"{mission.mission_id}-{len(flights) + 1}")
        t0 = time.monotonic()
        done = len(flights)

        def on_progress(frac: float, done=done, t0=t0) -> None:
            elapsed = time.monotonic() - t_start
            update(min(0.97, elapsed / total_s), f"bench soak: mission {done + 1} ({frac:.0%}), "
                                                 f"{elapsed / 60:.1f} of {minutes:g} min")
        outcome, message = op.fly(m, 2 * estimate_s + 60.0, on_progress)
        flights.append({"mission_id": m.mission_id, "outcome": outcome, "message": message,
                        "t_start_s": t0, "duration_s": round(time.monotonic() - t0, 2)})
        if outcome in ("not_delivered", "timeout"):
            break   # the service is gone or stuck: measuring on would measure nothing
        recent = [f["outcome"] for f in flights[-MAX_REJECTIONS:]]
        if recent == ["rejected"] * MAX_REJECTIONS:
            break   # the vehicle keeps refusing (e.g. a link down): retrying proves nothing more
        if outcome == "rejected":
            time.sleep(REJECTED_RETRY_S)
    return flights


def _every(rows: list[dict], n: int) -> list[dict]:
    """Thin a time series to at most ``n`` points for the JSON (the last one kept)."""
    if len(rows) <= n:
        return rows
    step = math.ceil(len(rows) / n)
    return rows[::step] + ([rows[-1]] if (len(rows) - 1) % step else [])


def _rss_slope(t: np.ndarray, rss: np.ndarray, last_s: float | None = None) -> float | None:
    """MB per hour (a line fit) over the last ``last_s`` seconds, or the second half (after
    warm-up) when None or longer than the run; None with too few samples."""
    span = t[-1] - t[0]
    window = span / 2 if last_s is None or last_s >= span else last_s
    sel = t >= t[-1] - window
    if sel.sum() < 3:
        return None
    return float(np.polyfit(t[sel] / 3600.0, rss[sel], 1)[0])


def measure_soak(args) -> dict:
    mission = load_mission_file(args.mission)
    estimate_s = check_mission(mission)[1].duration_s
    load_before = os.getloadavg()
    flown: dict = {}

    def fly(op, rig, update):
        flown["t_start"] = time.monotonic()
        flown["flights"] = _fly_missions(op, rig, mission, args.minutes, estimate_s, update)
        flown["t_end"] = time.monotonic()

    run = fly_on_rig("soak", args, fly, ("/solver", "/links", "/events"), start_frac=0.02, pinned=not args.no_pin)
    t_start, t_end, flights = flown["t_start"], flown["t_end"], flown["flights"]
    kind, sampler, links, sim_status, status, logs, topics = (
        run.kind, run.sampler, run.links, run.sim_status, run.status, run.logs, run.topics)
    solver, link_rows = topics["/solver"], topics["/links"]
    series = sampler.series(t_start, t_end)
    processes = sampler.summary(t_start, t_end)
    for name, s in processes.items():
        s["rss_growth_mb"] = s["rss_mb_last"] - s["rss_mb_first"]
        s["rss_slope_mb_per_h"] = _rss_slope(series[name]["t_s"], series[name]["rss_mb"])
        s["rss_slope_last_30min_mb_per_h"] = _rss_slope(series[name]["t_s"], series[name]["rss_mb"], 1800.0)
    misses_t = column(solver, "t_s")
    misses = column(solver, "deadline_misses")
    servo_reconnects = [r["servo"]["link"]["reconnects"] for r in link_rows if "servo" in r]
    mavlink_states = [r["mavlink"]["state"] for r in link_rows]
    outcomes = Counter(f["outcome"] for f in flights)
    events = Counter(e["kind"] for e in topics["/events"])
    return {
        "bench": "soak", "minutes_requested": args.minutes, "duration_s": round(t_end - t_start, 1),
        "mission_file": str(args.mission), "mission_estimate_s": round(estimate_s, 1), "servo_board": kind, **run.pin,
        "missions": {"sent": len(flights), **{k: outcomes.get(k, 0) for k in
                     ("completed", "failed", "aborted", "rejected", "timeout", "not_delivered", "not_ready")},
                     "list": [{**f, "t_start_s": round(f["t_start_s"] - t_start, 2)} for f in flights]},
        "deadline_misses": {"total": status.get("deadline_misses"), "steps": status.get("steps"),
                            "percent": 100 * (status.get("deadline_misses") or 0) / max(1, status.get("steps") or 0),
                            "per_hour": (status.get("deadline_misses") or 0) / max(1e-9, (t_end - t_start) / 3600)},
        "loop": loop_figures(solver),
        "links": links,
        "reconnects": {
            # None (not 0) when no servo rows were logged: no data is not "no reconnects"
            "servo_link": max(servo_reconnects) if servo_reconnects else None,
            "servo_link_samples": len(servo_reconnects),
            "mavlink_not_connected_samples": sum(s != "connected" for s in mavlink_states),
            "mavlink_lost_messages": max((r["mavlink"].get("lost_messages", 0) for r in link_rows), default=0),
            "zenoh_telemetry_gaps": links["telemetry_gaps"], "zenoh_max_telemetry_gap_s": links["max_telemetry_gap_s"],
            "zenoh_presence_lost": links["presence_lost"], "gs_lost_events": events.get("gs_lost", 0),
            "telemetry_mavlink_state_changes": links["mavlink_state_changes"],
            "telemetry_servo_state_changes": links["servo_state_changes"],
        },
        "service": {k: status.get(k) for k in ("steps", "deadline_misses", "fallback_steps", "state_dropouts")},
        "events": dict(events),
        "processes": processes,
        "sim": {"overruns": sim_status["loop"]["overruns"], "max_lateness_ms": sim_status["loop"]["max_lateness_ms"],
                "crashed": sim_status["crashed"], "failed": sim_status["failed"],
                "battery_remaining": sim_status["battery"]["remaining"]},
        "machine": {"cpus": os.cpu_count(), "loadavg_1min_before": round(load_before[0], 2),
                    "loadavg_1min_after": round(os.getloadavg()[0], 2)},
        "series": {name: _every([{"t_s": round(float(t) - t_start, 1), "cpu_pct": round(float(c), 1),
                                  "rss_mb": round(float(r), 2)}
                                 for t, c, r in zip(s["t_s"], s["cpu_pct"], s["rss_mb"])], 400)
                   for name, s in series.items()},
        "deadline_miss_series": _every([{"t_s": round(float(t) - t_start, 1), "total": int(m)}
                                        for t, m in zip(misses_t[::100], misses[::100]) if t >= t_start], 400),
        "flight_log": str(logs[-1]), "flight_log_parts": [str(p) for p in logs],
    }


def plot(result: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b, c) = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for name, rows in result["series"].items():
        if name == "system":
            continue
        t = [r["t_s"] / 60 for r in rows]
        a.plot(t, [r["rss_mb"] for r in rows], label=name)
        b.plot(t, [r["cpu_pct"] for r in rows], label=name)
    a.set_ylabel("RSS [MB]")
    a.legend(fontsize=8, loc="upper left")
    b.set_ylabel("CPU [% of one core]")
    miss = result["deadline_miss_series"]
    c.plot([r["t_s"] / 60 for r in miss], [r["total"] for r in miss], color="k", label="deadline misses")
    for f in result["missions"]["list"]:
        c.axvline(f["t_start_s"] / 60, color="tab:green" if f["outcome"] == "completed" else "tab:red", lw=0.6)
    c.set_ylabel("deadline misses (total)")
    c.set_xlabel("time [min] (vertical lines: mission starts; green completed, red not)")
    for ax in (a, b, c):
        ax.grid(alpha=0.3)
    m = result["missions"]
    a.set_title(f"soak: {result['duration_s'] / 60:.1f} min, {m['completed']}/{m['sent']} missions completed")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _table(r: dict) -> None:
    m, rc, lp = r["missions"], r["reconnects"], r["loop"]
    rows = [
        ["duration", f"{r['duration_s'] / 60:.1f} min, board {r['servo_board']}"],
        ["scheduling", realtime_summary(r.get("realtime") or {})],
        ["missions completed / sent", f"{m['completed']} / {m['sent']} (failed {m['failed']}, aborted {m['aborted']}, "
                                      f"rejected {m['rejected']}, timeout {m['timeout']})"],
        ["deadline misses", f"{r['deadline_misses']['total']} of {r['deadline_misses']['steps']} steps "
                            f"({r['deadline_misses']['per_hour']:.0f} per hour)"],
        ["period p99 / |dev| p99", f"{lp['period_ms']['p99']:.3f} / {lp['jitter_abs_ms']['p99']:.3f} ms"],
        ["latency median / p99", f"{lp['latency_ms']['median']:.3f} / {lp['latency_ms']['p99']:.3f} ms"],
        ["servo link reconnects", rc["servo_link"]],
        ["MAVLink not-connected samples", f"{rc['mavlink_not_connected_samples']} (lost messages "
                                          f"{rc['mavlink_lost_messages']})"],
        ["Zenoh telemetry gaps > 1 s", f"{rc['zenoh_telemetry_gaps']} (max gap {rc['zenoh_max_telemetry_gap_s']:.2f} s, "
                                       f"presence lost {rc['zenoh_presence_lost']}, gs_lost {rc['gs_lost_events']})"],
        ["sim battery remaining", f"{r['sim']['battery_remaining']:.1%}"],
    ]
    print_table(["metric", "value"], rows, title="HIL soak")
    print()
    proc = [[*row, r["processes"][row[0]]["rss_growth_mb"], r["processes"][row[0]]["rss_slope_mb_per_h"],
             r["processes"][row[0]]["rss_slope_last_30min_mb_per_h"]]
            for row in process_rows(r["processes"])]
    print_table(["process", "CPU mean %", "CPU max %", "RSS mean MB", "RSS max MB", "RSS growth MB", "MB/h (2nd half)",
                 "MB/h (last 30 min)"],
                proc, title="processes (% of one core)")


def run(args) -> int:
    result = measure_soak(args)
    out = args.out or results_dir() / "bench_soak.json"
    result["png"] = str(plot(result, out.with_suffix(".png")))
    result["warnings"] = warnings(result)
    if result["servo_board"] != "none" and not result["reconnects"]["servo_link_samples"]:
        result["warnings"].append("no servo link rows in the flight log: the servo link was not checked")
    report(result, out, args, _table)
    m = result["missions"]
    servo_ok = result["servo_board"] == "none" or result["reconnects"]["servo_link_samples"] > 0
    return 0 if m["sent"] and m["completed"] == m["sent"] and not result["sim"]["crashed"] and servo_ok else 1
