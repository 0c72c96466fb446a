"""``ringrotor-sim bench hil``: a real-time HIL flight, measured.

The sim vehicle and the onboard service (NMPC, servo board under simavr where built) run as
separate processes (sim/hil.py). The bench is the operator: it sends one mission over Zenoh —
the built-in sequence, then repeated figure-8s while morphing, about ``--duration-s`` long;
longer than one battery's mission (the service refuses those; above ~90 s), as many successive
missions of equal length as it takes, landing between them — and samples CPU and memory of
every process with psutil. The loop figures come from the flight log (/solver carries each
step's period and latency) over the flying phases:

- loop period and jitter |period - 10 ms| (median, p99, max, std), deadline misses;
- sensor-to-command latency: the service's state receive → command sent, and the sim-side
  delay of the state (its stamp → receive, above the smallest seen: the clocks' offset is
  unknown, so this is the variable part only);
- CPU (% of one core) and RSS per process;
- tracking error: the sim's TRUE position (its truth log, sim/truth_log.py) against the
  service's reference (``estimate_error_m``: the service's own estimate, for comparison).

Writes results/bench_hil.json, results/bench_hil.png (period histogram, latency CDF) and keeps
the run (process logs, MCAP) in results/bench_hil/. Exit 1 when the mission did not complete.
The soak bench (sim/bench/soak.py) reuses the operator, the sampler and the log reader.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from onboard.clitools import positive_float
from onboard.errors import LinkError, LinkTimeout, RingRotorError
from onboard.service.flightlog import read_flight_log
from sim.autopilot.config import EstimateCfg
from sim.bench.common import distribution, print_table, progress, results_dir, write_json
from sim.hil import REPO_ROOT, HilRig, RigConfig, pin_split

log = logging.getLogger(__name__)

VEHICLE_ID = "rr-bench"
PERIOD_MS = 10.0                  # the service's default 100 Hz
BENCH_BATTERY_MAH = 1_000_000.0   # a sim battery no bench runs down (sim/battery.py capacity_mah)
FIGURE8 = dict(v_max_m_s=1.5, size_m=None, length_m=3.0, width_m=1.5)   # size None: morphs continuously


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.add_argument("--duration-s", type=positive_float, default=60.0, help="length of the flight (default 60 s)")
    p.add_argument("--servo-board", choices=("auto", "simavr", "shared-lib"), default="auto",
                   help="simulated servo board (default auto: simavr where built)")
    p.add_argument("--sample-s", type=positive_float, default=0.5, help="CPU/memory sampling period (default 0.5 s)")
    p.add_argument("--out", type=Path, default=None, help="JSON path (default results/bench_hil.json)")
    add_pin_arguments(p)
    p.add_argument("--also-unpinned", action="store_true",
                   help="fly a second time unpinned and report it under 'unpinned'")


def add_pin_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-pin", action="store_true",
                   help="do not pin the onboard service to its own core (default: pinned, as on the Jetson)")
    p.add_argument("--no-realtime", action="store_true",
                   help="run the service and the sim as SCHED_OTHER (default: SCHED_RR where permitted, "
                        "the service above the sim; reported under 'realtime')")


# ------------------------------------------------------------------------ shared machinery
def ensure_solver(say: Callable[[str], None] = lambda m: None, timeout_s: float = 900.0) -> None:
    """Build the service's NMPC library into the default cache unless it is there already, so
    the service starts in seconds (and the compile is not part of any measurement)."""
    say("NMPC solver cache")
    proc = subprocess.run([sys.executable, "-m", "onboard.cli", "build-solver"], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0:
        raise RingRotorError(f"build-solver failed: {proc.stderr.strip()[-500:]}")


def pin_threads(proc, cpus: list[int], children: bool = True) -> int:
    """Every thread of ``proc`` (a psutil.Process), and of its children, on ``cpus`` (threads made
    later inherit it); the number of threads pinned."""
    import psutil

    n = 0
    try:
        procs = [proc, *(proc.children(recursive=True) if children else [])]
    except psutil.Error:
        return 0
    for p in procs:
        try:
            threads = p.threads()
        except psutil.Error:
            continue
        for th in threads:
            try:
                os.sched_setaffinity(th.id, cpus)
                n += 1
            except OSError:
                pass      # the thread ended meanwhile
    return n


def start_rig(workdir: Path, servo_board: str, pinned: bool = False,
              realtime: bool = True) -> tuple[HilRig, dict]:
    """The rig as both benches fly it: NMPC, Zenoh, a big sim battery. Started; close() it.
    ``pinned``: the onboard service on its own core (its ``[service] cpu_affinity``), the sim,
    the servo board and this bench on the others. Returns the rig and what was pinned."""
    if workdir.exists():
        shutil.rmtree(workdir)
    split = pin_split() if pinned else None
    # RigConfig.pinned puts the service on split[0] (its [service] cpu_affinity) and the sim with
    # its servo board on split[1]; this bench joins them there below.
    rig = HilRig(RigConfig(workdir=workdir, vehicle_id=VEHICLE_ID, servo_board=servo_board, controller="nmpc",
                           sim={"battery": {"capacity_mah": BENCH_BATTERY_MAH}}, pinned=bool(split),
                           realtime=realtime))
    try:
        rig.start()
    except BaseException:
        rig.close()
        raise
    pin = {"pinned": False, "onboard_cpus": None, "others_cpus": None}
    if split:
        pin_threads(this_process(), split[1], children=False)   # the rig's processes are our children
        try:
            onboard_cpus = sorted(rig.service.ps().cpu_affinity())
        except Exception:  # noqa: BLE001 - psutil races with exiting processes
            onboard_cpus = None
        pin = {"pinned": onboard_cpus == split[0], "onboard_cpus": onboard_cpus, "others_cpus": split[1]}
    # the scheduling the rig asked for (RigConfig.realtime) and what the service says it got (its
    # "process: CPUs 1, rr priority 50" line at start)
    got = re.findall(r"process: (CPUs [^\n]*)", rig.service.output(20000))
    pin["realtime"] = {**rig.realtime, "service_got": got[0].strip() if got else None}
    return rig, pin


def realtime_summary(rt: dict) -> str:
    """One line: what the rig asked of the scheduler and what the processes got."""
    if not rt.get("asked"):
        return "SCHED_OTHER (--no-realtime)"
    if rt.get("refused"):
        return f"SCHED_OTHER: real-time refused ({rt['refused']})"
    return (f"SCHED_RR: service {rt.get('service_got')} (asked {rt['service_priority']}), "
            f"sim {rt['sim_priority']}, servo board {rt['servo_board_priority']}")


def board_kind(rig: HilRig) -> str:
    """Which servo board the sim really runs ("simavr", "shared-lib" or "none"; never "auto"):
    the sim names it in its status file."""
    return rig.sim_status()["servo_board"]


class ProcessSampler:
    """CPU (% of one core, averaged over each period) and RSS of named processes and their
    children (``name/child``; a pid is counted once, under the first name that finds it), sampled
    on a thread every ``period_s``; the row "system" is the whole machine (CPU of all cores in
    % of one, memory in use). Rows: (t_s, name, cpu_pct, rss_mb), t_s on the monotonic clock
    (the service stamps its log with the same clock)."""

    def __init__(self, roots: dict, period_s: float):
        self.roots = roots
        self.period_s = period_s
        self.rows: list[tuple[float, str, float, float]] = []
        self._procs: dict[str, object] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ps-sampler", daemon=True)

    def start(self) -> "ProcessSampler":
        self._discover()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(self.period_s + 2.0)

    def _discover(self) -> None:
        import psutil

        for name, root in self.roots.items():
            try:
                found = {name: root, **{f"{name}/{c.name()}": c for c in root.children(recursive=True)}}
            except psutil.Error:
                continue
            known = {p.pid for p in self._procs.values()}
            for key, proc in found.items():
                if proc.pid in known:   # e.g. the bench's children are the rig's processes
                    continue
                try:
                    proc.cpu_percent(None)   # the first call only starts the interval
                except psutil.Error:
                    continue
                self._procs[key] = proc
                known.add(proc.pid)

    def _run(self) -> None:
        import psutil

        psutil.cpu_percent(None)
        while not self._stop.wait(self.period_s):
            t = time.monotonic()
            self.rows.append((t, "system", psutil.cpu_percent(None) * psutil.cpu_count(), _used_mb()))
            for key, proc in list(self._procs.items()):
                try:
                    with proc.oneshot():
                        self.rows.append((t, key, proc.cpu_percent(None), proc.memory_info().rss / 2**20))
                except psutil.Error:
                    del self._procs[key]
            self._discover()

    def series(self, t_from: float = -math.inf, t_to: float = math.inf) -> dict[str, dict[str, np.ndarray]]:
        out: dict[str, dict[str, list]] = {}
        for t, key, cpu, rss in self.rows:
            if t_from <= t <= t_to:
                s = out.setdefault(key, {"t_s": [], "cpu_pct": [], "rss_mb": []})
                s["t_s"].append(t)
                s["cpu_pct"].append(cpu)
                s["rss_mb"].append(rss)
        return {k: {f: np.asarray(v) for f, v in s.items()} for k, s in out.items()}

    def summary(self, t_from: float = -math.inf, t_to: float = math.inf) -> dict[str, dict]:
        return {key: {"cpu_pct_mean": float(s["cpu_pct"].mean()), "cpu_pct_max": float(s["cpu_pct"].max()),
                      "rss_mb_mean": float(s["rss_mb"].mean()), "rss_mb_max": float(s["rss_mb"].max()),
                      "rss_mb_first": float(s["rss_mb"][0]), "rss_mb_last": float(s["rss_mb"][-1]),
                      "samples": int(s["t_s"].size)}
                for key, s in sorted(self.series(t_from, t_to).items())}


def _used_mb() -> float:
    import psutil

    vm = psutil.virtual_memory()
    return (vm.total - vm.available) / 2**20


class Operator:
    """The bench's ground station: one Zenoh session for the whole run (as an operator's station
    stays connected) with one subscription to the vehicle's telemetry and events; missions are
    sent one at a time. Counts telemetry gaps, link-state changes and presence losses."""

    GAP_S = 1.0   # telemetry is 20 Hz: a second of silence is an interruption

    def __init__(self, endpoint: str, vehicle_id: str = VEHICLE_ID, ready_timeout_s: float = 15.0):
        from onboard.comms import GroundStation, zenoh_config_from_table

        self.vehicle_id = vehicle_id
        self._inbox: queue.Queue = queue.Queue(maxsize=10000)
        self._lock = threading.Lock()
        self._last_tel_s: float | None = None
        self.counters = {"telemetry": 0, "telemetry_gaps": 0, "presence_lost": 0,
                         "mavlink_state_changes": 0, "servo_state_changes": 0, "servo_reconnects": 0}
        self.max_telemetry_gap_s = 0.0
        self._states: dict[str, str] = {}
        self.gs = GroundStation(zenoh_config_from_table({"mode": "client", "connect": [endpoint]}), name="bench")
        try:
            self.gs.subscribe_events(vehicle_id, self._put)
            self.gs.subscribe_telemetry(vehicle_id, self._on_telemetry)
            self.gs.fleet(self._on_presence)
            self._wait_telemetry(ready_timeout_s)
        except BaseException:
            self.gs.close()
            raise

    def close(self) -> None:
        self.gs.close()

    def __enter__(self) -> "Operator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # zenoh callbacks: never block
    def _put(self, item) -> None:
        try:
            self._inbox.put_nowait(item)
        except queue.Full:
            pass

    def _on_telemetry(self, tel) -> None:
        now = time.monotonic()
        with self._lock:
            c = self.counters
            c["telemetry"] += 1
            if self._last_tel_s is not None:
                gap = now - self._last_tel_s
                self.max_telemetry_gap_s = max(self.max_telemetry_gap_s, gap)
                c["telemetry_gaps"] += gap > self.GAP_S
            self._last_tel_s = now
            for link in ("mavlink", "servo"):
                state = getattr(tel, link).state
                if self._states.get(link, state) != state:
                    c[f"{link}_state_changes"] += 1
                self._states[link] = state
            c["servo_reconnects"] = max(c["servo_reconnects"], tel.servo.reconnects)
        self._put(tel)

    def _on_presence(self, presence) -> None:
        if presence.vehicle_id == self.vehicle_id and presence.presence.value != "alive":
            with self._lock:
                self.counters["presence_lost"] += 1

    def _wait_telemetry(self, timeout_s: float) -> None:
        from onboard.interface.schemas import Telemetry

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                if isinstance(self._inbox.get(timeout=0.2), Telemetry):
                    return
            except queue.Empty:
                pass
        raise LinkError(f"no telemetry from {self.vehicle_id} within {timeout_s:g} s")

    def snapshot(self) -> dict:
        with self._lock:
            return {**self.counters, "max_telemetry_gap_s": round(self.max_telemetry_gap_s, 3),
                    "decode_errors": self.gs.decode_errors}

    def fly(self, mission, finish_timeout_s: float,
            on_progress: Callable[[float], None] = lambda f: None) -> tuple[str, str]:
        """Send ``mission`` and follow it with the ground station's follower (groundstation/follow.py)
        on this operator's subscriptions: (outcome, message) with outcome completed, failed,
        aborted, rejected, not_delivered or timeout."""
        from groundstation.follow import follow

        try:
            reply = self.gs.send_mission(self.vehicle_id, mission, 5.0)
        except LinkError as exc:
            return "not_delivered", str(exc)
        if not reply.accepted:
            return "rejected", "; ".join(reply.reasons)
        try:
            outcome = follow(self._inbox.get, mission, reply, finish_timeout_s,
                             on_status=lambda status: on_progress(status.progress_frac))
        except LinkTimeout:
            return "timeout", f"did not end within {finish_timeout_s:.0f} s"
        return outcome.kind.value.removeprefix("mission_"), outcome.message


def wait_disarmed(rig: HilRig, timeout_s: float = 30.0) -> bool:
    """The sim vehicle on the ground and disarmed (the service disarms after landing)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        st = rig.sim_status()
        if st.get("on_ground") and not st.get("armed"):
            return True
        time.sleep(0.2)
    return False


