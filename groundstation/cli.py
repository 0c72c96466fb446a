"""``ringrotor-gs``: the operator's ground station. Never imports casadi."""
from __future__ import annotations

from onboard.clitools import run_cli

COMMANDS = {
    "fleet": "groundstation.commands.fleet:run|list the vehicles present (Zenoh liveliness)",
    "watch": "groundstation.commands.watch:run|live dashboard of one vehicle",
    "morph": "groundstation.commands.simple:morph|command a size",
    "grasp": "groundstation.commands.simple:grasp|grasp an object",
    "abort": "groundstation.commands.simple:abort|abort the running mission",
    "estop": "groundstation.commands.estop:run|emergency stop: every vehicle obeys at once",
    "mission": {
        "run": "groundstation.commands.mission:run_file|send a mission file and follow it to completion",
        "check": "groundstation.commands.mission:check_file|validate a mission file offline",
    },
    "router": "groundstation.commands.router:run|the fleet's Zenoh router: default-deny access rules, mTLS",
    "view": "groundstation.commands.view:run|the flight in Foxglove: live WebSocket relay of the fleet, or a flight log",
    "log": {
        "plot": "groundstation.commands.logplot:run|plot an MCAP flight log to PNGs",
    },
    "kill": "groundstation.commands.safety:kill|MAVSDK safety link: kill the motors",
    "land": "groundstation.commands.safety:land|MAVSDK safety link: land",
}


def main(argv=None) -> int:
    return run_cli("ringrotor-gs", COMMANDS, argv, role="gs")


if __name__ == "__main__":
    raise SystemExit(main())
