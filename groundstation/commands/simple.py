"""``morph VEHICLE SIZE``, ``grasp VEHICLE ...``, ``abort VEHICLE``: one-step missions.

Exit 0 when accepted (with ``--wait``: completed), 1 rejected/failed/aborted, 2 bad input.
"""
from __future__ import annotations

import argparse
import time

from groundstation import common
from groundstation.follow import send_and_follow
from onboard.interface.schemas import Abort, EventKind, Grasp, Mission, Morph, Release


def _add_vehicle(p: argparse.ArgumentParser) -> None:
    p.add_argument("vehicle", type=common.vehicle_id, help="vehicle id")


def _add_common(p: argparse.ArgumentParser, wait: bool = True) -> None:
    common.add_common(p)
    if wait:
        p.add_argument("--wait", action="store_true", help="follow the mission to its end")


def add_morph_arguments(p: argparse.ArgumentParser) -> None:
    _add_vehicle(p)
    p.add_argument("size_m", type=common.finite_float, metavar="SIZE", help="size in m (0.284 .. 0.414)")
    _add_common(p)


def add_grasp_arguments(p: argparse.ArgumentParser) -> None:
    _add_vehicle(p)
    p.add_argument("--at", type=common.finite_float, nargs=3, required=True, metavar=("X", "Y", "Z"),
                   help="the object's COG, ENU m")
    p.add_argument("--object", dest="object_id", help="catalogue id (e.g. express_box)")
    p.add_argument("--dimensions-m", type=common.finite_float, nargs=3, metavar=("DX", "DY", "DZ"))
    p.add_argument("--mass-kg", type=common.finite_float)
    p.add_argument("--inertia-kg-m2", type=common.finite_float, nargs=3, metavar=("JXX", "JYY", "JZZ"))
    p.add_argument("--release-at", type=common.finite_float, nargs=3, metavar=("X", "Y", "Z"),
                   help="then release the object there")
    _add_common(p)


def add_abort_arguments(p: argparse.ArgumentParser) -> None:
    _add_vehicle(p)
    _add_common(p, wait=False)


def morph(args: argparse.Namespace) -> int:
    """``ringrotor-gs morph VEHICLE SIZE``."""
    return _send(args, "morph", Mission(f"morph-{time.strftime('%H%M%S')}", [Morph(args.size_m)]))


def abort(args: argparse.Namespace) -> int:
    """``ringrotor-gs abort VEHICLE``."""
    return _send(args, "abort", Mission(f"abort-{time.strftime('%H%M%S')}", [Abort()]))


def grasp(args: argparse.Namespace) -> int:
    """``ringrotor-gs grasp VEHICLE --at X Y Z [...]``, optionally followed by a release."""
    steps = [Grasp(tuple(args.at), object_id=args.object_id,
                   dimensions_m=tuple(args.dimensions_m) if args.dimensions_m else None,
                   mass_kg=args.mass_kg,
                   inertia_kg_m2=tuple(args.inertia_kg_m2) if args.inertia_kg_m2 else None)]
    if args.release_at:
        steps.append(Release(tuple(args.release_at)))
    return _send(args, "grasp", Mission(f"grasp-{time.strftime('%H%M%S')}", steps))


def _send(args: argparse.Namespace, verb: str, mission: Mission) -> int:
    wait = getattr(args, "wait", False)
    with common.open_station(args) as gs:
        outcome = send_and_follow(gs, args.vehicle, mission, timeout_s=args.timeout_s,
                                  finish_timeout_s=120.0 if wait else None)
    if outcome.kind == EventKind.MISSION_REJECTED:
        print(f"{verb} rejected by {args.vehicle}:")
        for r in outcome.reply.reasons:
            print(f"  - {r}")
        return 1
    print(f"{verb} {mission.mission_id}: {outcome.kind.value.removeprefix('mission_')}")
    return 0 if outcome.kind in (EventKind.MISSION_ACCEPTED, EventKind.MISSION_COMPLETED) else 1