def column(rows: list[dict], name: str) -> np.ndarray:
    return np.array([np.nan if r.get(name) is None else r[name] for r in rows], dtype=float)


def read_topics(logs: list[Path], wanted) -> dict[str, list[dict]]:
    """The messages of some topics over every part of a (rotated) flight log, in order."""
    out: dict[str, list[dict]] = {t: [] for t in wanted}
    for path in logs:
        for t, read in read_flight_log(path, wanted).topics.items():
            out.setdefault(t, []).extend(read.messages)
    return out


def loop_figures(solver: list[dict], windows: list[tuple[float, float]] | None = None) -> dict:
    """Period, jitter, step, solve and latency distributions of /solver rows (ms); a step on the
    predicted state (no new state in time) has no latency and is counted apart. ``windows``:
    only the rows inside these (t0, t1) spans (the flying phases), misses counted in each."""
    if windows is not None:
        parts = [_in(solver, *w) for w in windows]
        solver = [r for part in parts for r in part]
        n_misses = sum(_misses(part) for part in parts)
    else:
        n_misses = _misses(solver)
    period = column(solver, "period_ms")
    period = period[np.isfinite(period)]
    dev = np.abs(period - PERIOD_MS)
    return {
        "steps": len(solver),
        "predicted_steps": int(sum(bool(r.get("predicted")) for r in solver)),
        "period_ms": {**distribution(period), "std": float(np.std(period)) if period.size else None},
        "jitter_abs_ms": {**distribution(dev), "std": float(np.std(dev)) if dev.size else None},
        "deadline_misses": n_misses,
        "step_ms": distribution(x for x in column(solver, "step_ms") if math.isfinite(x)),   # None: no previous step
        "solve_ms": distribution(x for x in column(solver, "solve_ms") if x > 0),
        "latency_ms": distribution(x for x in column(solver, "latency_ms") if math.isfinite(x)),
    }


