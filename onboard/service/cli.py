"""``ringrotor-onboard run --config FILE``: the onboard service.

Opens the MAVLink link (waits for the autopilot, with a timeout), the servo link, the Zenoh
endpoint and the flight log; builds (or loads from the cache) the NMPC; then runs the control
loop (a step per state estimate) until SIGINT/SIGTERM, after which everything is closed in
reverse order. ``[service]`` CPU affinity and scheduling are applied first, where permitted.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="service TOML (see config/onboard.example.toml)")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this long (tests, benches)")
    p.add_argument("--mavlink-url", default=None, help="override [mavlink] url")
    p.add_argument("--servo-url", default=None, help="override [servo] url")
    p.add_argument("--autostart", choices=("none", "builtin"), default=None, help="override [mission] autostart")
    p.add_argument("--mission", default=None, metavar="FILE.toml",
                   help="fly this mission file at start (validated like a ground-station mission)")
    p.add_argument("--exit-when-done", action="store_true",
                   help="stop once the start mission has ended and the vehicle is disarmed (exit 0 completed, 1 otherwise)")
    p.add_argument("--log-dir", default=None, help="override [log] dir")
    p.add_argument("--status-file", default=None, help="write loop statistics as JSON here at exit")


def run(args) -> int:
    from onboard.service.config import load_service_config
    from onboard.service.runtime import Service

    from onboard.service.realtime import apply_process_settings

    cfg = load_service_config(args.config)
    # Before any thread starts: the threads made later inherit the CPUs and the policy.
    process = apply_process_settings(cfg.service.cpu_affinity, cfg.service.sched_policy, cfg.service.sched_priority)
    (log.info if process.granted else log.warning)("process: %s", process.summary())
    mission = None
    if args.mission:
        from onboard.interface.missionfile import load_mission_file

        mission = load_mission_file(args.mission)  # bad files fail here, before any link opens
    service = Service(cfg, mavlink_url=args.mavlink_url, servo_url=args.servo_url, autostart=args.autostart,
                      mission=mission,
                      log_dir=args.log_dir, progress=lambda msg: print(f"[solver] {msg}", file=sys.stderr))
    service.process = process

    def on_signal(signum, _frame):
        log.info("signal %d: stopping", signum)
        service.stop()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
    try:
        service.open()
        print(f"ringrotor-onboard: {cfg.vehicle_id} running ({service.describe()}; {process.summary()})",
              file=sys.stderr, flush=True)
        service.run(args.duration_s, exit_when_done=args.exit_when_done)
    finally:
        service.close()
        if args.status_file:
            service.write_status(args.status_file)
    if args.exit_when_done:
        return 0 if service.mission_state() == "completed" else 1
    return 0
