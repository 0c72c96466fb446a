"""``mission run VEHICLE FILE`` and ``mission check FILE``.

Exit codes: 0 success (or a valid file); 1 the mission failed, was aborted or rejected (or
``check`` found it invalid); 2 bad input (unreadable, not TOML, malformed, non-finite numbers,
too many steps or too large: ``run`` does not send it) or a link failure (one-line error).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from groundstation import common
from groundstation.follow import send_and_follow
from groundstation.ui import MissionProgress
from onboard.errors import ConfigError, MissionRejected
from onboard.interface.missionfile import load_mission_file
from onboard.interface.schemas import EventKind
from onboard.interface.validation import MissionContext, check_mission, input_errors


def add_run_file_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("vehicle", type=common.vehicle_id, help="vehicle id")
    p.add_argument("file", type=Path, help="mission TOML file")
    common.add_common(p)
    p.add_argument("--finish-timeout-s", type=common.positive_float, default=None,
                   help="give up following after this long (default: 2 x estimate + 30 s)")
    p.add_argument("--no-follow", action="store_true", help="return after the reply")


def add_check_file_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="mission TOML file")
    common.add_config_option(p)
    p.add_argument("--start-enu-m", type=common.finite_float, nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=("X", "Y", "Z"), help="where the mission starts (default origin)")
    p.add_argument("--battery-frac", type=common.fraction, default=1.0,
                   help="battery remaining at the start, 0..1 (default 1)")


def _load(path: Path):
    """(mission, None) or (None, reasons)."""
    try:
        return load_mission_file(path), None
    except MissionRejected as exc:
        return None, exc.reasons


def _print_reasons(title: str, reasons: list[str]) -> None:
    print(title)
    for r in reasons:
        print(f"  - {r}")


def check_file(args: argparse.Namespace) -> int:
    """``ringrotor-gs mission check FILE``: validate offline."""
    cfg = common.settings(args)
    mission, reasons = _load(args.file)
    if mission is not None:
        ctx = MissionContext(pos_enu_m=tuple(args.start_enu_m), battery_frac=args.battery_frac,
                             airborne=args.start_enu_m[2] > 0.05, size_m=cfg.limits.size_max_m)
        reasons, est = check_mission(mission, cfg.limits, cfg.geofence, ctx)
    if reasons:
        _print_reasons(f"{args.file}: REJECTED", reasons)
        return 1
    print(f"{args.file}: OK  mission {mission.mission_id!r}, {len(mission.steps)} steps, "
          f"~{est.duration_s:.0f} s, ~{100 * est.battery_frac_used:.0f} % battery")
    return 0


def run_file(args: argparse.Namespace) -> int:
    """``ringrotor-gs mission run VEHICLE FILE``: send it and follow it to its end."""
    cfg = common.settings(args)
    mission, reasons = _load(args.file)
    if mission is not None:
        reasons = input_errors(mission, cfg.limits)
    if reasons:  # nothing a vehicle's state could make valid: bad input
        raise ConfigError(f"{args.file}: not sent: {'; '.join(reasons)}")
    _, est = check_mission(mission, cfg.limits, cfg.geofence)
    finish_s = None if args.no_follow else (args.finish_timeout_s or 2 * est.duration_s + 30.0)
    with common.open_station(args) as gs, MissionProgress(mission) as ui:
        outcome = send_and_follow(gs, args.vehicle, mission, timeout_s=args.timeout_s,
                                  finish_timeout_s=finish_s, on_status=ui.status,
                                  on_event=ui.event)
    if outcome.kind == EventKind.MISSION_REJECTED:
        _print_reasons(f"mission {mission.mission_id!r} REJECTED by {args.vehicle}",
                       outcome.reply.reasons)
        return 1
    print(f"mission {mission.mission_id!r}: {outcome.kind.value.removeprefix('mission_')}"
          + (f" ({outcome.message})" if outcome.message else ""))
    return 0 if outcome.kind in (EventKind.MISSION_COMPLETED, EventKind.MISSION_ACCEPTED) else 1
