"""``ringrotor-sim bench solver``: NMPC / PID / LQR step-time distributions in closed loop.

Each controller flies the 8-figure (v_max 2.5 m/s, constantly morphing L↔S) in the batch
simulator. Reported: the NMPC solve time (RTI: linearisation + QP) and, for every controller,
the whole step (stage parameters + ``step()``: state in → thrusts out, Python glue included),
as median / p90 / p99 / max in ms, plus the batch simulator's real-time factor.
Writes results/bench_solver.json and results/bench_solver.png.
"""
from __future__ import annotations

import argparse
import gc
import json
import logging
import sys
from pathlib import Path

import numpy as np

from sim.bench.common import distribution, print_table, progress, results_dir, write_json

log = logging.getLogger(__name__)
TARGETS_MS = {"nmpc_solve_ms": {"median": 0.5, "p99": 1.0}, "nmpc_step_ms": {"p99": 1.5}}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.add_argument("--duration-s", type=float, default=10.0, help="closed-loop flight per controller")
    p.add_argument("--v-max", type=float, default=2.5, help="8-figure peak speed, m/s")
    p.add_argument("--cache-dir", help="NMPC solver cache (default: the standard cache)")
    p.add_argument("--out", type=Path, default=None, help="JSON path (default results/bench_solver.json)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG histogram")
    p.add_argument("--no-gc", action="store_true", help="disable Python's cyclic GC during the flights")


def _scenario(model, v_max: float, duration_s: float, horizon: int, dt_s: float):
    """(reference(t, size), duration, name) for the 8-figure while morphing (no fallback: an
    import error is a broken install and ends the bench)."""
    from onboard.control.trajectories import Figure8, PeriodicMorph, ReferenceBuilder

    traj = Figure8(v_max_m_s=v_max, length_m=4.0, height_m=1.5, loops=2)
    builder = ReferenceBuilder(model, traj, PeriodicMorph(period_s=4.0), horizon, dt_s)
    return (lambda t, size: builder.build(t, size)[0]), min(duration_s, traj.duration_s), f"figure8 {v_max} m/s + morph"


def _controllers(model, args, say) -> dict:
    """The NMPC and both baselines (PID, LQR): every one is measured, none is optional."""
    from onboard.control.baselines import BodyRateLqrController, LeePidController
    from onboard.control.nmpc.controller import NmpcController

    return {"nmpc": NmpcController(vehicle=model, cache_dir=args.cache_dir, progress=say),
            "pid": LeePidController(model), "lqr": BodyRateLqrController(model)}


def run(args: argparse.Namespace) -> int:
    from onboard.control.nmpc import StageParamProvider
    from onboard.model import VehicleModel
    from sim.closed_loop import ClosedLoopConfig, run_closed_loop

    model = VehicleModel.default()
    say = (lambda msg: print(msg, file=sys.stderr, flush=True))
    controllers = _controllers(model, args, say)
    nmpc = controllers["nmpc"]
    n, dt = nmpc.config.horizon_steps, nmpc.config.dt_s
    reference, duration, scenario = _scenario(model, args.v_max, args.duration_s, n, dt)
    provider = StageParamProvider(model, n, dt, "morph_aware")
    stage_params = lambda t, ref, size: provider.stage_params(size, ref.size_m)   # noqa: E731
    logs = {}
    for name, ctrl in controllers.items():
        if args.no_gc:
            gc.collect()
            gc.disable()
        try:
            with progress(f"{name}: {scenario}", enabled=not args.json) as update:
                logs[name] = run_closed_loop(ctrl, reference, model, ClosedLoopConfig(duration_s=duration),
                                             stage_params, progress=update)
        finally:
            gc.enable()
    skip = 10   # the first steps include one-off allocations
    result = {
        "scenario": scenario, "duration_s": duration, "solver_library": str(nmpc.build.path),
        "nmpc_solve_ms": distribution(logs["nmpc"].solve_ms[skip:]),
        "nmpc_step_ms": distribution(logs["nmpc"].step_ms[skip:]),
        "realtime_factor": logs["nmpc"].realtime_factor,
        "realtime_factor_by_controller": {k: v.realtime_factor for k, v in logs.items()},
        "tracking_error_m": {k: {"mean": float(v.pos_error_m.mean()), "max": float(v.pos_error_m.max())}
                             for k, v in logs.items()},
        "nmpc_degraded_steps": int(sum(s != "ok" for s in logs["nmpc"].status)),
        "targets_ms": TARGETS_MS,
    }
    for name in ("pid", "lqr"):
        result[f"{name}_step_ms"] = distribution(logs[name].step_ms[skip:])
    out = args.out or results_dir() / "bench_solver.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, result)
    if not args.no_plot:
        _plot(logs, skip, out.with_suffix(".png"))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        rows = []
        for key in ("nmpc_solve_ms", "nmpc_step_ms", "pid_step_ms", "lqr_step_ms"):
            d = result[key]
            rows.append([key, d["median"], d["p90"], d["p99"], d["max"]])
        print_table(["ms", "median", "p90", "p99", "max"], rows, title=f"bench solver: {scenario}, {duration:.1f} s")
        print(f"real-time factor (batch simulator, NMPC): {result['realtime_factor']:.1f}x")
        print(f"wrote {out}")
    return 0


def _plot(logs, skip: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    series = [("nmpc solve", logs["nmpc"].solve_ms)] + [(f"{k} step", v.step_ms) for k, v in logs.items()]
    hi = max(float(np.percentile(v[skip:], 99.9)) for _, v in series)
    bins = np.linspace(0.0, hi * 1.05, 80)
    for label, values in series:
        ax.hist(np.clip(values[skip:], 0, bins[-1]), bins=bins, histtype="step", label=label)
    ax.set_xlabel("time per control step [ms]")
    ax.set_ylabel("count")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title("NMPC / PID / LQR step times (closed loop)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
