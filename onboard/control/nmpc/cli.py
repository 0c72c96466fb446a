"""``ringrotor-onboard build-solver``: build the NMPC solver cache ahead of time."""
from __future__ import annotations

import argparse
import sys

from onboard.control.nmpc.config import NmpcConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="the service config (schema_version: its resolved [nmpc], period from "
                        "[control].rate_hz, its vehicle model) or any TOML file with an [nmpc] section "
                        "(default: built-in Table II values)")
    parser.add_argument("--cache-dir", help="cache directory (default: $RINGROTOR_CACHE_DIR/nmpc or ~/.cache/ringrotor/nmpc)")
    parser.add_argument("--opt", default=None, help="override the optimisation flags, e.g. '-O3 -march=native'")


def run(args: argparse.Namespace) -> int:
    from onboard.control.nmpc.problem import NmpcProblem
    from onboard.control.nmpc.solver import build_rti
    from onboard.model import VehicleModel

    model = VehicleModel.default()
    config = NmpcConfig()
    if args.config:
        from onboard.interface.missionfile import read_toml

        if "schema_version" in read_toml(args.config):   # the service's own file: exactly what it will load
            from onboard.service.config import load_service_config

            service = load_service_config(args.config)
            config = service.nmpc
            if service.vehicle_model:
                model = VehicleModel.from_toml(service.vehicle_model)
        else:
            config = NmpcConfig.from_toml(args.config)
    if args.opt:
        config = config.replace(opt_flags=tuple(args.opt.split()))
    problem = NmpcProblem(config, model.spin_ccw)
    result = build_rti(problem, args.cache_dir, progress=lambda msg: print(msg, file=sys.stderr, flush=True))
    state = "built" if result.compiled else "already in the cache"
    print(f"NMPC solver {state}: {result.path}")
    return 0
