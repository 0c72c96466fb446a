"""The HIL demo: the paper's three experiments, each a mission sent by the ground station over
Zenoh to the onboard service, which flies the simulated vehicle over MAVLink and drives the
servo board (the real firmware under simavr where installed) over a pty.

1. cross the 0.40 m horizontal gap; 2. pass the 0.40 x 0.40 m hole vertically;
3. grasp the express box, carry it, release it in the unloading area.
"""
from __future__ import annotations

import json
import logging
import shlex
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

# (key, title, mission file, world file, where the vehicle stands at the start, ENU m)
EXPERIMENTS = (
    ("gap", "horizontal gap 0.40 m", "missions/gap_horizontal.toml", "sim/worlds/gap_horizontal.toml",
     (-2.0, 0.0, 0.0)),
    ("hole", "vertical hole 0.40 x 0.40 m", "missions/hole_vertical.toml", "sim/worlds/hole_vertical.toml",
     (0.0, 0.0, 0.0)),
    ("grasp", "grasp, carry, release the express box", "missions/grasp_transport.toml",
     "sim/worlds/grasp_transport.toml", (0.0, 0.0, 0.0)),
    ("grasp_unknown", "the same with the box's mass unknown (estimated in flight)",
     "missions/grasp_unknown_mass.toml", "sim/worlds/grasp_transport.toml", (0.0, 0.0, 0.0)),
)
BOX_TRUE_MASS_KG = 0.20   # the sim world's express box (onboard/interface/objects.toml)


def view_command(log_path) -> str:
    """The command that serves a recorded flight to Foxglove (docs/flightlog.md); the demo prints
    it for each of its logs."""
    return f"ringrotor-gs view --log {shlex.quote(str(log_path))}"


def thrust_levels(log_path: Path) -> dict:
    """Mean total thrust in hover before capture, while carrying, and after the release."""
    from onboard.service.flightlog import read_flight_log

    flog = read_flight_log(log_path)
    t = flog["/thrusts"].t_s
    total = flog["/thrusts"].array("thrusts_n").sum(axis=1)
    pay = flog["/payload"]
    attached = np.array([bool(m.get("attached")) for m in pay.messages])
    if not attached.any():
        return {}
    t_on = pay.t_s[np.argmax(attached)]
    t_off = pay.t_s[len(attached) - 1 - np.argmax(attached[::-1])]

    def mean(a, b):
        sel = (t > a) & (t < b)
        return float(np.mean(total[sel])) if sel.any() else None

    est = pay.array("mass_estimate_kg")
    carrying = (pay.t_s > t_on + 3.0) & (pay.t_s < t_off - 1.0)
    model_kg = pay.array("mass_kg")[carrying]
    return {"before_n": mean(t_on - 1.5, t_on - 0.2), "carrying_n": mean(t_on + 1.5, t_off - 1.0),
            "after_n": mean(t_off + 1.5, t_off + 3.0),
            # the payload mass the controller flew with while carrying (known, or the adopted estimate)
            "payload_model_kg": float(np.median(model_kg)) if model_kg.size else None,
            "payload_estimate_kg": float(est[np.isfinite(est)][-1]) if np.isfinite(est).any() else None}


def run_experiment(key: str, mission: str, world: str, start_enu_m, workdir: Path, plots: bool,
                   servo_board: str = "auto", profile: str = "realistic") -> dict:
    from sim.hil import HilRig, RigConfig

    t0 = time.monotonic()
    sim = {"sim": {"initial_pos_enu_m": list(start_enu_m), "profile": profile}}
    # estimate "ev": the sim autopilot knows its position only from the service's mocap ODOMETRY
    with HilRig(RigConfig(workdir=workdir / key, world=world, sim=sim, servo_board=servo_board,
                          estimate="ev")) as rig:
        proc = rig.gs("mission", "run", rig.cfg.vehicle_id, mission, "--timeout-s", "5")
        sim = rig.sim_status()
        rig.stop_service()
        logs = rig.flight_logs()
    speed, slowest = rig.truth().sim_speed()
    if logs:
        from sim.world_scene import add_world_to_log

        add_world_to_log(logs[-1], world)   # the sim's walls and objects in the log's 3D scene
    world_status = sim.get("world", {})
    result = {"experiment": key, "exit_code": proc.returncode, "ok": proc.returncode == 0 and not sim.get("crashed")
              and not world_status.get("collisions"), "crashed": sim.get("crashed"),
              "collisions": world_status.get("collisions"), "min_clearance_m": world_status.get("min_clearance_m"),
              "objects": world_status.get("objects"), "wall_s": time.monotonic() - t0,
              "servo_board": sim.get("servo_board"), "sim_speed": speed, "sim_speed_slowest_1s": slowest,
              "log": str(logs[-1]) if logs else None, "gs_output": proc.stdout[-2000:] + proc.stderr[-1000:]}
    if key.startswith("grasp") and logs:
        result["thrusts"] = thrust_levels(logs[-1])
    if plots and logs:
        from groundstation.commands.logplot import plot_all
        from onboard.service.flightlog import read_flight_log

        result["plots"] = [str(p) for p in plot_all(read_flight_log(logs[-1]), workdir / key / "plots")]
    return result


