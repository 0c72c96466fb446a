"""``ringrotor-onboard``: the onboard service's command line."""
from __future__ import annotations

from onboard.clitools import run_cli

COMMANDS = {
    "model": "onboard.model.cli:run|print the vehicle model (mass, inertia, COG, allocation) at a size",
    "run": "onboard.service.cli:run|run the onboard service (control loop, links, missions)",
    "check": "onboard.service.check:run|preflight: links reachable, firmware version, solver cache, config",
    "build-solver": "onboard.control.nmpc.cli:run|generate and compile the NMPC solver into the cache",
}


def main(argv=None) -> int:
    return run_cli("ringrotor-onboard", COMMANDS, argv, role="onboard")


if __name__ == "__main__":
    raise SystemExit(main())
