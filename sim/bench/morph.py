"""``ringrotor-sim bench morph``: where predicting the morph must matter.

The vehicle leaves the 0.40 m slot at S size at 2.5 m/s (the crossing point of the table3
8-figure, 2.4 × 1.2 m, the plane at x = 0) and the servo expands the ring to L at full speed
while the vehicle turns into the lobe (tight turn, the loaded rotor near 6.5 N), timed so the
turn's peak angular acceleration falls mid-expansion: the 8's turn peaks 1.5 s after the
crossing, so the expansion starts later than the issue's 0.2 s after the plane (never earlier):
0.7 s at 0.08 m/s, 1.3 s at 0.40 m/s (``expansion_after_plane_s`` in the rows). Servo speeds:
the DS3230's 0.08 m/s and 0.40 m/s (the paper's "faster servo").

Two horizons of the same NMPC (Table II weights, disturbance observer, delay compensation: the
best configuration of bench table3 apart from the horizon):
- ``frozen``: the measured size held over the horizon, and the feed-forward (reference thrusts
  and rates) computed from that frozen size too, so the comparison is fair;
- ``aware``: the sizes predicted by the servo model along the horizon (stage parameters and
  feed-forward).

Per row: peak and average position error during the morph (expansion start to 0.5 s after it
ends), saturated control steps there, and the horizon's prediction error: predicted position
(the NMPC's last solution) against the realised one at +0.25, +0.5, +1.0 s, averaged over the
steps of the morph window. Realistic profile, seed 0 (``--seeds N``: mean over seeds 0..N-1).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sim.bench.common import print_table, results_dir, write_json
from sim.bench.table3 import FIG8_LENGTH_M, SETTLE_S, THRUST_MAX_N, ensure_solver, load_best, run_jobs
from sim.profile import add_profile_argument, load_profile

SERVO_SPEEDS_M_S = (0.08, 0.40)
HORIZONS = ("frozen", "aware")
V_MAX_M_S = 2.5
EXPAND_AFTER_PLANE_S = 0.2
PRED_HORIZONS_S = ("0.25", "0.5", "1.0")
SERVO_SIGMA_S = 0.02        # first-order servo with a short time constant: the rate limit governs (full speed)


@dataclass(frozen=True)
class Job:
    servo_speed_m_s: float
    horizon: str
    seed: int
    profile: str
    cache_dir: str | None
    opt_flags: tuple[str, ...]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    add_profile_argument(p)
    p.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 (default 1)")
    p.add_argument("--workers", type=int, default=2, help="parallel flights (spawned processes)")
    p.add_argument("--cache-dir", help="NMPC solver cache (default: the standard cache)")
    p.add_argument("--opt", default="-O3", help="gcc flags of the NMPC solver (default -O3)")
    p.add_argument("--out", type=Path, default=None, help="JSON path (default results/bench_morph.json)")


class _Sizes:
    """A size profile the builder samples: frozen (the measured size everywhere) or the servo
    model's prediction from the measured size toward the plan."""

    def __init__(self, plan, provider, frozen: bool):
        self.plan, self.provider, self.frozen = plan, provider, frozen
        self.size_now_m = None

    def sample(self, times):
        times = np.atleast_1d(np.asarray(times, dtype=float))
        if self.size_now_m is None:
            return self.plan.sample(times)
        if self.frozen:
            return np.full(times.shape, self.size_now_m)
        return self.provider.predict_sizes(self.size_now_m, self.plan.sample(times))


class _Plan:
    """S until the expansion starts, then L (the servo moves at its full speed)."""

    def __init__(self, t_expand_s: float, size_s: float, size_l: float):
        self.t_expand_s, self.size_s, self.size_l = t_expand_s, size_s, size_l

    def sample(self, times):
        times = np.atleast_1d(np.asarray(times, dtype=float))
        return np.where(times < self.t_expand_s, self.size_s, self.size_l)


class _Recorder:
    """The controller, with its predicted positions recorded at every step."""

    def __init__(self, inner):
        self.inner, self.name = inner, inner.name
        self.predictions: list[tuple[float, np.ndarray]] = []

    def reset(self):
        self.inner.reset()

    def step(self, t_s, state, ref, params):
        out = self.inner.step(t_s, state, ref, params)
        x_pred, _ = self.inner.solution
        self.predictions.append((t_s, np.asarray(x_pred)[:, 0:3].copy()))
        return out


