"""``ringrotor-sim bench table3``: the paper's Table III from the simulator's physics.

The 8-figure (Gerono lemniscate, :data:`FIG8_LENGTH_M` (2.4 m) × half that, 1.5 m high, one loop, ramps
in and out) at v_max 1.5 / 2.0 / 2.5 m/s while constantly morphing L ↔ S (cosine, 4 s period),
flown in the ``realistic`` profile by default (sim/profiles/realistic.toml: its own physics, the
truth drawn per seed, mocap/gyro sensing and ~33 ms from sensor to actuator), over ``--seeds``
seeds (truth draw + noise), by:

- ``pid``: Lee et al. 2010 with Table II's gains (the attitude gains scaled as in
  onboard/control/baselines/lee_pid.py), NO integral, no disturbance observer;
- ``lqr``: Faessler's body-rate LQR with Table II's weights, no observer;
- ``nmpc``: Table II's NMPC, the current parameters frozen over the horizon, no observer;
- ``best``: the project's best configuration, fixed in sim/bench/table3_best.toml (observer,
  morph-aware horizon, delay compensation); its free value is swept with ``--first-seed 100
  --best-config FILE`` and it is reported on seeds 0..N-1 like the others.

JSON: ``rows`` of {controller, v_max_m_s, avg_m {mean, sd}, max_m {mean, sd}, rms_m {mean, sd},
saturated_frac, peak_thrust_n}, plus ``paper`` (Table III) and ``profile``. Plots:
results/table3_{paths,error,thrusts}.png. ``tracking`` is an alias of this command.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import signal
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import msgspec
import numpy as np

from onboard.errors import ConfigError
from onboard.interface.missionfile import read_toml
from sim.bench.common import print_table, progress, results_dir, write_json
from sim.profile import add_profile_argument, load_profile

SPEEDS_M_S = (1.5, 2.0, 2.5)
CONTROLLERS = ("pid", "lqr", "nmpc", "best")
PAPER_CONTROLLERS = ("pid", "lqr", "nmpc")
THRUST_MAX_N = 6.5
# The figure-8 (2.4 x 1.2 m): the most-loaded rotor of the NMPC just reaches 6.5 N at 2.5 m/s in the
# realistic profile (docs/sim.md: the sweep of lengths).
FIG8_LENGTH_M = 2.4
SETTLE_S = 2.0          # hover at the start before the figure (observers converge, as in a real flight)
BEST_CONFIG = Path(__file__).with_name("table3_best.toml")
# Table III (real flights): average and max position error, m.
PAPER_TABLE_III = {
    1.5: {"pid": (0.0759, 0.1549), "lqr": (0.0665, 0.1365), "nmpc": (0.0561, 0.1297)},
    2.0: {"pid": (0.1131, 0.2361), "lqr": (0.0865, 0.1902), "nmpc": (0.0754, 0.1682)},
    2.5: {"pid": (0.1422, 0.3641), "lqr": (0.1214, 0.2902), "nmpc": (0.0963, 0.2103)},
}


class BestConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    schema_version: int = 1
    controller: str = "nmpc"
    disturbance_observer: bool = True
    horizon: str = "morph_aware"
    delay_compensation: bool = True
    actuation_delay_s: float = 0.030


def load_best(path: Path = BEST_CONFIG) -> BestConfig:
    try:
        return msgspec.convert(read_toml(path), BestConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{path}: {exc}") from None


@dataclass(frozen=True)
class Job:
    """One flight (picklable, for the worker processes)."""

    controller: str
    v_max_m_s: float
    seed: int
    profile: str
    loops: int
    cache_dir: str | None
    opt_flags: tuple[str, ...]
    length_m: float = FIG8_LENGTH_M
    best: tuple = ()             # BestConfig fields (controller "best"), or overrides when tuning
    keep_series: bool = False


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 per cell (default 10)")
    add_profile_argument(p)
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of tables")
    p.add_argument("--speeds", default=",".join(str(v) for v in SPEEDS_M_S),
                   help="comma-separated v_max values (default 1.5,2.0,2.5)")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma-separated subset of pid,lqr,nmpc,best")
    p.add_argument("--first-seed", type=int, default=0, help="seeds start here (best was chosen on 100-109)")
    p.add_argument("--loops", type=int, default=1, help="8-figure loops per flight (default 1)")
    p.add_argument("--length-m", type=float, default=FIG8_LENGTH_M, help=f"8-figure length (default {FIG8_LENGTH_M})")
    p.add_argument("--workers", type=int, default=2, help="parallel flights (spawned processes)")
    p.add_argument("--cache-dir", help="NMPC solver cache (default: the standard cache)")
    p.add_argument("--opt", default="-O3", help="gcc flags of the NMPC solver, e.g. --opt=-O1 (default -O3)")
    p.add_argument("--out", type=Path, default=None, help="JSON path (default results/bench_table3.json)")
    p.add_argument("--no-plot", action="store_true", help="skip the PNGs")
    p.add_argument("--best-config", type=Path, default=BEST_CONFIG,
                   help="the 'best' controller's config (default sim/bench/table3_best.toml)")
    # compatibility with `bench tracking` invocations
    p.add_argument("--quick", action="store_true", help="1.5 m/s only, 1 seed")


# ------------------------------------------------------------------ one flight (worker side)
def _build(job: Job):
    from onboard.control.nmpc import NmpcConfig, StageParamProvider
    from onboard.control.trajectories import Figure8, PeriodicMorph, ReferenceBuilder
    from onboard.model import VehicleModel
    from onboard.service.config import ControlSection
    from sim.plant import PlantConfig

    model = VehicleModel.default()
    best = BestConfig(**dict(job.best)) if job.controller == "best" else None
    dob = bool(best and best.disturbance_observer)
    cfg = NmpcConfig(cache_dir=job.cache_dir, opt_flags=job.opt_flags, disturbance_observer=dob)
    omega = job.v_max_m_s / np.hypot(job.length_m / 2, job.length_m / 2)
    traj = Figure8(v_max_m_s=job.v_max_m_s, length_m=job.length_m, height_m=1.5, loops=job.loops,
                   ramp_s=min(3.0, 0.9 * np.pi / omega))
    builder = ReferenceBuilder(model, traj, PeriodicMorph(period_s=4.0), cfg.horizon_steps, cfg.dt_s)
    plant_cfg = PlantConfig()
    mode = best.horizon if best else "frozen"
    servo = ControlSection()   # the controller's servo model (the service's defaults), never the plant's truth
    provider = StageParamProvider(model, cfg.horizon_steps, cfg.dt_s, mode, servo.servo_sigma_s,
                                  servo.servo_max_rate_m_s)
    if job.controller in ("nmpc", "best"):
        from onboard.control.nmpc.controller import NmpcController
        ctrl = NmpcController(cfg, model)
    else:
        from onboard.control.baselines import BodyRateLqrController, LeePidController
        ctrl = (LeePidController(model) if job.controller == "pid"
                else BodyRateLqrController(model, control_period_s=cfg.control_period_s))
    if best and best.delay_compensation:
        from onboard.control.delay import DelayCompensatedController, DelayCompensator
        ctrl = DelayCompensatedController(ctrl, DelayCompensator(model, actuation_delay_s=best.actuation_delay_s))
    return model, ctrl, builder, provider, plant_cfg, traj.duration_s


def fly(job: Job) -> dict:
    """Fly one job; metrics (and, if asked, the 10 ms time series the plots need)."""
    from sim.closed_loop import ClosedLoopConfig, run_closed_loop

    model, ctrl, builder, provider, plant_cfg, duration = _build(job)
    config = ClosedLoopConfig(duration_s=SETTLE_S + duration, plant=plant_cfg, profile=load_profile(job.profile),
                              seed=job.seed)
    out = {"job": asdict(job), "failed": None, "crashed": False}
    try:
        lg = run_closed_loop(ctrl, lambda t, size: builder.build(t - SETTLE_S, size)[0], model, config,
                             lambda t, ref, size: provider.stage_params(size, ref.size_m))
    except RuntimeError as exc:    # the controller FAILED: no fallback in the batch simulator
        return {**out, "failed": str(exc)}
    fig = lg.t_s >= SETTLE_S - 1e-9          # the metrics cover the figure only
    err = lg.pos_error_m[fig]
    if lg.crashed or err.size == 0 or not np.all(np.isfinite(err)) or err.max() > 2.0:
        return {**out, "crashed": True, "failed": f"diverged or crashed at t={lg.t_s[-1] - SETTLE_S:.2f} s"}
    sat = np.any(lg.thrust_cmd_n[fig] >= THRUST_MAX_N - 1e-3, axis=1)
    out.update(avg_m=float(err.mean()), max_m=float(err.max()), rms_m=float(np.sqrt(np.mean(err ** 2))),
               saturated_frac=float(sat.mean()), peak_thrust_n=float(lg.rotor_thrusts_n[fig].max()),
               peak_thrust_cmd_n=float(lg.thrust_cmd_n[fig].max()), realtime_factor=lg.realtime_factor)
    if job.keep_series:
        out["series"] = {"t": lg.t_s - SETTLE_S, "pos": lg.pos_enu_m, "ref_pos": lg.ref_pos_enu_m,
                         "err": lg.pos_error_m, "thrust": lg.rotor_thrusts_n, "thrust_cmd": lg.thrust_cmd_n,
                         "size": lg.size_m}
    return out


# ------------------------------------------------------------------------ orchestration
def _jobs(args, best: BestConfig) -> list[Job]:
    speeds = [float(v) for v in str(args.speeds).split(",") if v]
    controllers = [c for c in str(args.controllers).split(",") if c]
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise ConfigError(f"--controllers: unknown {bad} (known: {', '.join(CONTROLLERS)})")
    if any(v <= 0 for v in speeds) or not speeds:
        raise ConfigError("--speeds: give positive speeds, e.g. 1.5,2.0,2.5")
    n_seeds = 1 if args.quick else args.seeds
    if n_seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {n_seeds}")
    if args.quick:
        speeds = speeds[:1]
    seeds = range(args.first_seed, args.first_seed + n_seeds)
    common = dict(profile=args.profile, loops=args.loops, cache_dir=args.cache_dir,
                  opt_flags=tuple(args.opt.split()), length_m=args.length_m)
    best_fields = tuple(msgspec.structs.asdict(best).items())
    jobs = [Job(c, v, s, best=best_fields if c == "best" else (), keep_series=(s == seeds[0]), **common)
            for v in speeds for c in controllers for s in seeds]
    # NMPC flights first: they are the longest, so the pool ends evenly.
    return sorted(jobs, key=lambda j: j.controller not in ("nmpc", "best"))


def ensure_solver(cache_dir, opt: str, say) -> None:
    """Compile the solver once in this process, so the workers only load it."""
    from onboard.control.nmpc import NmpcConfig
    from onboard.control.nmpc.controller import NmpcController

    for dob in (False, True):
        NmpcController(NmpcConfig(cache_dir=cache_dir, opt_flags=tuple(opt.split()), disturbance_observer=dob),
                       progress=say)


def run_jobs(jobs: list, workers: int, show: bool, fn=None, label: str = "table3") -> list[dict]:
    fn = fn or fly
    out = []
    with progress(f"{label}: {len(jobs)} flights", total=len(jobs), enabled=show) as update:
        if workers <= 1:
            for job in jobs:
                out.append(fn(job))
                update(len(out), f"{label}: {len(out)}/{len(jobs)}")
        else:
            ctx = multiprocessing.get_context("spawn")
            # Workers ignore SIGINT: Ctrl-C reaches the parent, whose pool terminates them.
            with ctx.Pool(processes=workers, initializer=signal.signal,
                          initargs=(signal.SIGINT, signal.SIG_IGN)) as pool:
                for res in pool.imap_unordered(fn, jobs):
                    out.append(res)
                    update(len(out), f"{label}: {len(out)}/{len(jobs)}")
    return out


def _stat(values: list[float]) -> dict:
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"mean": None, "sd": None}
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if v.size > 1 else 0.0}


def summarise(results: list[dict], profile_summary: dict, args=None) -> dict:
    cells: dict = {}
    for r in results:
        j = r["job"]
        cells.setdefault((j["controller"], j["v_max_m_s"]), []).append(r)
    rows = []
    for (ctrl, v), rs in sorted(cells.items(), key=lambda kv: (kv[0][1], CONTROLLERS.index(kv[0][0]))):
        ok = [r for r in rs if not r["failed"]]
        rows.append({
            "controller": ctrl, "v_max_m_s": v,
            "avg_m": _stat([r["avg_m"] for r in ok]), "max_m": _stat([r["max_m"] for r in ok]),
            "rms_m": _stat([r["rms_m"] for r in ok]),
            "saturated_frac": float(np.mean([r["saturated_frac"] for r in ok])) if ok else None,
            "peak_thrust_n": float(max(r["peak_thrust_n"] for r in ok)) if ok else None,
            "seeds": sorted(r["job"]["seed"] for r in rs), "failed": len(rs) - len(ok),
            "failures": [f"seed {r['job']['seed']}: {r['failed']}" for r in rs if r["failed"]][:3],
        })
    paper = [{"controller": c, "v_max_m_s": v, "avg_m": a, "max_m": m}
             for v, d in PAPER_TABLE_III.items() for c, (a, m) in d.items()]
    out = {"rows": rows, "paper": paper, "profile": profile_summary, "goals": goals(rows)}
    if args is not None:
        out["config"] = {
            "trajectory": f"Gerono 8-figure {args.length_m} x {args.length_m / 2} m, 1.5 m high, {args.loops} loop(s)",
            "morph": "PeriodicMorph(period 4 s) L<->S, constantly", "settle_s": SETTLE_S,
            "seeds": f"{args.first_seed}..{args.first_seed + (1 if args.quick else args.seeds) - 1}",
            "best": msgspec.structs.asdict(load_best(args.best_config)),
            "error": "|p - p_ref| of the truth over the figure (ramps included), every 10 ms",
            "saturated_frac": "fraction of control steps with a rotor command at 6.5 N",
            "peak_thrust_n": "largest realised rotor thrust over the seeds",
        }
    return out


def goals(rows: list[dict]) -> dict:
    """The issue's goals, evaluated on these rows (None where a cell is missing)."""
    cell = {(r["controller"], r["v_max_m_s"]): r for r in rows if r["avg_m"]["mean"] is not None}
    speeds = sorted({v for _, v in cell})
    out = {}

    def avg(c, v):
        return cell[(c, v)]["avg_m"]["mean"] if (c, v) in cell else None

    if all(avg(c, v) is not None for c in PAPER_CONTROLLERS for v in speeds):
        out["ranking_pid_gt_lqr_gt_nmpc"] = all(avg("pid", v) > avg("lqr", v) > avg("nmpc", v) for v in speeds)
        within = {}
        for c in PAPER_CONTROLLERS:
            for v in speeds:
                if v in PAPER_TABLE_III:
                    pa, pm = PAPER_TABLE_III[v][c]
                    within[f"{c}@{v}"] = {"avg_ratio": avg(c, v) / pa,
                                          "max_ratio": cell[(c, v)]["max_m"]["mean"] / pm}
        out["ratio_to_paper"] = within
        out["within_35pct_of_paper"] = all(0.65 <= w["avg_ratio"] <= 1.35 and 0.65 <= w["max_ratio"] <= 1.35
                                           for w in within.values())
        prop = {}
        for c in PAPER_CONTROLLERS:
            k = [avg(c, v) / v for v in speeds]
            prop[c] = {"avg_per_v_s": k, "spread": (max(k) - min(k)) / float(np.mean(k))}
        out["avg_over_v"] = prop
        out["avg_over_v_within_20pct"] = all(max(p["avg_per_v_s"]) <= 1.2 * min(p["avg_per_v_s"]) for p in prop.values())
    if all(avg("best", v) is not None for v in speeds):
        out["best_at_most_half_paper_nmpc"] = all(avg("best", v) <= 0.5 * PAPER_TABLE_III[v]["nmpc"][0]
                                                  for v in speeds if v in PAPER_TABLE_III)
    return out


