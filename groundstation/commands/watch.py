"""``watch [VEHICLE]``: live dashboard (pose, size, thrusts, battery, mission progress)."""
from __future__ import annotations

import argparse
import threading
import time

from rich.console import Console
from rich.live import Live

from groundstation import common
from groundstation.ui import dashboard
from onboard.errors import LinkTimeout
from onboard.interface.schemas import Event, Telemetry


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("vehicle", type=common.vehicle_id, nargs="?", help="vehicle id (default: all)")
    common.add_common(p)
    p.add_argument("--once", action="store_true",
                   help="print one snapshot after the first telemetry (within --timeout-s) and exit")
    p.add_argument("--duration-s", type=common.positive_float, help="exit after this long")
    p.add_argument("--rate-hz", type=common.positive_float, default=10.0, help="refresh rate")


def run(args: argparse.Namespace) -> int:
    latest: dict[str, tuple[float, Telemetry]] = {}
    events: list[Event] = []
    lock = threading.Lock()
    first = threading.Event()

    def on_tel(t: Telemetry) -> None:
        with lock:
            latest[t.vehicle_id] = (time.monotonic(), t)
        first.set()

    def on_evt(e: Event) -> None:
        with lock:
            events.append(e)
            del events[:-50]

    def view():
        with lock:
            return dashboard(dict(latest), list(events))

    console = Console()
    with common.open_station(args) as gs:
        gs.subscribe_telemetry(args.vehicle, on_tel)
        gs.subscribe_events(args.vehicle, on_evt)
        if args.once:
            if not first.wait(args.timeout_s):
                who = args.vehicle or "any vehicle"
                raise LinkTimeout(f"no telemetry from {who} within {args.timeout_s:g} s")
            console.print(view())
            return 0
        end = time.monotonic() + args.duration_s if args.duration_s else float("inf")
        with Live(view(), console=console, refresh_per_second=args.rate_hz) as live:
            while time.monotonic() < end:
                time.sleep(min(1.0 / args.rate_hz, max(end - time.monotonic(), 0.0)))
                live.update(view())
    return 0