def _misses(rows: list[dict]) -> int:
    """Deadline misses over consecutive /solver rows (each carries the running count)."""
    misses = column(rows, "deadline_misses")
    misses = misses[np.isfinite(misses)]
    return int(misses.max() - misses.min()) if misses.size else 0


def above_running_min(values: np.ndarray, window: int) -> np.ndarray:
    """Each value minus the smallest of the ``window`` values up to it (NaNs dropped). For the
    state delay (receive time minus the sim's stamp, offset unknown): the variable part — sim
    lateness and queueing — with the sim's re-anchoring steps forgotten after a window."""
    v = values[np.isfinite(values)]
    return np.array([x - v[max(0, i - window + 1):i + 1].min() for i, x in enumerate(v)])


def process_rows(summary: dict) -> list[list]:
    return [[name, s["cpu_pct_mean"], s["cpu_pct_max"], s["rss_mb_mean"], s["rss_mb_max"]]
            for name, s in summary.items()]


def flight_mission(duration_s: float, mission_id: str = "bench-hil"):
    """The built-in sequence (without its landing), then figure-8s while morphing, then land:
    as many loops as make it last about ``duration_s`` (the validator's estimate). Below the
    built-in sequence's length: take off, figure-8s, land."""
    from onboard.interface.schemas import Figure8, Land, Mission, Takeoff
    from onboard.interface.validation import check_mission
    from onboard.missions.executor import builtin_sequence

    def est(steps) -> float:
        return check_mission(Mission(mission_id, steps))[1].duration_s

    builtin = list(builtin_sequence().steps)
    prefix = builtin[:-1] if duration_s >= est(builtin) else [Takeoff(altitude_m=1.0)]
    one, two = (est([*prefix, Figure8(loops=n, **FIGURE8), Land()]) for n in (1, 2))
    loops = max(1, math.ceil((duration_s - one) / (two - one)) + 1)
    mission = Mission(mission_id, [*prefix, Figure8(loops=loops, **FIGURE8), Land()],
                      description=f"bench: {'built-in sequence' if len(prefix) > 1 else 'take-off'}, "
                                  f"{loops} figure-8 loops while morphing")
    return mission, est(mission.steps)