def run(args: argparse.Namespace) -> int:
    say = (lambda msg: print(msg, file=sys.stderr, flush=True))
    profile = load_profile(args.profile)
    best = load_best(args.best_config)
    jobs = _jobs(args, best)
    if not args.json:
        print(f"bench table3: plant profile {profile.summary()}, {len(jobs)} flights", flush=True)
    if any(j.controller in ("nmpc", "best") for j in jobs):
        ensure_solver(args.cache_dir, args.opt, say)
    results = run_jobs(jobs, max(1, args.workers), show=not args.json)
    summary = summarise(results, profile.summary(), args)
    out = args.out or results_dir() / "bench_table3.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, summary)
    if not args.no_plot:
        plots(results, out.parent)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print_summary(summary)
    print(f"wrote {out}")
    return 0


def print_summary(summary: dict) -> None:
    rows = []
    for r in summary["rows"]:
        paper = PAPER_TABLE_III.get(r["v_max_m_s"], {}).get(r["controller"], (None, None))
        a, m = r["avg_m"], r["max_m"]
        fmt = (lambda s: "-" if s["mean"] is None else f"{s['mean']:.4f}±{s['sd']:.4f}")
        rows.append([r["v_max_m_s"], r["controller"], fmt(a), paper[0], fmt(m), paper[1], r["saturated_frac"],
                     r["peak_thrust_n"], r["failed"]])
    print_table(["v_max", "controller", "avg_m", "paper_avg", "max_m", "paper_max", "saturated", "peak_N",
                 "failed"], rows, title=f"bench table3 ({summary['profile']['name']} profile): sim vs paper Table III")
    print("goals:", json.dumps({k: v for k, v in summary["goals"].items() if isinstance(v, bool)}))