def fly(job: Job) -> dict:
    from onboard.control.delay import DelayCompensatedController, DelayCompensator
    from onboard.control.nmpc import NmpcConfig, StageParamProvider
    from onboard.control.nmpc.controller import NmpcController
    from onboard.control.trajectories import Figure8, ReferenceBuilder
    from onboard.model import VehicleModel
    from sim.closed_loop import ClosedLoopConfig, run_closed_loop
    from sim.plant import PlantConfig

    model = VehicleModel.default()
    best = load_best()
    cfg = NmpcConfig(cache_dir=job.cache_dir, opt_flags=job.opt_flags, disturbance_observer=True)
    omega = V_MAX_M_S / np.hypot(FIG8_LENGTH_M / 2, FIG8_LENGTH_M / 2)
    traj = Figure8(v_max_m_s=V_MAX_M_S, length_m=FIG8_LENGTH_M, height_m=1.5, loops=1,
                   ramp_s=min(3.0, 0.9 * np.pi / omega))
    # the plane: the 8's crossing at phase π (moving -x at v_max), then the lobe's tight turn
    t_plane = traj.ramp_s + (np.pi - traj.ramp_phase_rad) / traj.omega_rad_s
    expand_s = (model.size_max_m - model.size_min_m) / job.servo_speed_m_s
    # the turn's peak angular acceleration (reference body rates, at S) falls mid-expansion; the
    # expansion never starts earlier than 0.2 s after the plane
    from onboard.control.trajectories import ConstantSize
    probe = ReferenceBuilder(model, traj, ConstantSize(model.size_min_m), 1, 0.01)
    tt = np.arange(t_plane, t_plane + 2.0, 0.01)
    rates = np.array([probe.build(t)[0].rate_flu_rad_s[0] for t in tt])
    t_peak = float(tt[np.argmax(np.linalg.norm(np.gradient(rates, tt, axis=0), axis=1))])
    t_expand = max(t_plane + EXPAND_AFTER_PLANE_S, t_peak - expand_s / 2)
    plan = _Plan(t_expand, model.size_min_m, model.size_max_m)
    provider = StageParamProvider(model, cfg.horizon_steps, cfg.dt_s, "frozen" if job.horizon == "frozen" else
                                  "morph_aware", SERVO_SIGMA_S, job.servo_speed_m_s)
    sizes = _Sizes(plan, provider, frozen=job.horizon == "frozen")
    builder = ReferenceBuilder(model, traj, sizes, cfg.horizon_steps, cfg.dt_s)

    def reference(t, size_m):
        tt = t - SETTLE_S
        sizes.size_now_m = size_m
        ref, _ = builder.build(tt, size_m)
        planned = plan.sample(tt + np.arange(cfg.horizon_steps + 1) * cfg.dt_s)
        return dataclasses.replace(ref, size_m=planned)    # the plant's servo follows the plan

    inner = NmpcController(cfg, model)
    ctrl = _Recorder(DelayCompensatedController(inner, DelayCompensator(model, actuation_delay_s=best.actuation_delay_s)))
    plant_cfg = PlantConfig(servo_sigma_s=SERVO_SIGMA_S, servo_max_rate_m_s=job.servo_speed_m_s)
    duration = SETTLE_S + min(traj.duration_s, t_expand + expand_s + 1.5)
    config = ClosedLoopConfig(duration_s=duration, plant=plant_cfg, profile=load_profile(job.profile), seed=job.seed,
                              initial_size_m=model.size_min_m)
    lg = run_closed_loop(ctrl, reference, model, config, lambda t, ref, size: provider.stage_params(size, ref.size_m))
    t = lg.t_s - SETTLE_S
    win = (t >= t_expand) & (t <= t_expand + expand_s + 0.5)
    err = lg.pos_error_m
    sat = np.any(lg.thrust_cmd_n >= THRUST_MAX_N - 1e-3, axis=1)
    pred = {}
    index = {round(tk, 6): i for i, tk in enumerate(lg.t_s)}
    for key in PRED_HORIZONS_S:
        k = int(round(float(key) / cfg.dt_s))
        errs = []
        for tk, p in ctrl.predictions:
            if not (t_expand <= tk - SETTLE_S <= t_expand + expand_s + 0.5):
                continue
            j = index.get(round(tk + k * cfg.dt_s, 6))
            if j is not None:
                errs.append(float(np.linalg.norm(p[k] - lg.pos_enu_m[j])))
        pred[key] = float(np.mean(errs)) if errs else None
    return {"job": asdict(job), "crashed": bool(lg.crashed), "peak_err_m": float(err[win].max()),
            "avg_err_m": float(err[win].mean()), "saturated_steps": int(sat[win].sum()),
            "prediction_err_m": pred, "peak_thrust_n": float(lg.rotor_thrusts_n[win].max()),
            "expansion_s": expand_s, "expansion_after_plane_s": t_expand - t_plane,
            "peak_ang_acc_minus_mid_expansion_s": t_peak - (t_expand + expand_s / 2)}


