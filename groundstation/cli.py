"""``ringrotor-gs``: the operator's ground station. Never imports casadi."""
from __future__ import annotations

from onboard.clitools import run_cli

COMMANDS = {
    "fleet": "groundstation.commands.fleet|list the vehicles present (Zenoh liveliness)",
    "watch": "groundstation.commands.watch|live dashboard of one vehicle",
    "morph": "groundstation.commands.simple|command a size",
    "grasp": "groundstation.commands.simple|grasp an object",
    "abort": "groundstation.commands.simple|abort the running mission",
    "estop": "groundstation.commands.estop|emergency stop: every vehicle obeys at once",
    "mission": {
        "run": "groundstation.commands.mission|send a mission file and follow it to completion",
        "check": "groundstation.commands.mission|validate a mission file offline",
    },
    "view": "groundstation.commands.view|the flight in Foxglove: live WebSocket relay of the fleet, or a flight log",
    "log": {
        "plot": "groundstation.commands.logplot|plot an MCAP flight log to PNGs",
    },
    "kill": "groundstation.commands.safety|MAVSDK safety link: kill the motors",
    "land": "groundstation.commands.safety|MAVSDK safety link: land",
}


def main(argv=None) -> int:
    return run_cli("ringrotor-gs", COMMANDS, argv, role="gs")


if __name__ == "__main__":
    raise SystemExit(main())