MAX_MISSIONS = 60


def flight_missions(duration_s: float) -> list:
    """[(mission, estimate_s)]: one :func:`flight_mission` about ``duration_s`` long when the
    service would take it, else as few successive ones of equal length as it takes (each
    within what the service accepts: the vehicle's endurance on one battery among its limits;
    the bench's sim battery is big, and the vehicle lands and takes off again between them).
    :class:`RingRotorError` with the service's reasons when not even short ones would do."""
    from onboard.interface.validation import check_mission

    reasons: list[str] = []
    for n in range(1, MAX_MISSIONS + 1):
        plan = [flight_mission(duration_s / n, "bench-hil" if n == 1 else f"bench-hil-{i + 1}")
                for i in range(n)]
        reasons = check_mission(plan[0][0])[0]
        if not reasons:
            return plan
    raise RingRotorError(f"--duration-s {duration_s:g}: the onboard service would refuse even "
                         f"{MAX_MISSIONS} missions of ~{plan[0][1]:.0f} s: {'; '.join(reasons)}")


# ----------------------------------------------------------------------------- the bench
def flight_windows(commands: list[dict], gap_s: float = 0.5) -> list[tuple[float, float]]:
    """The flying phases in the flight log: (first, last) command time of each run of 'flying'
    commands (a break longer than ``gap_s``, on the ground between two missions, splits them)."""
    t = [m["t_s"] for m in commands if m.get("phase") == "flying"]
    if not t:
        raise RingRotorError("the vehicle never flew (no 'flying' phase in the flight log)")
    windows, start = [], t[0]
    for a, b in zip(t, t[1:]):
        if b - a > gap_s:
            windows.append((start, a))
            start = b
    windows.append((start, t[-1]))
    return windows


