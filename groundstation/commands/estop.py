"""``estop [VEHICLE]``: every vehicle (or one) stops at once; waits for acknowledgements.

Exit 0 when every vehicle present acknowledged, 1 otherwise.
"""
from __future__ import annotations

import argparse

from groundstation import common


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("vehicle", type=common.vehicle_id, nargs="?", help="vehicle id (default: ALL vehicles)")
    p.add_argument("--reason", default="operator e-stop")
    common.add_common(p)


def run(args: argparse.Namespace) -> int:
    with common.open_station(args) as gs:
        acked, expected = gs.estop_confirmed(args.vehicle, args.reason, timeout_s=args.timeout_s)
    target = args.vehicle or "all vehicles"
    print(f"e-stop sent to {target}; acknowledged by: {', '.join(sorted(acked)) or 'none'}")
    missing = expected - acked
    if missing:
        print(f"NO acknowledgement from: {', '.join(sorted(missing))}")
    return 0 if acked and not missing else 1
