"""``ringrotor-sim bench state-source [--runs 3] [--json]``: the controller's state from the
autopilot's estimate or from the onboard fusion (``[mocap] state_source``), flown side by side.

Each run flies the HIL morph hop (take-off to 1 m, morph to 0.30 m, hold 3 s, land; the rig of
:mod:`sim.hil`, shared-lib servo board, no Zenoh) once with ``state_source = "onboard"`` and
once with ``"autopilot"``, back to back, so both see the same machine. Per flight: truth
tracking (|sim truth − reference| over the flying phase, mean and max), the state's own error
against the truth, and how fast the sim ran (sim time over wall time, overall and the slowest
second: on a loaded host both state sources degrade with it). Results:
``results/bench_state_source.json``, the runs in ``results/bench_state_source/``. Exit 1 when a mission did not complete.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from sim.bench.common import print_table, results_dir, write_json
from sim.hil import HilRig, RigConfig, toml_dump

HOP = [{"type": "takeoff", "altitude_m": 1.0}, {"type": "morph", "size_m": 0.30},
       {"type": "hold", "duration_s": 3.0}, {"type": "land"}]
SOURCES = ("onboard", "autopilot")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=int, default=3, help="pairs of flights (default 3)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")


def fly_hop(workdir: Path, state_source: str, timeout_s: float = 200.0) -> dict:
    """Fly the morph hop once on ``state_source``; the figures against the sim's truth."""
    from onboard.service.flightlog import read_flight_log
    from sim.truth_log import tracking_error_m

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    mission = workdir / "hop.toml"
    mission.write_text(toml_dump({"schema_version": 1, "mission_id": "hop", "steps": HOP}))
    cfg = RigConfig(workdir=workdir / "rig", zenoh=False, servo_board="shared-lib", mission=str(mission),
                    exit_when_done=True, duration_s=120, service={"mocap": {"state_source": state_source}})
    with HilRig(cfg) as rig:
        rig.service.wait(timeout_s)
        status, truth = rig.service_status() or {}, rig.truth()
        log = read_flight_log(rig.flight_logs()[-1])
        final = rig.sim_status()
    flying = np.array([m.get("phase") == "flying" for m in log["/commands"].messages])
    err = tracking_error_m(truth, log["/reference"].t_s, log["/reference"].array("pos_enu_m"))[flying]
    st = log["/state"]
    est_err = np.linalg.norm(st.array("pos_enu_m")[flying] - truth.pos_at(st.t_s[flying]), axis=1)
    speed, slowest = truth.sim_speed()
    finite = np.isfinite(err)
    return {"state_source": state_source, "mission": status.get("mission"), "crashed": final.get("crashed"),
            "tracking_mean_m": float(np.nanmean(err)) if finite.any() else None,
            "tracking_max_m": float(np.nanmax(err)) if finite.any() else None,
            "truth_coverage": float(finite.mean()) if finite.size else 0.0,
            "state_err_mean_m": float(np.nanmean(est_err)), "state_err_max_m": float(np.nanmax(est_err)),
            "sim_speed": speed, "sim_speed_slowest_1s": slowest,
            "fusion": (status.get("mocap") or {}).get("fusion")}


def run(args) -> int:
    if not 1 <= args.runs <= 10:
        print("ringrotor-sim bench state-source: --runs must be in [1, 10]", file=sys.stderr)
        return 2
    flights = []
    keep = results_dir("bench_state_source")      # the runs (process logs, MCAP, truth log) are kept
    shutil.rmtree(keep, ignore_errors=True)
    for i in range(args.runs):
        for source in SOURCES:
            print(f"bench state-source: run {i + 1}/{args.runs}, state_source = {source!r}", file=sys.stderr,
                  flush=True)
            flights.append({"run": i + 1, **fly_hop(keep / f"{source}_{i + 1}", source)})
    path = write_json(results_dir() / "bench_state_source.json", {"mission": HOP, "flights": flights})
    if args.json:
        print(json.dumps(flights, indent=1))
    else:
        mm = lambda v: None if v is None else round(v * 1e3, 1)   # noqa: E731
        print_table(["run", "state source", "mission", "tracking mean mm", "max mm", "state err mean mm",
                     "sim speed", "slowest 1 s"],
                    [[f["run"], f["state_source"], f["mission"], mm(f["tracking_mean_m"]), mm(f["tracking_max_m"]),
                      mm(f["state_err_mean_m"]), f"{f['sim_speed']:.0%}", f"{f['sim_speed_slowest_1s']:.0%}"]
                     for f in flights], title="HIL morph hop: truth tracking by state source")
        print(f"results: {path}")
    return 0 if all(f["mission"] == "completed" for f in flights) else 1
