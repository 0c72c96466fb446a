"""``ringrotor-sim``: the simulated vehicle, the closed-loop simulator and the benchmarks."""
from __future__ import annotations

from onboard.clitools import run_cli

COMMANDS = {
    "vehicle": "sim.vehicle|run the real-time simulated vehicle (MAVLink autopilot + servo board pty)",
    "demo": "sim.demo|the quickstart demo",
    "servo-board": "sim.servo_board.cli|run only the simulated servo board on a pty",
    "bench": {
        "tracking": "sim.bench.tracking|reproduce Table III: figure-8 tracking while morphing",
        "solver": "sim.bench.solver|NMPC / PID / LQR step-time distributions",
        "hil": "sim.bench.hil|60 s HIL flight: jitter, deadline misses, latency, CPU",
        "zenoh": "sim.bench.zenoh|mission round trip and telemetry throughput over Zenoh",
        "soak": "sim.bench.soak|repeat HIL missions for N minutes: memory, CPU, misses, reconnects",
        "uart": "sim.bench.uart|the onboard link on a baud-shaped pty vs UDP: load %, latency",
    },
}


def main(argv=None) -> int:
    return run_cli("ringrotor-sim", COMMANDS, argv, role="sim")


if __name__ == "__main__":
    raise SystemExit(main())
