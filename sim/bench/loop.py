"""``ringrotor-sim bench loop``: the onboard control loop alone, in real time, in this process.

A stand-in for the MAVLink link publishes a hover state estimate every 10 ms from its own thread
(as the link's reader thread does, at an arbitrary phase); the loop runs through the real port
adapter (onboard/mavlink/port.py) with the real NMPC, fallback, stage parameters and mission
executor, its phase held at FLYING (armed, offboard, no mission: a hover reference). No sim, no
servo board, no Zenoh: what is measured is the loop itself — state receive → command sent,
step time, deadline misses (command > 5 ms after its state, or none within 15 ms), predicted
steps — free of the sim's own lateness. ``--pin CPU`` runs it on one core (as the service
runs on the Jetson), ``--fifo PRIORITY`` with SCHED_FIFO where permitted (both reported).

The step is also broken down into its parts (``parts_ms``: the mission reference with the
reference build, the stage parameters, the controller's preparation with the QP build after the
command, its feedback with the state prediction and the QP solve once the state is in), each
timed around the call on the loop's own objects; what the step spends elsewhere (sending,
logging hand-off, supervision) is the rest.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import threading
import time

import numpy as np

from sim.bench.common import distribution, print_table, results_dir, write_json
from sim.bench.hil import positive_float


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration-s", type=positive_float, default=30.0, help="how long to run (default 30 s)")
    p.add_argument("--controller", choices=("nmpc", "lqr", "pid"), default="nmpc")
    p.add_argument("--pin", type=int, default=None, metavar="CPU", help="run on this CPU only")
    p.add_argument("--fifo", type=int, default=None, metavar="PRIORITY",
                   help="SCHED_FIFO with this priority (1-99) where permitted")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.add_argument("--reference-math", action="store_true",
                   help="instead of the loop: time each fast form of the per-step reference math against "
                        "its numpy reference form on 21 rows (thread CPU time, alternated rounds)")


class _Status:
    def __init__(self):
        from onboard.mavlink.px4 import FlightMode, LandedState

        self.armed, self.mode, self.landed_state = True, FlightMode.OFFBOARD, LandedState.IN_AIR
        self.battery_remaining, self.battery_voltage_v = 1.0, 16.0
        self.system_status, self.critical_texts = 4, ()


class PartTimes:
    """Wall time of each call of some methods of the loop's objects (wrapped in place, per object)."""

    def __init__(self):
        self.ms: dict[str, list[float]] = {}

    def wrap(self, name: str, obj, method: str) -> None:
        inner = getattr(obj, method)
        samples = self.ms.setdefault(name, [])
        clock = time.perf_counter

        def timed(*args, **kwargs):
            t0 = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                samples.append((clock() - t0) * 1e3)

        setattr(obj, method, timed)


class HoverLink:
    """What AutopilotPortAdapter reads of a MavlinkLink: a hover state every ``period_s``."""

    def __init__(self, period_s: float = 0.01, status=None, pos_enu_m=(0.0, 0.0, 1.0)):
        self.period_s = period_s
        self.status = status if status is not None else _Status()
        self.pos_enu_m = np.asarray(pos_enu_m, dtype=float)
        self.sent = 0
        self.stamps: list[float] = []       # when each state was published (host monotonic clock)
        self._listeners: list = []
        self._estimate = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hover-link", daemon=True)

    def add_state_listener(self, callback) -> None:
        self._listeners.append(callback)

    def state_estimate(self):
        return self._estimate

    def autopilot_status(self):
        return self.status

    def send_motor_commands(self, command) -> None:
        self.sent += 1

    def send_rate_setpoint(self, rate, thrust) -> None:
        self.sent += 1

    def start(self) -> "HoverLink":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)

    def _run(self) -> None:
        from onboard.service.ports import StateEstimate

        quat = np.array([1.0, 0.0, 0.0, 0.0])
        next_t = time.monotonic() + 0.0037
        while not self._stop.is_set():
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            now = time.monotonic()
            self._estimate = StateEstimate(now, self.pos_enu_m.copy(), np.zeros(3), quat, np.zeros(3), now, "odometry")
            self.stamps.append(now)
            for callback in self._listeners:
                callback(self._estimate)
            next_t += self.period_s


