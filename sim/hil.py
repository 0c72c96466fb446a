"""The loopback HIL rig: the simulated vehicle, the onboard service and (optionally) a ground
station, as separate processes on 127.0.0.1 with free ports. Used by `make demo`, the HIL
benches and the end-to-end tests. Every process runs in its own process group and is stopped
(SIGTERM, then SIGKILL) when the rig closes.
"""
from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from onboard.errors import LinkTimeout, RingRotorError
from sim.lifecycle import StartedInContext

log = logging.getLogger(__name__)
REPO_ROOT = Path(__file__).resolve().parents[1]


def wait_until(predicate, timeout_s: float, what: str, poll_s: float = 0.05, before_each=lambda: None):
    """The first truthy ``predicate()`` within ``timeout_s`` (polled), else :class:`LinkTimeout`
    naming ``what``. ``before_each()`` may raise to stop early (e.g. a process died)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        before_each()
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise LinkTimeout(f"{what} not ready within {timeout_s:.0f} s")


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def toml_dump(data: dict, prefix: str = "") -> str:
    """Small TOML writer for generated configs (scalars, lists, tables, arrays of tables)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {v!r} as TOML")

    lines, tables = [], []
    for k, v in data.items():
        if isinstance(v, dict):
            tables.append((k, v, False))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.extend((k, x, True) for x in v)
        else:
            lines.append(f"{k} = {value(v)}")
    out = "\n".join(lines) + "\n"
    for name, body, array in tables:
        full = f"{prefix}{name}"
        out += f"\n{'[[' + full + ']]' if array else '[' + full + ']'}\n" + toml_dump(body, full + ".")
    return out


def _die_with_parent(parent_pid: int):
    """preexec_fn: the child gets SIGTERM when the process that started it dies, even by SIGKILL
    (Linux prctl PR_SET_PDEATHSIG), so a bench or a test killed on a timeout leaves no rig
    behind running at real-time priority. It shuts down as on any SIGTERM."""
    def setup() -> None:
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)   # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            return                           # not Linux: the parent's stop() is all there is
        if os.getppid() != parent_pid:       # the parent died before the prctl took
            os.kill(os.getpid(), signal.SIGTERM)
    return setup