def run_builtin_sequence(workdir: Path, plots: bool, profile: str = "realistic") -> dict:
    """The onboard service's built-in flight: take off, morph L->S->L, 8-figure at 1.5 m/s, land."""
    from onboard.service.flightlog import read_flight_log
    from sim.hil import HilRig, RigConfig

    t0 = time.monotonic()
    with HilRig(RigConfig(workdir=workdir / "builtin", zenoh=False, autostart="builtin", exit_when_done=True,
                          duration_s=150, estimate="ev", sim={"sim": {"profile": profile}})) as rig:
        rc = rig.service.wait(180)
        sim = rig.sim_status()
        logs = rig.flight_logs()
    from sim.truth_log import tracking_error_m

    truth = rig.truth()   # complete: the sim closed it
    flog = read_flight_log(logs[-1])
    flying = np.array([m.get("phase") == "flying" for m in flog["/commands"].messages])
    # the sim's true position against the service's reference (not the service's estimate)
    err = tracking_error_m(truth, flog["/reference"].t_s, flog["/reference"].array("pos_enu_m"))
    err = err[flying[: len(err)]]
    err = err[np.isfinite(err)]
    speed, slowest = truth.sim_speed()
    result = {"experiment": "builtin", "exit_code": rc, "ok": rc == 0 and not sim.get("crashed"),
              "crashed": sim.get("crashed"), "wall_s": time.monotonic() - t0, "log": str(logs[-1]),
              "servo_board": sim.get("servo_board"), "sim_speed": speed, "sim_speed_slowest_1s": slowest,
              "tracking_error_mean_m": float(err.mean()), "tracking_error_max_m": float(err.max()),
              "gs_output": ""}
    if plots:
        from groundstation.commands.logplot import plot_all

        result["plots"] = [str(p) for p in plot_all(flog, workdir / "builtin" / "plots")]
    return result


def run_hil_demo(args) -> int:
    from sim.bench.common import results_dir

    workdir = results_dir("demo")
    print("== HIL demo: sim vehicle + onboard service + ground station on 127.0.0.1", flush=True)
    profile = getattr(args, "profile", "realistic")
    print(f"   plant profile: {profile}", flush=True)
    results = []
    print("-- the built-in flight: take off, morph L->S->L, 8-figure at 1.5 m/s, land", flush=True)
    res = run_builtin_sequence(workdir, not args.no_plots, profile)
    results.append(res)
    print(f"   {'OK ' if res['ok'] else 'FAILED'} in {res['wall_s']:.0f} s, servo board {res['servo_board']}, "
          f"{sim_speed_note(res)}tracking error mean "
          f"{res['tracking_error_mean_m'] * 100:.1f} cm, max {res['tracking_error_max_m'] * 100:.1f} cm; "
          f"log {res['log']}", flush=True)
    for key, title, mission, world, start in EXPERIMENTS:
        print(f"-- {title}: ringrotor-gs mission run rr1 {mission}", flush=True)
        res = run_experiment(key, mission, world, start, workdir, not args.no_plots, profile=profile)
        results.append(res)
        line = f"   {'OK ' if res['ok'] else 'FAILED'} in {res['wall_s']:.0f} s, servo board {res['servo_board']}"
        if sim_speed_note(res):
            line += ", " + sim_speed_note(res).removesuffix(", ")
        if res.get("min_clearance_m"):
            line += f", smallest clearance {_fmt_clearance(res['min_clearance_m'])}"
        if res.get("thrusts"):
            th = res["thrusts"]
            line += (f", total thrust {th['before_n']:.2f} N before the grasp, {th['carrying_n']:.2f} N carrying "
                     f"the box, {th['after_n']:.2f} N after the release")
            if key == "grasp_unknown" and th.get("payload_model_kg") is not None:
                err = th["payload_model_kg"] - BOX_TRUE_MASS_KG
                line += (f"; payload estimate {th['payload_model_kg']:.3f} kg (true {BOX_TRUE_MASS_KG:.3f}, "
                         f"error {err * 1000:+.0f} g, {err / BOX_TRUE_MASS_KG:+.1%})")
        if res.get("collisions"):
            line += f", {res['collisions']} collision steps"
        print(line, flush=True)
        if not res["ok"]:
            print(res["gs_output"], file=sys.stderr)
    boards = sorted({str(r.get("servo_board")) for r in results})
    out = workdir / "demo_summary.json"
    out.write_text(json.dumps({"profile": profile, "results": results}, indent=1, default=str))
    print(f"servo board that ran: {', '.join(boards)}"
          + ("" if boards == ["simavr"] else " (not the real firmware under simavr: build it with "
             "`make -C firmware_servo host` where libsimavr-dev is installed)"))
    print(f"plant profile: {profile}")
    print(f"summary: {out}; flight logs and plots under {workdir}")
    logs = [(r["experiment"], r["log"]) for r in results if r.get("log")]
    if logs:
        print("see a flight in Foxglove (layout docs/foxglove_layout.json, docs/flightlog.md): run one of these, "
              "then open the connection ws://127.0.0.1:8765")
        for key, path in logs:
            print(f"   {key}: {view_command(path)}")
    return 0 if all(r["ok"] for r in results) else 1


SLOW_SIM_FRAC = 0.9   # below this fraction of real time a HIL flight is not the flight it would be


def sim_speed_note(res: dict) -> str:
    """'sim at 43 % of real time (slowest 1 s 12 %): ...' for a result, ', '-terminated."""
    speed, slowest = res.get("sim_speed"), res.get("sim_speed_slowest_1s")
    if speed is None or not np.isfinite(speed):
        return ""
    note = f"sim at {speed:.0%} of real time (slowest 1 s {slowest:.0%})"
    if speed < SLOW_SIM_FRAC:
        note += (": NOT A VALID HIL FLIGHT, the world ran in slow motion against the service's and the "
                 "servo board's clocks (a loaded host without real-time scheduling)")
    return note + ", "


def _fmt_clearance(value) -> str:
    if isinstance(value, dict):
        return ", ".join(f"{k} {v * 1000:.1f} mm" for k, v in value.items() if v is not None)
    return f"{value * 1000:.1f} mm"
