"""Fixtures for hardware-in-the-loop tests: real processes, real UDP sockets, torn down always.

- :func:`free_udp_port` / :func:`free_tcp_port`: a port free on 127.0.0.1 right now.
- ``processes``: factory fixture starting commands in their own process group; every group is
  SIGTERMed, then SIGKILLed if needed, in teardown. Output goes to a log file shown on failure.
- ``sim_vehicle``: factory fixture starting ``ringrotor-sim vehicle`` with a config built from
  a dict, free ports and a status file; returns a :class:`SimVehicleHandle`.
"""
from __future__ import annotations

import json
import os
import socket
import sys
import time
from pathlib import Path

import pytest

from sim.hil import Placement, Proc, free_port as _free_port, toml_dump

REPO_ROOT = Path(__file__).resolve().parents[2]

# The HIL tests check the stack's logic and timing, and fly the IDEAL plant (sim/plant.py) until
# the planner's gap margins come from the realistic plant's measured tracking (issue 10 §4).
# `RINGROTOR_SIM_PROFILE=realistic pytest tests/hil` runs them on the realistic plant; the sim
# vehicle, `make demo` and the benches default to realistic.
os.environ.setdefault("RINGROTOR_SIM_PROFILE", "ideal")


def free_udp_port() -> int:
    return _free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    return _free_port(socket.SOCK_STREAM)


def wait_until(predicate, timeout_s: float, what: str = "condition", period_s: float = 0.02):
    """Poll ``predicate()`` until it returns a truthy value; fail the test after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        last = predicate()
        if last:
            return last
        time.sleep(period_s)
    pytest.fail(f"timed out after {timeout_s:.1f} s waiting for {what} (last: {last!r})")


to_toml = toml_dump  # test configs use the rig's TOML writer


class ManagedProcess(Proc):
    """A child in its own session/process group (the rig's :class:`sim.hil.Proc`); :meth:`stop`
    leaves nothing behind."""

    def __init__(self, argv: list[str], log_path: Path, env: dict | None = None):
        super().__init__(log_path.stem, argv, log_path, env)

    def output(self, tail: int | None = None) -> str:
        return super().output(tail)


@pytest.fixture
def free_port():
    """Factory fixture: ``free_port()`` → a UDP port free on 127.0.0.1."""
    return free_udp_port


@pytest.fixture
def processes(tmp_path, request):
    """Factory: ``processes("name", argv)`` → a running :class:`ManagedProcess`."""
    started: list[ManagedProcess] = []

    def start(name: str, argv: list[str], env: dict | None = None) -> ManagedProcess:
        p = ManagedProcess(argv, tmp_path / f"{name}.log", env)
        started.append(p)
        return p

    try:
        yield start
    finally:
        failed = getattr(request.node, "rep_call", None) is not None and request.node.rep_call.failed
        for p in reversed(started):
            p.stop()
            if failed:
                sys.stderr.write(f"\n----- {p.log_path.name} -----\n{p.output()[-4000:]}\n")


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, "rep_" + rep.when, rep)


class SimVehicleHandle:
    """A running ``ringrotor-sim vehicle``: ports, status file, process."""

    def __init__(self, process: ManagedProcess, status_path: Path, onboard_port: int, gcs_port: int,
                 config: dict, truth_path: Path, placement: Placement):
        self.process = process
        # the sim pinned and SCHED_RR as the HIL rig places it; a service the test starts takes
        # placement.service_table() (its CPU and scheduling) and calls settle() once the board runs
        self.placement = placement
        self.status_path = status_path
        self.truth_path = truth_path          # the sim's true pose (sim/truth_log.py), for judging tracking
        self.onboard_port = onboard_port      # where the sim sends onboard traffic (the test listens)
        self.gcs_port = gcs_port              # where the sim sends ground-station traffic
        self.config = config

    def status(self) -> dict:
        for _ in range(5):
            try:
                return json.loads(self.status_path.read_text())
            except (FileNotFoundError, json.JSONDecodeError):
                time.sleep(0.01)
        raise AssertionError(f"no readable status file {self.status_path}")

    def wait_status(self, predicate, timeout_s: float, what: str = "status condition") -> dict:
        def check():
            st = self.status()
            return st if predicate(st) else None
        return wait_until(check, timeout_s, what, period_s=0.05)

    def settle(self) -> None:
        """The sim's later threads and its servo board placed too (after the board's pty is up)."""
        self.placement.settle_sim(self.process.pid)

    def truth(self):
        """The sim's true trajectory so far (:class:`sim.truth_log.TruthTrack`)."""
        from sim.truth_log import read_truth_log

        return read_truth_log(self.truth_path)

    def bind_port(self, link: str) -> int:
        """The sim's own UDP port of ``link`` ("onboard" or "gcs")."""
        return self.status()["links"][link]["bind"][1]

    @property
    def onboard_url(self) -> str:
        return f"udpin:127.0.0.1:{self.onboard_port}"

    @property
    def gcs_url_mavsdk(self) -> str:
        return f"udpin://127.0.0.1:{self.gcs_port}"