class Proc:
    """A child process in its own group, output to a log file; it ends when its parent dies
    (:func:`_die_with_parent`). The parent is this process's main thread: PDEATHSIG follows the
    thread that forks, so a rig started on a worker thread would end with that thread."""

    def __init__(self, name: str, argv: list[str], log_path: Path, env: dict | None = None,
                 cwd: Path | None = None):
        self.name = name
        self.log_path = log_path
        self._log = open(log_path, "wb")
        on_main = threading.current_thread() is threading.main_thread()
        self.proc = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT, cwd=cwd or REPO_ROOT,
                                     env={**os.environ, **(env or {})}, start_new_session=True,
                                     preexec_fn=_die_with_parent(os.getpid()) if on_main else None)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def ps(self):
        """A psutil handle (CPU, memory; ``children()`` finds e.g. the simavr host program)."""
        import psutil

        return psutil.Process(self.proc.pid)

    def output(self, tail: int | None = 4000) -> str:
        """The process's output so far (the last ``tail`` characters; None: all of it)."""
        if not self._log.closed:
            self._log.flush()
        text = self.log_path.read_text(errors="replace")
        return text if tail is None else text[-tail:]

    def wait(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise LinkTimeout(f"{self.name} did not finish within {timeout_s:.0f} s") from None

    def stop(self, timeout_s: float = 8.0) -> int | None:
        """SIGTERM the group, wait, then SIGKILL the group (stragglers). Returns the exit code."""
        try:
            if self.alive():
                os.killpg(self.proc.pid, signal.SIGTERM)
                try:
                    self.proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    pass
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(timeout_s)
        finally:
            self._log.close()
        return self.proc.returncode


@dataclass
class RigConfig:
    workdir: Path
    vehicle_id: str = "rr1"
    world: str | None = None                 # sim world TOML (gaps, objects)
    servo_board: str = "auto"
    offboard_mode: str = "motors"
    autopilot: str = "px4-1.13"              # sim firmware profile (sim/autopilot/profiles.py)
    mixer: str | None = None                 # px4-1.13 mixer; None: passthrough for "motors", else airframe
    estimate: str = "ev"                     # the sim autopilot's estimate: ev (from the service's mocap) | truth
    controller: str = "nmpc"
    zenoh: bool = True
    sim: dict = field(default_factory=dict)       # extra [sim]-level tables for the sim vehicle config
    service: dict = field(default_factory=dict)   # extra tables for the onboard config
    mission: str | None = None               # a mission file the service flies at start
    autostart: str = "none"
    exit_when_done: bool = False
    duration_s: float | None = None
    serial_baud: int | None = None           # the onboard link on a baud-shaped pty (serial URL), not UDP
    # The onboard service alone on the last CPU (its [service] cpu_affinity), the sim and its servo
    # board on the others, as on the Jetson where the service runs alone. No effect on one CPU.
    pinned: bool = True
    # Round-robin real-time scheduling where the system permits: the service (its [service]
    # sched_policy, as deploy/ringrotor-onboard.service runs it on the Jetson) above the sim and its
    # servo board (which stand in for an autopilot and an Arduino with CPUs of their own), both
    # above everything else on the machine. Refused (no CAP_SYS_NICE): both run as before, and
    # rig.realtime says so. RINGROTOR_RIG_REALTIME=0 turns it off (e.g. a second job on the
    # machine that must not compete with the first); under RINGROTOR_REQUIRE_REALTIME=1 (make test)
    # a refusal is an error, so a run that did not get it cannot pass for one that did.
    realtime: bool | None = None    # None: on unless RINGROTOR_RIG_REALTIME=0


SERVICE_RT_PRIORITY = 50     # SCHED_RR priorities of the rig's processes (1-99)
SIM_RT_PRIORITY = 40
# The servo board under simavr below the sim: when it has fallen behind the wall clock it runs
# flat out to catch up, and at the sim's own priority it would hold the core for a whole RR slice.
# It may run on every CPU: below the sim and the service it only takes the time they leave, and
# on the sim's core alone that was too little (the servo fell to half its speed, the grasp and
# gap missions failed on the size lagging the plan).
SERVO_BOARD_RT_PRIORITY = 30


def realtime_threads(pid: int, priority: int | None, child_priority: int | None = None,
                     child_cpus: list[int] | None = None) -> tuple[int, str | None]:
    """SCHED_RR ``priority`` for every thread of process ``pid`` (None: leave them), and
    ``child_priority`` (None: leave them) with the CPUs ``child_cpus`` (None: leave them) for
    its children's: threads and processes made later inherit it. Returns (threads set, the
    refusal or None)."""
    pids, done = [(pid, priority, None)], 0
    while pids:
        p, prio, cpus = pids.pop()
        try:
            tids = [int(t) for t in os.listdir(f"/proc/{p}/task")]
        except OSError:
            continue
        for tid in tids:
            try:
                if cpus is not None:
                    os.sched_setaffinity(tid, cpus)
                if prio is not None:
                    os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(prio))
                    done += 1
            except PermissionError as exc:
                return done, f"SCHED_RR {prio}: {exc.strerror}"
            except OSError:
                pass      # the thread ended meanwhile
            if child_priority is not None and p == pid:
                try:
                    with open(f"/proc/{p}/task/{tid}/children") as f:
                        pids += [(int(c), child_priority, child_cpus) for c in f.read().split()]
                except OSError:
                    pass
    return done, None


def pin_split() -> tuple[list[int], list[int]] | None:
    """(onboard CPUs, everything else's CPUs): the onboard service alone on the last core, the sim,
    its servo board (and a bench) on the others. None on a single-core machine."""
    cpus = sorted(os.sched_getaffinity(0))
    return ([cpus[-1]], cpus[:-1]) if len(cpus) >= 2 else None