def in_windows(rows: list[dict], windows: list[tuple[float, float]]) -> list[dict]:
    return [r for w in windows for r in _in(rows, *w)]


def _in(rows: list[dict], t0: float, t1: float) -> list[dict]:
    return [r for r in rows if t0 <= r["t_s"] <= t1]


def _tracking(state: list[dict], ref: list[dict]) -> dict:
    """The service's own estimate against its reference (for comparison only)."""
    ref_by_t = {r["t_s"]: r["pos_enu_m"] for r in ref}
    err = [math.dist(s["pos_enu_m"], ref_by_t[s["t_s"]]) for s in state if s["t_s"] in ref_by_t]
    return {"mean": float(np.mean(err)), "max": float(np.max(err))} if err else {"mean": None, "max": None}


def truth_tracking(truth, ref: list[dict]) -> dict:
    """The sim's TRUE position (its truth log) against the service's reference at the same
    instants: the tracking error the bench reports. ``covered``: the fraction of reference rows
    the truth log spans (the rest are left out)."""
    from sim.truth_log import tracking_error_m

    if not ref or not len(truth):
        return {"mean": None, "max": None, "covered": 0.0, "source": "sim truth"}
    err = tracking_error_m(truth, np.array([r["t_s"] for r in ref]), np.array([r["pos_enu_m"] for r in ref]))
    ok = np.isfinite(err)
    return {"mean": float(np.mean(err[ok])) if ok.any() else None, "max": float(np.max(err[ok])) if ok.any() else None,
            "covered": float(ok.mean()), "source": "sim truth"}