def summarise(results: list[dict], profile_summary: dict) -> dict:
    rows = []
    for v in SERVO_SPEEDS_M_S:
        for h in HORIZONS:
            rs = [r for r in results if r["job"]["servo_speed_m_s"] == v and r["job"]["horizon"] == h]
            if not rs:
                continue
            mean = lambda k: float(np.mean([r[k] for r in rs]))  # noqa: E731
            rows.append({"servo_speed_m_s": v, "horizon": h, "peak_err_m": mean("peak_err_m"),
                         "avg_err_m": mean("avg_err_m"), "saturated_steps": int(sum(r["saturated_steps"] for r in rs)),
                         "prediction_err_m": {k: float(np.mean([r["prediction_err_m"][k] for r in rs
                                                                if r["prediction_err_m"][k] is not None]))
                                              for k in PRED_HORIZONS_S},
                         "peak_thrust_n": max(r["peak_thrust_n"] for r in rs), "expansion_s": rs[0]["expansion_s"],
                         "expansion_after_plane_s": rs[0]["expansion_after_plane_s"],
                         "peak_ang_acc_minus_mid_expansion_s": rs[0]["peak_ang_acc_minus_mid_expansion_s"],
                         "seeds": sorted(r["job"]["seed"] for r in rs), "crashed": sum(r["crashed"] for r in rs)})
    goal = None
    by = {(r["servo_speed_m_s"], r["horizon"]): r for r in rows}
    if (0.40, "frozen") in by and (0.40, "aware") in by:
        f, a = by[(0.40, "frozen")]["peak_err_m"], by[(0.40, "aware")]["peak_err_m"]
        goal = {"aware_peak_reduction_at_0_4": 1.0 - a / f, "met": a <= 0.85 * f}
    return {"rows": rows, "profile": profile_summary, "goal_aware_15pct_lower_peak": goal,
            "config": {"v_max_m_s": V_MAX_M_S, "figure8_m": [FIG8_LENGTH_M, FIG8_LENGTH_M / 2],
                       "expand_after_plane_s": EXPAND_AFTER_PLANE_S, "controller": "nmpc + observer + delay compensation",
                       "window": "expansion start .. 0.5 s after it ends"}}


def run(args) -> int:
    say = (lambda msg: print(msg, file=sys.stderr, flush=True))
    profile = load_profile(args.profile)
    if args.seeds < 1:
        print("ringrotor-sim bench morph: --seeds must be >= 1", file=sys.stderr)
        return 2
    ensure_solver(args.cache_dir, args.opt, say)
    jobs = [Job(v, h, s, args.profile, args.cache_dir, tuple(args.opt.split()))
            for v in SERVO_SPEEDS_M_S for h in HORIZONS for s in range(args.seeds)]
    results = run_jobs(jobs, max(1, args.workers), show=not args.json, fn=fly, label="morph")
    summary = summarise(results, profile.summary())
    out = args.out or results_dir() / "bench_morph.json"
    write_json(out, summary)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print_table(["servo_m_s", "horizon", "peak_err_m", "avg_err_m", "sat_steps", "pred_0.25", "pred_0.5", "pred_1.0",
                 "peak_N"],
                [[r["servo_speed_m_s"], r["horizon"], r["peak_err_m"], r["avg_err_m"], r["saturated_steps"],
                  r["prediction_err_m"]["0.25"], r["prediction_err_m"]["0.5"], r["prediction_err_m"]["1.0"],
                  r["peak_thrust_n"]] for r in summary["rows"]],
                title=f"bench morph ({summary['profile']['name']} profile): expand S->L after the slot, in the turn")
    print("goal (aware >= 15 % lower peak error at 0.4 m/s):", summary["goal_aware_15pct_lower_peak"])
    print(f"wrote {out}")
    return 0