def measure(args) -> dict:
    from onboard.control.factory import make_controller
    from onboard.control.nmpc.stage_params import StageParamProvider
    from onboard.interface.limits import Geofence, VehicleLimits
    from onboard.mavlink.port import AutopilotPortAdapter
    from onboard.missions.executor import MissionExecutor
    from onboard.model import VehicleModel
    from onboard.service.loop import ControlLoop, ControlStack, FlightPhase, LoopConfig, LoopPorts
    from onboard.service.realtime import apply_process_settings

    process = apply_process_settings([args.pin] if args.pin is not None else None,
                                     "fifo" if args.fifo else "other", args.fifo or 0)
    model = VehicleModel.default()
    link = HoverLink()
    stack = ControlStack(model=model, controller=make_controller(args.controller, model),
                         fallback=make_controller("lqr", model, as_fallback=True),
                         stage_params=StageParamProvider(model),
                         executor=MissionExecutor(model, VehicleLimits(), Geofence(), lambda e: None, "bench"))
    loop = ControlLoop(LoopConfig(manage_gc=True), LoopPorts(autopilot=AutopilotPortAdapter(link)), stack)
    loop.phase = FlightPhase.FLYING
    parts = PartTimes()
    parts.wrap("reference (mission + build)", loop.executor, "reference")
    parts.wrap("stage parameters", loop.stage_params, "stage_params")
    parts.wrap("controller preparation (after the command)", loop.controller, "prepare_at")
    parts.wrap("controller feedback (state in → command)", loop.controller, "feedback_at")
    parts.wrap("state prediction", loop.compensator, "predict")
    solver = getattr(stack.controller, "solver", None)
    if solver is not None:
        parts.wrap(f"{args.controller} QP build (rti_prep)", solver, "prepare")
        parts.wrap(f"{args.controller} QP solve", solver, "feedback")
    link.start()
    time.sleep(0.2)
    t0 = time.monotonic()
    try:
        loop.run(args.duration_s)
    finally:
        link.stop()
    st = loop.stats
    lat, step = st.latency_ms.values(), st.step_ms.values()
    return {
        "bench": "loop", "duration_s": round(time.monotonic() - t0, 2), "controller": args.controller,
        "process": process.to_dict(),
        "loop": {"steps": st.steps, "deadline_misses": st.deadline_misses, "late_commands": st.late_commands,
                 "command_gaps": st.command_gaps, "predicted_steps": st.predicted_steps,
                 "unprepared_steps": st.unprepared_steps, "replanned_steps": st.replanned_steps,
                 "latency_ms": distribution(lat), "step_ms": distribution(step),
                 "after_command_ms": distribution(st.prepare_ms.values()),
                 "period_ms": distribution(st.period_ms.values()), "gc_collections": st.gc_collections},
        "parts_ms": {name: distribution(v) for name, v in parts.ms.items()},
        "machine": {"cpus": os.cpu_count(), "loadavg_1min": round(os.getloadavg()[0], 2)},
    }


