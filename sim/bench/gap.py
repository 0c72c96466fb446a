"""``ringrotor-sim bench gap``: the paper's two crossings, props included, over seeds.

The 0.40 m slot crossed at 0.30 m (missions/gap_horizontal.toml) and the 0.40 x 0.40 m flat
frame crossed at S (missions/hole_vertical.toml), each flown to just past the opening by the
onboard executor and controller in the in-process mission loop (sim/mission_loop.py: the sim's
plant and world are the judge; the executor sees only the mission file and its own state
estimate). ``--profile realistic`` (default): the plant's own physics with the truth drawn per
seed, the lab's sensing and the command delay (sim/profiles/realistic.toml); ``ideal``: the
controller's model with a per-seed mismatch (mass ±3 %, inertia ±10 %, COG ±5 mm) and white noise.

It is also the measurement behind the planner's margins (VehicleLimits.gap_*): the lateral
tracking error within ±0.3 m of the opening's plane (truth minus reference, across the crossing
direction) and the yaw error there, per case, against the configured sigma(v).

JSON (``--json``): ``runs`` of {case, seed, collisions, min_clearance_m, pass_size_m, speed_m_s,
outcome, lateral_rms_m, lateral_max_m, yaw_err_max_rad}, ``lateral_error`` per case
{speed_m_s, sd_m, max_m, k_sigma_m, configured_k_sigma_m, ok}, ``fit`` (sigma = a + b v over the
cases), ``profile``, ``controller``. Exit code 1 when a run collides or does not complete.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from sim.bench.common import print_table, progress, results_dir, write_json

CASES = {
    # case: (world, mission file, steps kept: up to and including the crossing)
    "slot": ("gap_horizontal", "missions/gap_horizontal.toml"),
    "hole": ("hole_vertical", "missions/hole_vertical.toml"),
}
NEAR_PLANE_M = 0.3


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=int, default=10, help="seeds per case (default 10)")
    p.add_argument("--cases", default="slot,hole", help="comma-separated: slot, hole")
    p.add_argument("--controller", choices=["nmpc", "pid", "lqr"], default="nmpc",
                   help="the onboard controller flown (default nmpc, as the service)")
    p.add_argument("--profile", choices=["realistic", "ideal"], default="realistic",
                   help="the simulator's plant profile (default realistic; reported in the output)")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.add_argument("--out", type=Path, default=None, help="JSON path (default results/bench_gap.json)")
    p.add_argument("--cache-dir", help="NMPC solver cache (default: the standard cache)")


def _mission(path: str):
    """The mission file up to the crossing, then a short hold (no landing: it is not measured)."""
    import msgspec

    from onboard.interface.missionfile import load_mission_file
    from onboard.interface.schemas import CrossGap, Hold

    m = load_mission_file(path)
    k = next(i for i, s in enumerate(m.steps) if isinstance(s, CrossGap))
    return msgspec.structs.replace(m, steps=[*m.steps[:k + 1], Hold(duration_s=0.3)]), m.steps[k]


def _no_mismatch():
    from sim.plant import Mismatch

    return Mismatch()


def _truth_draw(seed: int):
    from sim.plant import Mismatch

    rng = np.random.default_rng(1000 + seed)
    return Mismatch(mass_scale=float(1 + rng.uniform(-0.03, 0.03)),
                    inertia_scale=float(1 + rng.uniform(-0.10, 0.10)),
                    cog_offset_m=(float(rng.uniform(-0.005, 0.005)), float(rng.uniform(-0.005, 0.005)), 0.0))


def fly_case(case: str, seed: int, controller, model, profile=None) -> dict:
    from onboard.interface.schemas import MissionState
    from sim.mission_loop import Sim

    world, path = CASES[case]
    mission, step = _mission(path)
    controller.reset()
    realistic = profile is not None and profile.realistic
    sim = Sim(world, mismatch=_truth_draw(seed) if not realistic else _no_mismatch(), seed=seed, model=model,
              controller=controller, profile=profile if realistic else None)
    reply = sim.submit(mission)
    if not reply.accepted:
        return {"case": case, "seed": seed, "outcome": "rejected: " + "; ".join(reply.reasons)}
    f = sim.run(60.0)
    state = sim.executor.status().state
    n = np.asarray(step.normal_enu, float)
    n /= np.linalg.norm(n)
    c = np.asarray(step.centre_enu_m, float)
    p, rp = f.arr("p"), f.arr("rp")
    near = np.abs((p - c) @ n) < NEAR_PLANE_M
    err = p - rp
    lateral = err - np.outer(err @ n, n)
    lat = np.linalg.norm(lateral[near], axis=1) if near.any() else np.array([math.nan])
    yaw = _yaw_err(f, near)
    done = next((e.data for e in f.events if e.kind.value == "step_done" and e.data.get("step") == "cross_gap"), {})
    rec = sim.world.gap_records
    return {"case": case, "seed": seed, "collisions": len(sim.world.collisions),
            "collision_log": [c.text for c in sim.world.collisions[:3]],
            "min_clearance_m": round(min(r.min_clearance_m for r in rec.values()), 4),
            "pass_size_m": done.get("pass_size_m"), "speed_m_s": done.get("speed_m_s"),
            "outcome": state.value, "lateral_rms_m": float(np.sqrt(np.mean(lat ** 2))),
            "lateral_max_m": float(lat.max()), "yaw_err_max_rad": yaw,
            "lateral_samples": lateral[near].tolist()}


def _yaw_err(f, near) -> float:
    """Largest |yaw − reference yaw| near the plane (the reference holds the crossing's yaw)."""
    q = f.arr("q") if "q" in f.rows and f.rows["q"] else None
    if q is None or not near.any():
        return math.nan
    yaw = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
    ref = f.arr("ryaw")
    d = (yaw - ref + math.pi) % (2 * math.pi) - math.pi
    return float(np.abs(d[near]).max())


def summarise(runs: list[dict], limits) -> tuple[dict, dict]:
    """Per case: pooled lateral error sigma (RMS about zero: bias counts) against the configured."""
    out = {}
    for case in sorted({r["case"] for r in runs}):
        rs = [r for r in runs if r["case"] == case and r.get("lateral_samples")]
        if not rs:
            continue
        lat = np.concatenate([np.asarray(r["lateral_samples"]) for r in rs])
        v = float(np.median([r["speed_m_s"] for r in rs if r.get("speed_m_s") is not None] or [math.nan]))
        sd = float(np.sqrt(np.mean(np.sum(lat ** 2, axis=1) / lat.shape[1])))   # per axis
        k = limits.gap_margin_k_sigma
        conf = limits.gap_tracking_margin_m(v)
        yaw = [r["yaw_err_max_rad"] for r in rs if math.isfinite(r.get("yaw_err_max_rad", math.nan))]
        out[case] = {"speed_m_s": v, "sd_m": round(sd, 5), "max_m": round(float(np.abs(lat).max()), 5),
                     "k_sigma_m": round(k * sd, 5), "configured_k_sigma_m": round(conf, 5),
                     "yaw_err_max_rad": round(max(yaw), 5) if yaw else None,
                     "configured_k_sigma_yaw_rad": round(k * limits.gap_yaw_sigma_rad, 5),
                     "ok": bool(k * sd <= conf + 1e-9 and (not yaw or max(yaw) <= k * limits.gap_yaw_sigma_rad))}
    pts = [(s["speed_m_s"], s["sd_m"]) for s in out.values() if math.isfinite(s["speed_m_s"])]
    fit = {}
    if len(pts) >= 2 and len({v for v, _ in pts}) >= 2:
        b, a = np.polyfit([v for v, _ in pts], [s for _, s in pts], 1)
        fit = {"gap_lateral_sigma_m": round(float(a), 5), "gap_lateral_sigma_per_m_s": round(float(b), 5)}
    fit["configured"] = {"gap_lateral_sigma_m": limits.gap_lateral_sigma_m,
                         "gap_lateral_sigma_per_m_s": limits.gap_lateral_sigma_per_m_s,
                         "gap_yaw_sigma_rad": limits.gap_yaw_sigma_rad, "gap_margin_k_sigma": k}
    return out, fit


def run(args) -> int:
    from onboard.control.factory import make_controller
    from onboard.errors import ConfigError
    from onboard.interface.limits import VehicleLimits
    from onboard.model import VehicleModel

    if args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {args.seeds}")
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    bad = [c for c in cases if c not in CASES]
    if bad or not cases:
        raise ConfigError(f"--cases: unknown {', '.join(bad) or '(none)'}; choose from {', '.join(CASES)}")
    from sim.profile import load_profile

    profile = load_profile(args.profile)
    model = VehicleModel.default()
    controller = make_controller(args.controller, model, cache_dir=args.cache_dir)
    limits = VehicleLimits()
    runs = []
    t0 = time.monotonic()
    jobs = [(c, s) for c in cases for s in range(args.seeds)]
    with progress(f"bench gap ({args.controller}, {args.profile})", total=len(jobs), enabled=not args.json) as update:
        for i, (case, seed) in enumerate(jobs):
            runs.append(fly_case(case, seed, controller, model, profile))
            update(i + 1, f"{case} seed {seed}")
    summary, fit = summarise(runs, limits)
    for r in runs:
        r.pop("lateral_samples", None)
    result = {"profile": args.profile, "controller": args.controller, "seeds": args.seeds,
              "measure": "ringrotor-sim bench gap --seeds 10 --json", "wall_s": round(time.monotonic() - t0, 1),
              "runs": runs, "lateral_error": summary, "fit": fit}
    out = args.out or results_dir() / "bench_gap.json"
    write_json(out, result)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_table(["case", "seed", "outcome", "collisions", "min_clearance_m", "pass_size_m", "speed_m_s",
                     "lateral_max_m"],
                    [[r["case"], r["seed"], r["outcome"], r.get("collisions"), r.get("min_clearance_m"),
                      r.get("pass_size_m"), r.get("speed_m_s"), r.get("lateral_max_m")] for r in runs],
                    title=f"bench gap: profile {args.profile}, controller {args.controller}")
        print_table(["case", "speed_m_s", "sd_m", "k_sigma_m", "configured_k_sigma_m", "ok"],
                    [[c, s["speed_m_s"], s["sd_m"], s["k_sigma_m"], s["configured_k_sigma_m"], s["ok"]]
                     for c, s in summary.items()], title="lateral tracking error near the plane")
        print(f"fit: {fit}\nwritten {out}")
    ok = all(r.get("outcome") == "completed" and r.get("collisions") == 0 for r in runs)
    return 0 if ok else 1