@dataclass
class RigSession:
    """What a bench flight on the rig leaves: its processes' samples, the operator's link
    counters, the final sim and service status, the flight log's topics and the sim's truth."""

    kind: str
    pin: dict
    sampler: ProcessSampler
    links: dict
    sim_status: dict
    status: dict
    logs: list
    topics: dict[str, list[dict]]
    truth: object


def fly_on_rig(bench: str, args, fly: Callable, topics: tuple[str, ...], start_frac: float = 0.05,
               pinned: bool = True) -> RigSession:
    """Solver cache, rig (sim vehicle + onboard service; ``pinned``: the service on a core of its
    own), operator and process sampler; then ``fly(operator, rig, update)``, landing, teardown,
    and the flight log's ``topics`` (every part of a rotated log)."""
    workdir = results_dir(f"bench_{bench}" if pinned else f"bench_{bench}_unpinned")
    with progress(f"bench {bench}", total=1.0) as update:
        update(0.0, f"bench {bench}: NMPC solver cache")
        ensure_solver()
        update(start_frac / 2, f"bench {bench}: starting the sim vehicle and the onboard service")
        rig, pin = start_rig(workdir, args.servo_board, pinned, realtime=not getattr(args, "no_realtime", False))
        try:
            with Operator(rig.zenoh_endpoint) as op:
                sampler = ProcessSampler({"sim": rig.sim.ps(), "onboard": rig.service.ps(), "bench": this_process()},
                                         args.sample_s).start()
                kind = board_kind(rig)
                fly(op, rig, update)
                wait_disarmed(rig, 15.0)
                sampler.stop()
                links = op.snapshot()
            update(0.97, f"bench {bench}: reading the flight log")
            sim_status = rig.sim_status()
            rig.stop_service()
            status = rig.service_status() or {}
            logs = rig.flight_logs()
        finally:
            rig.close()
        read = read_topics(logs, topics)
        update(1.0, f"bench {bench}: done")
    return RigSession(kind, pin, sampler, links, sim_status, status, logs, read, rig.truth())