def reference_math(rounds: int = 25, calls: int = 40) -> dict:
    """µs per call of each fast form and its numpy reference form, on the inputs of one step
    (figure-8 at 2 m/s with periodic morphing, an estimate of 0.6 N / 0.02 N·m, a 4 ms shift).
    The minimum over ``rounds`` alternated rounds of ``calls`` calls, in thread CPU time (time
    the thread was off the CPU on a shared machine does not count)."""
    from onboard.control import delay
    from onboard.control.nmpc import disturbance as dob
    from onboard.control.trajectories import Figure8, Goto, Hold, PeriodicMorph, ReferenceBuilder, flatness
    from onboard.control.trajectories.smoothstep import smoothstep_all, smoothstep_all_numpy
    from onboard.model import VehicleModel
    from onboard.model.allocation import spin_signs

    model = VehicleModel.default()
    rb = ReferenceBuilder(model, Figure8(v_max_m_s=2.0), PeriodicMorph())
    t = 5.3 + np.arange(rb.horizon + 1) * rb.dt_s
    flat = rb.trajectory.sample(t)
    window, params = rb.build(5.3, 0.35)
    st = flatness.flat_state_numpy(flat, params)
    spin, lim = spin_signs(model.spin_ccw), (model.config.rotor.thrust_min_n, model.config.rotor.thrust_max_n)
    f, tq = np.array([0.3, -0.2, 0.5]), np.array([0.01, -0.02, 0.003])
    pe = dob.add_estimate(params, f, tq)
    goto, hold = Goto([0, 0, 1], [2, 1, 1.5], yaw_goal_rad=1.0), Hold([0, 0, 1], 5.0, 0.3)
    x = window.state_ref()[0]
    pred = x + 1e-3
    filt = (params[0], x, pred, 0.01, 0.05, 0.05, 5.0, 0.3)
    filt_lists = [a.tolist() if isinstance(a, np.ndarray) else a for a in filt]
    cases = {
        "flat_state": (lambda: flatness.flat_state(flat, params), lambda: flatness.flat_state_numpy(flat, params)),
        "rotor_thrusts": (lambda: flatness.rotor_thrusts(params, st.thrust_n, st.torque_flu_nm, spin, *lim),
                          lambda: flatness.rotor_thrusts_numpy(params, st.thrust_n, st.torque_flu_nm, spin, *lim)),
        "smoothstep_all": (lambda: smoothstep_all(t / 10.0), lambda: smoothstep_all_numpy(t / 10.0)),
        "Figure8.sample": (lambda: rb.trajectory.sample(t), lambda: rb.trajectory.sample_numpy(t)),
        "Goto.sample": (lambda: goto.sample(t - 4.0), lambda: goto.sample_numpy(t - 4.0)),
        "Hold.sample": (lambda: hold.sample(t - 4.0), lambda: hold.sample_numpy(t - 4.0)),
        "correct_reference": (
            lambda: dob.correct_reference(pe, window.quat_wxyz, window.thrusts_n[:-1], f, tq, model.spin_ccw, *lim),
            lambda: dob.correct_reference_numpy(pe, window.quat_wxyz, window.thrusts_n[:-1], f, tq, model.spin_ccw,
                                                *lim)),
        "shift_reference": (lambda: delay.shift_reference(window, 0.004),
                            lambda: delay.shift_reference_numpy(window, 0.004)),
        "observer filter_step": (lambda: dob.filter_step(f.tolist(), tq.tolist(), *filt_lists),
                                 lambda: dob.filter_step_numpy(f, tq, *filt)),
    }
    out = {}
    for name, (fast, ref) in cases.items():
        fast(), ref()
        best = {"fast": math.inf, "numpy": math.inf}
        for _ in range(rounds):
            for key, fn in (("fast", fast), ("numpy", ref)):
                t0 = time.thread_time()
                for _ in range(calls):
                    fn()
                best[key] = min(best[key], (time.thread_time() - t0) / calls * 1e6)
        out[name] = {"fast_us": round(best["fast"], 1), "numpy_us": round(best["numpy"], 1),
                     "speedup": round(best["numpy"] / best["fast"], 2)}
    return {"bench": "loop --reference-math", "rows": rb.horizon + 1, "functions": out,
            "machine": {"cpus": os.cpu_count(), "loadavg_1min": round(os.getloadavg()[0], 2)}}


def run(args) -> int:
    if args.reference_math:
        result = reference_math()
        if args.json:
            print(json.dumps(result, indent=2))
            return 0
        rows = [[name, f"{d['fast_us']:.1f}", f"{d['numpy_us']:.1f}", f"{d['speedup']:.2f}x"]
                for name, d in result["functions"].items()]
        print_table(["function", "fast µs", "numpy µs", "speedup"], rows,
                    title=f"per-step reference math on {result['rows']} rows (machine load "
                          f"{result['machine']['loadavg_1min']} on {result['machine']['cpus']} CPUs)")
        return 0
    result = measure(args)
    out = results_dir() / "bench_loop.json"
    write_json(out, result)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    lp = result["loop"]
    rows = [["process", f"CPUs {result['process']['cpu_affinity']}, {result['process']['sched_policy']}"
                        + (f" (refused: {result['process']['refused']})" if result['process']['refused'] else "")],
            ["steps", f"{lp['steps']} in {result['duration_s']} s ({lp['predicted_steps']} predicted)"],
            ["deadline misses", f"{lp['deadline_misses']} ({100 * lp['deadline_misses'] / max(1, lp['steps']):.2f} %)"],
            ["latency median / p99", f"{lp['latency_ms']['median']:.3f} / {lp['latency_ms']['p99']:.3f} ms"],
            ["step median / p99", f"{lp['step_ms']['median']:.3f} / {lp['step_ms']['p99']:.3f} ms"],
            ["of it after the command", f"{lp['after_command_ms']['median']:.3f} / {lp['after_command_ms']['p99']:.3f} ms"],
            ["unprepared / re-prepared steps", f"{lp['unprepared_steps']} / {lp['replanned_steps']}"],
            ["machine load (1 min)", f"{result['machine']['loadavg_1min']} on {result['machine']['cpus']} CPUs"]]
    print_table(["metric", "value"], rows, title=f"control loop alone ({result['controller']})")
    step_median = lp["step_ms"]["median"] or 0.0
    part_rows = [[name, f"{d['median']:.3f} / {d['p99']:.3f} ms",
                  f"{100 * d['median'] / step_median:.0f} %" if step_median else "-"]
                 for name, d in result["parts_ms"].items() if d["n"]]
    print()
    print_table(["part of the step", "median / p99", "of the step median"], part_rows,
                title="where the step goes (nested: the feedback includes the prediction and the QP solve, the preparation the QP build)")
    print(f"\nwrote {out}")
    return 0