class Placement:
    """Where and how the rig's processes run (RigConfig.pinned / .realtime), for the HIL rig and
    the test fixtures that start a sim and a service themselves: ``place_sim(pid)`` right after
    the sim is spawned, ``service_table()`` into the service's config, ``settle_sim(pid)`` once
    the sim has started its threads and its servo board. ``report`` says what was asked and got."""

    def __init__(self, pinned: bool = True, realtime: bool | None = None):
        if realtime is None:
            realtime = os.environ.get("RINGROTOR_RIG_REALTIME", "1") != "0"
        self.split = pin_split() if pinned else None
        self.report: dict = {"asked": realtime, "policy": "other", "sim_priority": 0,
                             "service_priority": 0, "servo_board_priority": 0, "refused": None}

    @property
    def realtime(self) -> bool:
        return self.report["policy"] == "rr"

    def place_sim(self, pid: int) -> None:
        if self.split:   # before the sim starts its threads and the simavr host (they inherit it)
            try:
                os.sched_setaffinity(pid, self.split[1])
            except OSError as exc:
                log.warning("rig: the sim stays unpinned: %s", exc)
        if not self.report["asked"]:
            return
        _, refused = realtime_threads(pid, SIM_RT_PRIORITY)
        if refused:
            if os.environ.get("RINGROTOR_REQUIRE_REALTIME") == "1":
                raise RingRotorError(f"rig: real-time scheduling refused ({refused}) and "
                                     "RINGROTOR_REQUIRE_REALTIME=1 (give the process CAP_SYS_NICE or "
                                     "an RLIMIT_RTPRIO, or set RINGROTOR_RIG_REALTIME=0)")
            log.warning("rig: real-time scheduling refused, the rig runs as SCHED_OTHER: %s", refused)
            self.report["refused"] = refused
        else:
            self.report.update(policy="rr", sim_priority=SIM_RT_PRIORITY, service_priority=SERVICE_RT_PRIORITY,
                               servo_board_priority=SERVO_BOARD_RT_PRIORITY)

    def service_table(self) -> dict:
        """The service's ``[service]`` table: its CPU (pinned) and SCHED_RR (granted to the sim)."""
        table: dict = {}
        if self.split:
            table["cpu_affinity"] = self.split[0]
        if self.realtime:
            table.update(sched_policy="rr", sched_priority=SERVICE_RT_PRIORITY)
        return table

    def settle_sim(self, pid: int) -> None:
        """The sim's servo board, started since place_sim: below the sim, on every CPU. (The sim's
        own threads inherited place_sim's policy, all at one priority: its physics loop raised
        above its servo board's reader threads starved them whenever it overran, and the board's
        size telemetry stopped for 0.65 s, which the grasp took for a contact.)"""
        if self.realtime:
            realtime_threads(pid, None, SERVO_BOARD_RT_PRIORITY, sorted(os.sched_getaffinity(0)))


