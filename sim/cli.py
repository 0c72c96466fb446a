"""``ringrotor-sim``: the simulated vehicle, the closed-loop simulator and the benchmarks."""
from __future__ import annotations

from onboard.clitools import run_cli

COMMANDS = {
    "vehicle": "sim.vehicle:run|run the real-time simulated vehicle (MAVLink autopilot + servo board pty)",
    "demo": "sim.demo:run|the quickstart demo",
    "servo-board": "sim.servo_board.cli:run|run only the simulated servo board on a pty",
    "bench": {
        "table3": "sim.bench.table3:run|Table III from physics: figure-8 tracking while morphing, realistic plant, N seeds",
        "tracking": "sim.bench.table3:run|alias of table3",
        "morph": "sim.bench.morph:run|frozen vs morph-aware horizon: expand S->L after the slot, in a tight turn",
        "crosscheck": "sim.bench.crosscheck:run|the realistic plant against RotorPy (open and closed loop, 5 s)",
        "solver": "sim.bench.solver:run|NMPC / PID / LQR step-time distributions",
        "hil": "sim.bench.hil:run|60 s HIL flight: jitter, deadline misses, latency, CPU",
        "zenoh": "sim.bench.zenoh:run|mission round trip and telemetry throughput over Zenoh",
        "soak": "sim.bench.soak:run|repeat HIL missions for N minutes: memory, CPU, misses, reconnects",
        "loop": "sim.bench.loop:run|the onboard control loop alone in real time: latency, step time, misses",
        "uart": "sim.bench.uart:run|the onboard link on a baud-shaped pty vs UDP: load %, latency",
        "state-source": "sim.bench.state_source:run|the HIL morph hop on the onboard fusion vs the autopilot estimate: truth tracking",
        "mocap": "sim.bench.mocap:run|mocap → ODOMETRY → the autopilot's EV fusion: latency, estimate error",
        "gap": "sim.bench.gap:run|the paper's slot and hole over seeds, props included: collisions, clearance, tracking margin",
    },
}


def main(argv=None) -> int:
    return run_cli("ringrotor-sim", COMMANDS, argv, role="sim")


if __name__ == "__main__":
    raise SystemExit(main())