def measure_flight(args, pinned: bool = True) -> dict:
    # The service checks every mission against the vehicle's limits (endurance on one battery
    # among them): a longer flight is flown as successive missions, planned before any process
    # starts (and refused then, with the service's reasons, if even that cannot be).
    plan = flight_missions(args.duration_s)
    estimate_s = sum(e for _, e in plan)
    load_before = os.getloadavg()
    flights: list[dict] = []

    def fly(op, rig, update):
        done_s = 0.0
        for i, (mission, est) in enumerate(plan):
            if i and not wait_disarmed(rig, 30.0):
                flights.append({"mission_id": mission.mission_id, "outcome": "not_ready",
                                "message": "vehicle still armed 30 s after the previous mission"})
                break
            label = f"mission {i + 1} of {len(plan)}, " if len(plan) > 1 else ""
            update(0.05 + 0.9 * done_s / estimate_s, f"bench hil: flying {label}{mission.mission_id} (~{est:.0f} s)")
            outcome, message = op.fly(mission, 2 * est + 60.0,
                                      lambda f, d=done_s, e=est: update(0.05 + 0.9 * (d + f * e) / estimate_s))
            flights.append({"mission_id": mission.mission_id, "outcome": outcome, "message": message})
            done_s += est
            if outcome != "completed":
                break        # measuring on would not be the flight asked for

    run = fly_on_rig("hil", args, fly, ("/solver", "/commands", "/links", "/state", "/reference"), pinned=pinned)
    failed = next((f for f in flights if f["outcome"] != "completed"), None)
    outcome = "completed" if failed is None and len(flights) == len(plan) else (failed or {}).get("outcome", "not_flown")
    message = "" if failed is None else f"{failed['mission_id']}: {failed['message']}"
    kind, sampler, links, sim_status, status, logs, topics, truth = (
        run.kind, run.sampler, run.links, run.sim_status, run.status, run.logs, run.topics, run.truth)
    windows = flight_windows(topics["/commands"])
    t0, t1 = windows[0][0], windows[-1][1]
    flying = sum(w1 - w0 for w0, w1 in windows)
    delay_s = column([r["mavlink"] for r in in_windows(topics["/links"], windows)], "state_delay_s")
    first = plan[0][0]
    return {
        "bench": "hil", "duration_s_requested": args.duration_s, "flight_s": round(flying, 2),
        "mission": {"id": first.mission_id, "description": first.description, "estimate_s": round(estimate_s, 1),
                    "outcome": outcome, "message": message, "count": len(plan), "list": flights},
        "servo_board": kind, "controller": "nmpc", **run.pin,
        "loop": loop_figures(topics["/solver"], windows),
        "sim_state_age_ms": {"estimator_latency": 1e3 * EstimateCfg().latency_s,   # configured, constant
                             "delay_above_running_min": distribution(1e3 * above_running_min(delay_s, 20))},
        "tracking_error_m": truth_tracking(truth, in_windows(topics["/reference"], windows)),
        "estimate_error_m": _tracking(in_windows(topics["/state"], windows), in_windows(topics["/reference"], windows)),
        "service": {k: status.get(k) for k in ("steps", "deadline_misses", "fallback_steps", "state_dropouts",
                                              "predicted_steps", "late_commands", "command_gaps", "dropped",
                                              "unprepared_steps", "replanned_steps", "after_command_ms",
                                              "process")},
        "processes": sampler.summary(t0, t1),
        "links": links,
        "sim": {"overruns": sim_status["loop"]["overruns"], "max_lateness_ms": sim_status["loop"]["max_lateness_ms"],
                "steps": sim_status["loop"]["steps"], "tick_ms": sim_status["loop"].get("tick_ms"),
                "crashed": sim_status["crashed"], "failed": sim_status["failed"]},
        "machine": {"cpus": os.cpu_count(), "loadavg_1min_before": round(load_before[0], 2),
                    "loadavg_1min_after": round(os.getloadavg()[0], 2)},
        "flight_log": str(logs[-1]),
        "_samples": {"period_ms": column(in_windows(topics["/solver"], windows), "period_ms"),
                     "latency_ms": column(in_windows(topics["/solver"], windows), "latency_ms")},
    }


def this_process():
    import psutil

    return psutil.Process()


