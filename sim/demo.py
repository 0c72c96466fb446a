"""``ringrotor-sim demo``: the quickstart demo.

``--mode inproc``: the model report, then a short closed-loop flight in-process (NMPC,
morph-aware): hover, morph L→S→L, the 8-figure at 1.5 m/s while morphing. Writes a plot under
results/. ``--mode hil`` (default once available) runs the full loopback HIL flight instead.
"""
from __future__ import annotations

import argparse
import logging
import sys

import numpy as np

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=("auto", "inproc", "hil"), default="auto",
                   help="hil: sim vehicle + onboard service + ground station on loopback; inproc: in-process")
    p.add_argument("--controller", choices=("nmpc", "pid", "lqr"), default="nmpc")
    p.add_argument("--no-plots", action="store_true")
    from sim.profile import add_profile_argument

    add_profile_argument(p)


def _model_report() -> None:
    from onboard.model import VehicleModel
    from onboard.model.allocation import wrench_to_thrusts

    model = VehicleModel.default()
    print("== Ring-Rotor vehicle model (component model calibrated to Table I)")
    print(f"{'size [m]':>9} {'mass [kg]':>10} {'Jxx':>8} {'Jyy':>8} {'Jzz':>8}  {'COG x,y [mm]':>14}  hover thrusts [N]")
    for size in (0.284, 0.349, 0.414):
        p = model.at(size)
        j = np.diag(p.inertia_kg_m2)
        h = wrench_to_thrusts(p.allocation, p.hover_thrust_n, np.zeros(3), p.thrust_min_n, p.thrust_max_n)
        print(f"{size:9.3f} {p.mass_kg:10.3f} {j[0]:8.4f} {j[1]:8.4f} {j[2]:8.4f}  "
              f"{p.cog_m[0] * 1e3:6.1f},{p.cog_m[1] * 1e3:6.1f}  {np.round(h.thrusts_n, 2)}")
    print("Table I: J(L) = (0.0380, 0.0459, 0.0823), J(S) = (0.0144, 0.0188, 0.0317), COG(L) = (-27, -9) mm\n")


def run_inproc(controller_name: str, plots: bool, profile_name: str = "realistic") -> int:
    from onboard.control.factory import make_controller
    from onboard.control.nmpc.stage_params import StageParamProvider
    from onboard.control.trajectories.figure8 import Figure8
    from onboard.control.trajectories.reference import ReferenceBuilder
    from onboard.control.trajectories.segments import Hold, Sequence
    from onboard.control.trajectories.size_profiles import PeriodicMorph
    from onboard.model import VehicleModel
    from sim.bench.common import progress, results_dir
    from sim.closed_loop import ClosedLoopConfig, run_closed_loop
    from sim.profile import load_profile

    profile = load_profile(profile_name)

    model = VehicleModel.default()
    centre = np.array([0.0, 0.0, 1.0])
    fig8 = Figure8(v_max_m_s=1.5, length_m=3.0, centre_xy_m=centre[:2], height_m=centre[2], ramp_s=2.0)
    traj = Sequence([Hold(centre, 4.0), fig8, Hold(centre, 1.0)])
    sizes = PeriodicMorph(period_s=4.0, start_s=0.0)
    builder = ReferenceBuilder(model, traj, sizes)
    provider = StageParamProvider(model, mode="morph_aware")
    print(f"== In-process closed loop: {controller_name}, hover + morph L->S->L, 8-figure at 1.5 m/s while morphing")
    ctrl = make_controller(controller_name, model, progress=lambda msg: print(f"   [solver] {msg}", file=sys.stderr))
    print(f"   plant profile: {profile.summary()}")
    cfg = ClosedLoopConfig(duration_s=traj.duration_s, profile=profile)
    with progress("flying", 1.0) as update:
        result = run_closed_loop(ctrl, lambda t, size: builder.build(t, size)[0], model, cfg,
                                 lambda t, ref, size: provider.stage_params(size, ref.size_m), progress=update)
    err = result.pos_error_m
    print(f"   flight time {result.t_s[-1]:.1f} s, real-time factor {result.realtime_factor:.1f}x, crashed: {result.crashed}")
    print(f"   position error: mean {err.mean() * 100:.2f} cm, max {err.max() * 100:.2f} cm")
    print(f"   size range flown: {result.size_m.min():.3f} .. {result.size_m.max():.3f} m")
    print(f"   controller step: median {np.median(result.step_ms):.2f} ms, p99 {np.percentile(result.step_ms, 99):.2f} ms")
    if plots:
        path = _plot(result, results_dir() / "demo_closed_loop.png")
        print(f"   plot: {path}")
    return 1 if result.crashed else 0


def _plot(result, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    ax[0].plot(result.ref_pos_enu_m[:, 0], result.ref_pos_enu_m[:, 1], "k--", lw=1, label="reference")
    ax[0].plot(result.pos_enu_m[:, 0], result.pos_enu_m[:, 1], lw=1.2, label="flown")
    ax[0].set(xlabel="x east [m]", ylabel="y north [m]", title="8-figure while morphing", aspect="equal")
    ax[0].legend()
    ax[1].plot(result.t_s, result.size_ref_m, "k--", lw=1, label="L_ref")
    ax[1].plot(result.t_s, result.size_m, lw=1.2, label="L")
    ax[1].set(xlabel="t [s]", ylabel="size [m]", title="size")
    ax[1].legend()
    for j in range(4):
        ax[2].plot(result.t_s, result.thrust_cmd_n[:, j], lw=0.8, label=f"t{j + 1}")
    ax[2].axhline(6.5, color="r", lw=0.8, ls=":")
    ax[2].set(xlabel="t [s]", ylabel="thrust [N]", title="rotor thrusts")
    ax[2].legend(ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(args) -> int:
    from sim.profile import load_profile

    print(f"== plant profile: {load_profile(args.profile).summary()} (--profile realistic|ideal)")
    _model_report()
    mode = args.mode
    if mode == "auto":
        try:
            import sim.hil_demo  # noqa: F401
            mode = "hil"
        except ImportError:
            mode = "inproc"
    if mode == "hil":
        from sim.hil_demo import run_hil_demo

        return run_hil_demo(args)
    return run_inproc(args.controller, not args.no_plots, args.profile)
