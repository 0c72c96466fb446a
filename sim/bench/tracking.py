"""``ringrotor-sim bench tracking``: the paper's Table III in simulation.

The 8-figure (Gerono lemniscate 4 × 2 m, 1.5 m high, 2 loops, 3 s ramps) at v_max 1.5 / 2.0 /
2.5 m/s while constantly morphing L ↔ S (cosine, 4 s period), flown by PID (Lee 2010), body-rate
LQR (Faessler 2017), the NMPC with frozen stage parameters (as the paper) and the morph-aware NMPC.
A fast-morph case (FastMorph, 0.3 s transitions, 0.7 s holds, 2.0 m/s) compares frozen and
morph-aware. Every controller flies the same truth plant, the same noise seed and the same
model mismatch (:data:`MISMATCH`), and by default gets the same disturbance observer (NMPC built
in, PID/LQR through their stage parameters; ``--no-dob``, ``--ablation``). Conditions and
results: docs/nmpc.md.

Writes results/bench_tracking.json and results/tracking_{paths,rates,thrusts}.png.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import signal
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim.bench.common import print_table, progress, results_dir, write_json
from sim.plant import Mismatch

SPEEDS_M_S = (1.5, 2.0, 2.5)
CONTROLLERS = ("pid", "lqr", "nmpc", "nmpc_morph_aware")
FAST_MORPH_SPEED_M_S = 2.0
THRUST_MAX_N = 6.5
# Table III (real flights): average and max position error, m.
PAPER_TABLE_III = {
    "1.5": {"pid": (0.0759, 0.1549), "lqr": (0.0665, 0.1365), "nmpc": (0.0561, 0.1297)},
    "2.0": {"pid": (0.1131, 0.2361), "lqr": (0.0865, 0.1902), "nmpc": (0.0754, 0.1682)},
    "2.5": {"pid": (0.1422, 0.3641), "lqr": (0.1214, 0.2902), "nmpc": (0.0963, 0.2103)},
}
# The truth plant differs from every controller's model in the same way (seeded noise too).
MISMATCH = Mismatch(mass_scale=1.03, inertia_scale=1.05, cog_offset_m=(0.003, -0.002, 0.0))
NOISE_SEED = 7
SETTLE_S = 3.0   # hover at the start point before the figure starts (observer converged, as in a real flight)


@dataclass(frozen=True)
class Job:
    """One flight (picklable, for the worker processes)."""

    case: str                 # "1.5", "2.0", "2.5" or "fast_morph"
    controller: str
    v_max_m_s: float
    morph: str                # "periodic" | "fast"
    loops: int
    cache_dir: str | None
    opt_flags: tuple[str, ...]
    disturbance_observer: bool = True


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of tables")
    p.add_argument("--quick", action="store_true", help="1.5 m/s only, one loop, no fast-morph case")
    p.add_argument("--workers", type=int, default=2, help="parallel flights (spawned processes)")
    p.add_argument("--loops", type=int, default=None, help="8-figure loops (default 2; 1 with --quick)")
    p.add_argument("--no-dob", action="store_true", help="fly every controller without the disturbance observer")
    p.add_argument("--ablation", action="store_true",
                   help="also fly every case with the observer setting flipped (extra 'ablation' key)")
    p.add_argument("--cache-dir", help="NMPC solver cache (default: the standard cache)")
    p.add_argument("--opt", default="-O3", help="gcc flags of the NMPC solver, e.g. --opt=-O1 (default -O3)")
    p.add_argument("--out", type=Path, default=None, help="JSON path (default results/bench_tracking.json)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNGs")


# ------------------------------------------------------------------ one flight (worker side)
def _build(job: Job):
    from onboard.control.nmpc import NmpcConfig, StageParamProvider
    from onboard.control.trajectories import FastMorph, Figure8, PeriodicMorph, ReferenceBuilder
    from onboard.model import VehicleModel
    from onboard.service.config import ControlSection
    from sim.plant import PlantConfig

    model = VehicleModel.default()
    cfg = NmpcConfig(cache_dir=job.cache_dir, opt_flags=job.opt_flags, disturbance_observer=job.disturbance_observer)
    traj = Figure8(v_max_m_s=job.v_max_m_s, length_m=4.0, height_m=1.5, loops=job.loops)
    morph = PeriodicMorph(period_s=4.0) if job.morph == "periodic" else FastMorph(transition_s=0.3, hold_s=0.7)
    builder = ReferenceBuilder(model, traj, morph, cfg.horizon_steps, cfg.dt_s)
    plant_cfg = PlantConfig(mismatch=MISMATCH)
    mode = "morph_aware" if job.controller == "nmpc_morph_aware" else "frozen"
    servo = ControlSection()   # the controller's servo model (the service's defaults), never the plant's truth
    provider = StageParamProvider(model, cfg.horizon_steps, cfg.dt_s, mode, servo.servo_sigma_s,
                                  servo.servo_max_rate_m_s)
    if job.controller.startswith("nmpc"):
        from onboard.control.nmpc.controller import NmpcController
        ctrl = NmpcController(cfg, model)
    else:
        from onboard.control.baselines import BodyRateLqrController, LeePidController
        from onboard.control.nmpc.disturbance import DisturbanceObserver, WithDisturbanceObserver
        ctrl = (LeePidController(model) if job.controller == "pid"
                else BodyRateLqrController(model, control_period_s=cfg.control_period_s))
        if job.disturbance_observer:
            ctrl = WithDisturbanceObserver(ctrl, DisturbanceObserver.from_config(cfg, model))
    return model, ctrl, builder, provider, plant_cfg, traj.duration_s


def fly(job: Job) -> dict:
    """Fly one job; metrics and the (10 ms) time series the plots need."""
    from sim.closed_loop import ClosedLoopConfig, NoiseConfig, run_closed_loop

    model, ctrl, builder, provider, plant_cfg, duration = _build(job)
    config = ClosedLoopConfig(duration_s=SETTLE_S + duration, plant=plant_cfg, noise=NoiseConfig(seed=NOISE_SEED))
    try:
        lg = run_closed_loop(ctrl, lambda t, size: builder.build(t - SETTLE_S, size)[0], model, config,
                             lambda t, ref, size: provider.stage_params(size, ref.size_m))
    except RuntimeError as exc:    # the controller FAILED: no fallback in the batch simulator
        return {"job": asdict(job), "failed": str(exc)}
    fig = lg.t_s >= SETTLE_S - 1e-9          # the metrics cover the figure only
    err = lg.pos_error_m[fig]
    sat = np.any(lg.thrust_cmd_n[fig] >= THRUST_MAX_N - 1e-3, axis=1)
    return {
        "job": asdict(job), "failed": None, "crashed": bool(lg.crashed),
        "avg_m": float(err.mean()), "max_m": float(err.max()), "rmse_m": float(np.sqrt(np.mean(err ** 2))),
        "saturated_fraction": float(sat.mean()), "max_thrust_n": float(lg.thrust_cmd_n[fig].max()),
        "rate_rmse_rad_s": float(np.sqrt(np.mean(np.sum((lg.rate_flu_rad_s - lg.ref_rate_flu_rad_s)[fig] ** 2, 1)))),
        "realtime_factor": lg.realtime_factor, "degraded_steps": int(sum(s != "ok" for s in lg.status)),
        "series": {"t": lg.t_s - SETTLE_S, "pos": lg.pos_enu_m, "ref_pos": lg.ref_pos_enu_m, "rate": lg.rate_flu_rad_s,
                   "ref_rate": lg.ref_rate_flu_rad_s, "thrust": lg.thrust_cmd_n, "size": lg.size_m},
    }


# ------------------------------------------------------------------------ orchestration
def _jobs(args) -> list[Job]:
    loops = args.loops or (1 if args.quick else 2)
    common = dict(loops=loops, cache_dir=args.cache_dir, opt_flags=tuple(args.opt.split()))
    speeds = SPEEDS_M_S[:1] if args.quick else SPEEDS_M_S
    settings = [not args.no_dob] + ([args.no_dob] if args.ablation else [])
    jobs = [Job(f"{v:.1f}", c, v, "periodic", disturbance_observer=dob, **common)
            for dob in settings for v in speeds for c in CONTROLLERS]
    if not args.quick:
        jobs += [Job("fast_morph", c, FAST_MORPH_SPEED_M_S, "fast", disturbance_observer=dob, **common)
                 for dob in settings for c in CONTROLLERS]
    # NMPC flights first: they are the longest, so the pool ends evenly.
    return sorted(jobs, key=lambda j: not j.controller.startswith("nmpc"))


def _ensure_solver(args, say) -> None:
    """Compile the solver once in this process, so the workers only load it."""
    from onboard.control.nmpc import NmpcConfig
    from onboard.control.nmpc.controller import NmpcController

    NmpcController(NmpcConfig(cache_dir=args.cache_dir, opt_flags=tuple(args.opt.split())), progress=say)


def _run_all(jobs: list[Job], workers: int, show: bool) -> list[dict]:
    out = []
    with progress(f"tracking: {len(jobs)} flights", total=len(jobs), enabled=show) as update:
        if workers <= 1:
            for job in jobs:
                out.append(fly(job))
                update(len(out), f"tracking: {job.case} {job.controller} done")
        else:
            ctx = multiprocessing.get_context("spawn")
            # Workers ignore SIGINT: Ctrl-C reaches the parent, whose pool terminates them.
            with ctx.Pool(processes=workers, initializer=signal.signal,
                          initargs=(signal.SIGINT, signal.SIG_IGN)) as pool:
                for res in pool.imap_unordered(fly, jobs):
                    out.append(res)
                    update(len(out), f"tracking: {res['job']['case']} {res['job']['controller']} done")
    return out


def _metrics(res: dict) -> dict:
    if res["failed"]:
        return {"avg_m": None, "max_m": None, "saturated_fraction": None}
    return {k: res[k] for k in ("avg_m", "max_m", "saturated_fraction")}


def _table(results: list[dict]) -> dict:
    out: dict = {}
    for r in results:
        out.setdefault(r["job"]["case"], {})[r["job"]["controller"]] = _metrics(r)
    return {case: {c: ctrls[c] for c in CONTROLLERS if c in ctrls} for case, ctrls in out.items()}


def summarise(results: list[dict], args) -> dict:
    dob = not args.no_dob
    out = _table([r for r in results if r["job"]["disturbance_observer"] == dob])
    other = [r for r in results if r["job"]["disturbance_observer"] != dob]
    if other:
        out["ablation"] = {"disturbance_observer": not dob, **_table(other)}
    out["details"] = {f"{r['job']['case']}/{r['job']['controller']}/dob={r['job']['disturbance_observer']}":
                      {k: r.get(k) for k in ("rmse_m", "rate_rmse_rad_s", "max_thrust_n", "realtime_factor",
                                             "degraded_steps", "crashed", "failed")}
                      for r in results}
    out["paper_table_iii"] = {v: {c: {"avg_m": a, "max_m": m} for c, (a, m) in d.items()}
                              for v, d in PAPER_TABLE_III.items()}
    loops = args.loops or (1 if args.quick else 2)
    out["config"] = {
        "trajectory": f"Gerono 8-figure 4 x 2 m, 1.5 m high, {loops} loop(s), 3 s ramps",
        "morph": "PeriodicMorph(period 4 s) L<->S; fast_morph: FastMorph(0.3 s transitions, 0.7 s holds) at "
                 f"{FAST_MORPH_SPEED_M_S} m/s",
        "mismatch": asdict(MISMATCH), "noise": "pos 1 mm, att 0.5 deg, vel 5 mm/s, rate 0.01 rad/s (1 sigma)",
        "noise_seed": NOISE_SEED, "control_period_s": 0.01, "plant_dt_s": 0.002, "motor_time_constant_s": 0.03,
        "thrust_max_n": THRUST_MAX_N, "disturbance_observer": dob,
        "disturbance_observer_note": "the same observer (onboard/control/nmpc/disturbance.py) for every "
                                     "controller: NMPC built in, PID/LQR through f_ext/tau_ext of their stage "
                                     "parameters",
        "settle_s": SETTLE_S,
        "error": "avg/max of |p - p_ref| over the figure (ramps included, after the settle hover), every 10 ms",
        "saturated_fraction": "fraction of control steps with at least one rotor command at 6.5 N",
    }
    return out


def run(args: argparse.Namespace) -> int:
    say = (lambda msg: print(msg, file=sys.stderr, flush=True))
    _ensure_solver(args, say)
    jobs = _jobs(args)
    results = _run_all(jobs, max(1, args.workers), show=not args.json)
    summary = summarise(results, args)
    out = args.out or results_dir() / "bench_tracking.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, summary)
    if not args.no_plot:
        _plots(results, out.parent, args)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    _print(summary)
    print(f"wrote {out}")
    return 0


def _print(summary: dict) -> None:
    rows = []
    for case, ctrls in summary.items():
        if case in ("ablation", "details", "paper_table_iii", "config"):
            continue
        for name, m in ctrls.items():
            paper = PAPER_TABLE_III.get(case, {}).get(name, (None, None))
            rows.append([case, name, m["avg_m"], paper[0], m["max_m"], paper[1], m["saturated_fraction"]])
    ablation = dict(summary.get("ablation", {}))
    suffix = " (dob)" if ablation.pop("disturbance_observer", False) else " (no dob)"
    for case, ctrls in ablation.items():
        for name, m in ctrls.items():
            rows.append([case, name + suffix, m["avg_m"], None, m["max_m"], None, m["saturated_fraction"]])
    print_table(["v_max", "controller", "avg_m", "paper_avg", "max_m", "paper_max", "saturated"], rows,
                title="bench tracking: 8-figure while morphing (sim vs paper Table III)")


# -------------------------------------------------------------------------------- plots
def _series(results, case, controller, dob=True):
    for r in results:
        j = r["job"]
        if (j["case"], j["controller"], j["disturbance_observer"]) == (case, controller, dob) and not r["failed"]:
            return r["series"]
    return None


def _plots(results: list[dict], folder: Path, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dob = not args.no_dob
    cases = sorted({r["job"]["case"] for r in results if r["job"]["case"] != "fast_morph"})
    colours = {"pid": "tab:red", "lqr": "tab:green", "nmpc": "tab:blue", "nmpc_morph_aware": "tab:purple"}

    # Fig. 5 style: 2D paths, reference vs each controller, one panel per speed.
    fig, axes = plt.subplots(1, len(cases), figsize=(5.2 * len(cases), 4.2), squeeze=False)
    for ax, case in zip(axes[0], cases):
        ref = None
        for c in CONTROLLERS:
            s = _series(results, case, c, dob)
            if s is None:
                continue
            ref = s["ref_pos"]
            ax.plot(s["pos"][:, 0], s["pos"][:, 1], lw=0.9, color=colours[c], label=c)
        if ref is not None:
            ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.0, label="reference")
        ax.set_title(f"v_max {case} m/s")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="upper left")
    fig.suptitle("8-figure while morphing L<->S: reference vs controllers (sim)")
    fig.tight_layout()
    fig.savefig(folder / "tracking_paths.png", dpi=110)
    plt.close(fig)

    case = cases[-1]
    # Fig. 7 style: ω_x reference vs actual, with the size over time.
    fig, axes = plt.subplots(len(CONTROLLERS), 1, figsize=(10, 2.2 * len(CONTROLLERS)), sharex=True)
    for ax, c in zip(axes, CONTROLLERS):
        s = _series(results, case, c, dob)
        if s is None:
            continue
        ax.plot(s["t"], s["ref_rate"][:, 0], "k--", lw=0.9, label="ω_x ref")
        ax.plot(s["t"], s["rate"][:, 0], color=colours[c], lw=0.8, label=f"ω_x {c}")
        ax.set_ylabel("ω_x [rad/s]")
        ax.grid(alpha=0.3)
        twin = ax.twinx()
        twin.plot(s["t"], s["size"], color="tab:orange", lw=0.8, alpha=0.7)
        twin.set_ylabel("size [m]", color="tab:orange")
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"roll-rate tracking as the inertia changes (v_max {case} m/s; size in orange)")
    fig.tight_layout()
    fig.savefig(folder / "tracking_rates.png", dpi=110)
    plt.close(fig)

    # Motor thrusts with the 6.5 N limit.
    fig, axes = plt.subplots(len(CONTROLLERS), 1, figsize=(10, 2.2 * len(CONTROLLERS)), sharex=True, sharey=True)
    for ax, c in zip(axes, CONTROLLERS):
        s = _series(results, case, c, dob)
        if s is None:
            continue
        for k in range(4):
            ax.plot(s["t"], s["thrust"][:, k], lw=0.7, label=f"t{k + 1}")
        ax.axhline(THRUST_MAX_N, color="k", ls="--", lw=1.0)
        ax.set_ylabel(f"{c}\nthrust [N]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=4, loc="lower right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"rotor thrust commands at v_max {case} m/s (dashed: 6.5 N limit)")
    fig.tight_layout()
    fig.savefig(folder / "tracking_thrusts.png", dpi=110)
    plt.close(fig)