def plot(samples: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    period = samples["period_ms"][np.isfinite(samples["period_ms"])]
    latency = np.sort(samples["latency_ms"][np.isfinite(samples["latency_ms"])])
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.hist(period, bins=120, color="tab:blue")
    a.axvline(PERIOD_MS, color="k", lw=0.8, ls="--")
    a.set_yscale("log")
    a.set_xlabel("loop period [ms]")
    a.set_ylabel("steps")
    a.set_title(f"period: std {np.std(period):.3f} ms, p99 |dev| {np.percentile(np.abs(period - PERIOD_MS), 99):.3f} ms")
    b.plot(latency, np.arange(1, latency.size + 1) / max(1, latency.size), color="tab:red")
    b.set_xlabel("state receive → command sent [ms]")
    b.set_ylabel("fraction of steps")
    b.set_title(f"latency: median {np.median(latency):.2f} ms, p99 {np.percentile(latency, 99):.2f} ms")
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _table(r: dict) -> None:
    lp = r["loop"]
    rows = [
        ["flight", f"{r['flight_s']:.1f} s flying in {r['mission']['count']} mission(s), {r['mission']['outcome']}, "
                   f"board {r['servo_board']}, "
                   f"{'pinned: onboard on CPU ' + str(r['onboard_cpus']) if r['pinned'] else 'not pinned'}"],
        ["scheduling", realtime_summary(r.get("realtime") or {})],
        ["period median / p99 / max", f"{lp['period_ms']['median']:.3f} / {lp['period_ms']['p99']:.3f} / "
                                      f"{lp['period_ms']['max']:.3f} ms (std {lp['period_ms']['std']:.3f})"],
        ["|period - 10 ms| p99 / max", f"{lp['jitter_abs_ms']['p99']:.3f} / {lp['jitter_abs_ms']['max']:.3f} ms "
                                       f"(std {lp['jitter_abs_ms']['std']:.3f})"],
        ["deadline misses", f"{lp['deadline_misses']} of {lp['steps']} steps "
                            f"({100 * lp['deadline_misses'] / max(1, lp['steps']):.3f} %)"],
        ["predicted steps", f"{lp['predicted_steps']} (no new state within the deadline)"],
        ["step median / p99", f"{lp['step_ms']['median']:.3f} / {lp['step_ms']['p99']:.3f} ms"],
        ["NMPC solve median / p99", f"{lp['solve_ms']['median']:.3f} / {lp['solve_ms']['p99']:.3f} ms"],
        ["latency median / p99", f"{lp['latency_ms']['median']:.3f} / {lp['latency_ms']['p99']:.3f} ms "
                                 "(state receive → command sent)"],
        ["sim state age", f"{r['sim_state_age_ms']['estimator_latency']:.1f} ms estimator latency + "
                          f"{_pair(r['sim_state_age_ms']['delay_above_running_min'])} ms (median / p99 delay "
                          "above its 2 s minimum)"],
        ["tracking error mean / max", f"{r['tracking_error_m']['mean']:.3f} / {r['tracking_error_m']['max']:.3f} m "
                                      "(sim truth vs reference)"],
        ["sim overruns", f"{r['sim']['overruns']} of {r['sim']['steps']} steps (max lateness "
                         f"{r['sim']['max_lateness_ms']:.1f} ms)"],
        ["sim step work median / p99", "n/a" if not r['sim']['tick_ms'] else
         f"{r['sim']['tick_ms']['median']:.3f} / {r['sim']['tick_ms']['p99']:.3f} ms "
         f"(budget {r['sim']['tick_ms']['budget']:.1f} ms)"],
    ]
    print_table(["metric", "value"], rows, title="HIL flight (sim + onboard service, separate processes)")
    print()
    print_table(["process", "CPU mean %", "CPU max %", "RSS mean MB", "RSS max MB"], process_rows(r["processes"]),
                title="processes during the flight (% of one core)")


def warnings(result: dict) -> list[str]:
    """What makes a run's figures not what was asked for (shown under the table, in the JSON)."""
    out = []
    links, machine = result["links"], result["machine"]
    if links["servo_state_changes"] or links["servo_reconnects"]:
        out.append(f"the servo link changed state {links['servo_state_changes']} times (board silent?): "
                   "part of the flight did not morph")
    if links["telemetry_gaps"] or links["presence_lost"]:
        out.append(f"Zenoh: {links['telemetry_gaps']} telemetry gaps > {Operator.GAP_S:g} s, "
                   f"{links['presence_lost']} presence losses")
    if max(machine["loadavg_1min_before"], machine["loadavg_1min_after"]) > machine["cpus"]:
        out.append(f"the machine was loaded by other work (load average up to "
                   f"{max(machine['loadavg_1min_before'], machine['loadavg_1min_after']):.1f} on "
                   f"{machine['cpus']} cores): timing figures are pessimistic")
    return out


def _pair(d: dict) -> str:
    return "-" if d.get("median") is None else f"{d['median']:.3f} / {d['p99']:.3f}"


def report(result: dict, out: Path, args, table: Callable[[dict], None]) -> None:
    """Write the JSON; print it (--json) or the table, the warnings and where it went."""
    write_json(out, result)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        table(result)
        for w in result["warnings"]:
            print(f"WARNING: {w}")
        print(f"\nwrote {out} and {result['png']}")


def run(args) -> int:
    result = measure_flight(args, pinned=not args.no_pin)
    samples = result.pop("_samples")
    if args.also_unpinned and not args.no_pin:
        other = measure_flight(args, pinned=False)
        other.pop("_samples")
        result["unpinned"] = {k: other[k] for k in ("pinned", "flight_s", "mission", "servo_board", "loop",
                                                    "tracking_error_m", "service", "sim", "machine")}
    out = args.out or results_dir() / "bench_hil.json"
    result["png"] = str(plot(samples, out.with_suffix(".png")))
    result["warnings"] = warnings(result)
    report(result, out, args, _table)
    servo_lost = result["links"]["servo_state_changes"] > 0
    ok = result["mission"]["outcome"] == "completed" and not result["sim"]["crashed"] and not servo_lost
    return 0 if ok else 1