@pytest.fixture
def sim_vehicle(processes, tmp_path):
    """Factory: ``sim_vehicle({"sim": {...}})`` → a started, ready :class:`SimVehicleHandle`."""
    count = 0

    def start(config: dict | None = None, extra_args: tuple[str, ...] = (), ready_timeout_s: float = 15.0,
              env: dict | None = None, estimate: str = "truth"):
        """``estimate``: "truth" for a sim driven by a test script alone (today's behaviour),
        "ev" when an onboard service forwards mocap (the sim's own default)."""
        nonlocal count
        count += 1
        cfg = {"schema_version": 1, **(config or {})}
        # The tests drive the link themselves, without the service that asks the autopilot for
        # 100 Hz ODOMETRY at start (onboard/mavlink/streams.py): the sim streams it at 100 Hz.
        mav = cfg.setdefault("mavlink", {})
        if "onboard_streams" not in mav:
            mav["onboard_streams"] = {"ODOMETRY": 100.0, "LOCAL_POSITION_NED": 100.0, "ATTITUDE_QUATERNION": 100.0,
                                      "HIGHRES_IMU": 50.0, "SYS_STATUS": 2.0, "BATTERY_STATUS": 2.0,
                                      "EXTENDED_SYS_STATE": 5.0, "ACTUATOR_OUTPUT_STATUS": 10.0,
                                      "HOME_POSITION": 0.5, "NAMED_VALUE_INT": 1.0}
        cfg_path = tmp_path / f"sim_vehicle_{count}.toml"
        cfg_path.write_text(to_toml(cfg))
        status_path = tmp_path / f"sim_status_{count}.json"
        truth_path = tmp_path / f"sim_truth_{count}.csv"
        onboard_port, gcs_port = free_udp_port(), free_udp_port()
        argv = [sys.executable, "-m", "sim.cli", "vehicle", "--config", str(cfg_path), "--status-file",
                str(status_path), "--onboard-port", str(onboard_port), "--gcs-port", str(gcs_port),
                "--truth-log", str(truth_path), "--estimate", estimate, *extra_args]
        if "servo_board" not in cfg.get("sim", {}) and "--servo-board" not in extra_args:
            argv += ["--servo-board", "none"]  # MAVLink-only tests need no board (the default is auto)
        if "mixer" not in cfg.get("autopilot", {}) and "--mixer" not in extra_args:
            argv += ["--mixer", "passthrough"]  # the tests' motor commands are per motor (px4-1.13 would mix them)
        proc = processes(f"sim_vehicle_{count}", argv, env)
        placement = Placement()
        placement.place_sim(proc.pid)
        handle = SimVehicleHandle(proc, status_path, onboard_port, gcs_port, cfg, truth_path, placement)

        def ready():
            if not proc.alive():
                pytest.fail(f"sim vehicle exited early:\n{proc.output()[-3000:]}")
            return status_path.exists()
        wait_until(ready, ready_timeout_s, "the sim vehicle's status file")
        return handle

    return start