# -------------------------------------------------------------------------------- plots
COLOURS = {"pid": "tab:red", "lqr": "tab:green", "nmpc": "tab:blue", "best": "tab:purple"}


def _series(results, controller, v):
    for r in results:
        j = r["job"]
        if (j["controller"], j["v_max_m_s"]) == (controller, v) and not r["failed"] and "series" in r:
            return r["series"]
    return None


def plots(results: list[dict], folder: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    speeds = sorted({r["job"]["v_max_m_s"] for r in results})
    controllers = [c for c in CONTROLLERS if any(r["job"]["controller"] == c for r in results)]
    # Fig. 5-style: paths over the reference, one panel per speed.
    fig, axes = plt.subplots(1, len(speeds), figsize=(5.2 * len(speeds), 4.0), squeeze=False)
    for ax, v in zip(axes[0], speeds):
        ref = None
        for c in controllers:
            s = _series(results, c, v)
            if s is None:
                continue
            ref = s["ref_pos"]
            ax.plot(s["pos"][:, 0], s["pos"][:, 1], lw=0.9, color=COLOURS[c], label=c)
        if ref is not None:
            ax.plot(ref[:, 0], ref[:, 1], "k--", lw=1.0, label="reference")
        ax.set(title=f"v_max {v} m/s", xlabel="x [m]", ylabel="y [m]", aspect="equal")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8, loc="upper left")
    fig.suptitle("8-figure while morphing L<->S (first seed): reference vs controllers")
    fig.tight_layout()
    fig.savefig(folder / "table3_paths.png", dpi=110)
    plt.close(fig)

    v = speeds[-1]
    # Error against time, with the size.
    fig, ax = plt.subplots(figsize=(10, 3.6))
    size = None
    for c in controllers:
        s = _series(results, c, v)
        if s is None:
            continue
        ax.plot(s["t"], s["err"], color=COLOURS[c], lw=0.9, label=c)
        size = s
    ax.set(xlabel="t [s] (figure starts at 0)", ylabel="|p - p_ref| [m]", title=f"position error at v_max {v} m/s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    if size is not None:
        twin = ax.twinx()
        twin.plot(size["t"], size["size"], color="tab:orange", lw=0.8, alpha=0.7)
        twin.set_ylabel("size [m]", color="tab:orange")
    fig.tight_layout()
    fig.savefig(folder / "table3_error.png", dpi=110)
    plt.close(fig)

    # Motor thrusts with the 6.5 N line (Fig. 8 style).
    fig, axes = plt.subplots(len(controllers), 1, figsize=(10, 2.2 * len(controllers)), sharex=True, sharey=True,
                             squeeze=False)
    for ax, c in zip(axes[:, 0], controllers):
        s = _series(results, c, v)
        if s is None:
            continue
        for k in range(4):
            ax.plot(s["t"], s["thrust"][:, k], lw=0.7, label=f"motor {k + 1}")
        ax.axhline(THRUST_MAX_N, color="k", ls="--", lw=1.0)
        ax.set_ylabel(f"{c}\nthrust [N]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=4, loc="lower right")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"realised rotor thrusts at v_max {v} m/s (dashed: 6.5 N)")
    fig.tight_layout()
    fig.savefig(folder / "table3_thrusts.png", dpi=110)
    plt.close(fig)
