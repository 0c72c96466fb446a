"""``fleet``: the vehicles present now (liveliness), with a line of telemetry each."""
from __future__ import annotations

import argparse
import threading
import time

from groundstation import common
from onboard.interface.schemas import Telemetry


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_common(p, timeout_s=1.0)


def run(args: argparse.Namespace) -> int:
    latest: dict[str, Telemetry] = {}
    lock = threading.Lock()

    def keep(t: Telemetry) -> None:
        with lock:
            latest[t.vehicle_id] = t

    with common.open_station(args) as gs:
        gs.subscribe_telemetry(None, keep)
        ids = gs.vehicles(timeout_s=args.timeout_s)
        deadline = time.monotonic() + min(args.timeout_s, 1.0)
        while time.monotonic() < deadline and not set(ids) <= set(latest):
            time.sleep(0.02)
    if not ids:
        print("no vehicle found")
        return 0
    with lock:
        for vid in ids:
            t = latest.get(vid)
            if t is None:
                print(f"{vid:16s} alive  (no telemetry yet)")
                continue
            print(f"{vid:16s} alive  battery {100 * t.battery.remaining_frac:3.0f} %  "
                  f"size {t.size_m:.3f} m  mission {t.mission.mission_id or '-'} "
                  f"[{t.mission.state.value}]")
    return 0