class HilRig(StartedInContext):
    """``with HilRig(RigConfig(...)) as rig: rig.gs("mission", "run", ...)``."""

    def __init__(self, cfg: RigConfig):
        self.cfg = cfg
        self.workdir = Path(cfg.workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.procs: list[Proc] = []
        self.sim: Proc | None = None
        self.service: Proc | None = None
        self.zenoh_endpoint: str | None = None
        self.sim_status_path = self.workdir / f"sim_{cfg.vehicle_id}.json"
        self.service_status_path = self.workdir / f"service_{cfg.vehicle_id}.json"
        self.truth_log_path = self.workdir / f"truth_{cfg.vehicle_id}.csv"   # the sim's true pose, for the judge
        self.log_dir = self.workdir / "logs"
        self.placement = Placement(cfg.pinned, cfg.realtime)
        # what the rig asked of the scheduler and what it got (RigConfig.realtime), for every report
        self.realtime: dict = self.placement.report

    # ------------------------------------------------------------ lifecycle (with HilRig(...): sim.lifecycle)
    def _spawn(self, name: str, argv: list[str]) -> Proc:
        p = Proc(name, argv, self.workdir / f"{name}.log")
        self.procs.append(p)
        return p

    def start(self, ready_timeout_s: float = 30.0) -> None:
        c = self.cfg
        for stale in (self.sim_status_path, self.service_status_path):  # from an earlier run in this folder
            stale.unlink(missing_ok=True)
        onboard_port = free_port()
        sim_cfg = {"schema_version": 1, **c.sim}
        if c.estimate == "ev":   # the autopilot's estimator configured for vision, as docs/mocap.md says
            from sim.mocap.ev_params import vision_params

            sim_cfg["params"] = {**vision_params(c.autopilot), **sim_cfg.get("params", {})}
        sim_cfg.setdefault("sim", {})
        sim_cfg["sim"] = {"servo_board": c.servo_board, **sim_cfg["sim"]}
        sim_cfg_path = self.workdir / f"sim_{c.vehicle_id}.toml"
        sim_cfg_path.write_text(toml_dump(sim_cfg))
        argv = [sys.executable, "-m", "sim.cli", "vehicle", "--config", str(sim_cfg_path), "--status-file",
                str(self.sim_status_path), "--onboard-port", str(onboard_port), "--gcs-port", str(free_port()),
                "--truth-log", str(self.truth_log_path),
                "--estimate", c.estimate]
        if c.world:
            argv += ["--world", c.world]
        mixer = c.mixer or ("passthrough" if c.offboard_mode == "motors" else "airframe")
        argv += ["--autopilot", c.autopilot, "--mixer", mixer]
        mavlink_url = f"udpin:127.0.0.1:{onboard_port}"
        if c.serial_baud:
            tty_link = self.workdir / f"tty_{c.vehicle_id}"   # as /dev/ttyTHS1 on the Jetson
            argv += ["--onboard-serial-baud", str(c.serial_baud), "--onboard-serial-link", str(tty_link)]
            mavlink_url = f"serial:{tty_link}:{c.serial_baud}"
        self.sim = self._spawn(f"sim_{c.vehicle_id}", argv)
        self.placement.place_sim(self.sim.pid)
        status = self._wait(lambda: self._read(self.sim_status_path), ready_timeout_s, "the sim vehicle", self.sim)
        if c.servo_board != "none":
            status = self._wait(lambda: (s := self._read(self.sim_status_path)) and s.get("servo_pty") and s,
                                ready_timeout_s, "the servo board pty", self.sim)
        self.gcs_port = status["links"]["gcs"]["target"][1] if "links" in status else None
        service_cfg = {
            "schema_version": 1, "vehicle_id": c.vehicle_id,
            "mavlink": {"url": mavlink_url, "offboard_mode": c.offboard_mode,
                        "px4_mixer": mixer},
            "servo": {"url": status.get("servo_pty") or "/dev/null", "enabled": c.servo_board != "none"},
            "control": {"controller": c.controller},
            "log": {"dir": str(self.log_dir)},
        }
        if status.get("mocap"):   # the service reads the sim's mocap server (QTM RT or NatNet) and forwards ODOMETRY
            natnet = status["mocap"].get("protocol") == "natnet"
            service_cfg["mocap"] = {"enabled": True, "host": "127.0.0.1", "port": status["mocap"]["port"],
                                    "system": "natnet" if natnet else "qualisys",
                                    **({"local_host": "127.0.0.1"} if natnet else {}),
                                    "body": status["mocap"]["body"], "rate_hz": status["mocap"]["rate_hz"],
                                    # the system's latency, as an operator takes it from QTM's specification
                                    "capture_latency_s": status["mocap"]["latency_s"]}
        if self.placement.service_table():
            service_cfg["service"] = self.placement.service_table()
        for key, value in c.service.items():   # merge tables one level deep
            if isinstance(value, dict) and isinstance(service_cfg.get(key), dict):
                service_cfg[key] = {**service_cfg[key], **value}
            else:
                service_cfg[key] = value
        if c.zenoh:
            port = free_port(socket.SOCK_STREAM)
            self.zenoh_endpoint = f"tcp/127.0.0.1:{port}"
            service_cfg["zenoh"] = {"mode": "peer", "listen": [self.zenoh_endpoint], "connect": [],
                                    **service_cfg.get("zenoh", {})}
        path = self.workdir / f"onboard_{c.vehicle_id}.toml"
        path.write_text(toml_dump(service_cfg))
        argv = [sys.executable, "-m", "onboard.cli", "-v", "run", "--config", str(path),
                "--status-file", str(self.service_status_path), "--autostart", c.autostart]
        if c.mission:
            argv += ["--mission", c.mission]
        if c.exit_when_done:
            argv += ["--exit-when-done"]
        if c.duration_s:
            argv += ["--duration-s", str(c.duration_s)]
        self.service = self._spawn(f"onboard_{c.vehicle_id}", argv)
        self._wait(lambda: "running (" in self.service.output(20000), ready_timeout_s + 60, "the onboard service",
                   self.service)
        self.placement.settle_sim(self.sim.pid)

    def _read(self, path: Path):
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def _wait(self, predicate, timeout_s: float, what: str, proc: Proc | None = None):
        def alive() -> None:
            if proc is not None and not proc.alive():
                raise RingRotorError(f"{proc.name} exited early:\n{proc.output()}")
        return wait_until(predicate, timeout_s, what, before_each=alive)

    def close(self) -> None:
        for p in reversed(self.procs):
            p.stop()
        self.procs.clear()

    # -------------------------------------------------------------- helpers
    def sim_status(self) -> dict:
        for _ in range(10):
            st = self._read(self.sim_status_path)
            if st is not None:
                return st
            time.sleep(0.02)
        raise RingRotorError("no sim status file")

    def service_status(self) -> dict | None:
        return self._read(self.service_status_path)

    def truth(self):
        """The sim's true trajectory so far (:class:`sim.truth_log.TruthTrack`): tests and benches
        judge tracking with it; the onboard service never sees it."""
        from sim.truth_log import read_truth_log

        return read_truth_log(self.truth_log_path)

    def gs(self, *args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess:
        """Run ``ringrotor-gs ARGS --zenoh-connect <the service's endpoint>``."""
        argv = [sys.executable, "-m", "groundstation.cli", *args]
        if self.zenoh_endpoint and "--zenoh-connect" not in args:
            argv += ["--zenoh-connect", self.zenoh_endpoint]
        return subprocess.run(argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=timeout_s)

    def stop_service(self, timeout_s: float = 10.0) -> int | None:
        """SIGTERM the onboard service (it writes its status file) and wait."""
        if self.service is None:
            return None
        rc = self.service.stop(timeout_s)
        self.procs.remove(self.service)
        return rc

    def flight_logs(self) -> list[Path]:
        return sorted(self.log_dir.glob("*.mcap"))
