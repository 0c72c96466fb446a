"""``ringrotor-sim bench uart [--baud 921600] [--duration-s 10] [--json]``: the onboard MAVLink link
on a baud-shaped pty (sim/autopilot/uart.py) against loopback UDP.

For each transport a sim vehicle (default streams, no servo board) and an onboard-side client
(:class:`onboard.mavlink.link.MavlinkLink`, as the service) that streams 100 Hz motor commands
and pings the autopilot with COMMAND_LONG at 5 Hz. Reported: the link's load in % of its
bandwidth per direction (over the last 5 s of sim time), the autopilot→onboard queueing +
serialisation latency (enqueue to last byte on the wire), and the COMMAND_LONG → COMMAND_ACK
round trip on each transport (the difference is the latency the serial link adds, both ways).
Results: ``results/bench_uart.json``.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from sim.bench.common import results_dir
from sim.hil import REPO_ROOT, free_port


def add_arguments(p) -> None:
    p.add_argument("--baud", type=int, default=921600, help="serial baud rate (8N1)")
    p.add_argument("--duration-s", type=float, default=10.0, help="streaming time per transport")
    p.add_argument("--json", action="store_true", help="print the results as JSON")


def _run_one(baud: int | None, duration_s: float, workdir: Path) -> dict:
    from onboard.mavlink.config import MavlinkLinkConfig
    from onboard.mavlink.link import MavlinkLink

    status = workdir / f"st_{baud or 'udp'}.json"
    port = free_port()
    argv = [sys.executable, "-m", "sim.cli", "vehicle", "--servo-board", "none", "--mixer", "passthrough",
            "--estimate", "truth",   # a sim used alone: the default streams (ODOMETRY, LOCAL_POSITION_NED, ...)
            "--status-file", str(status), "--gcs-port", str(free_port()), "--onboard-port", str(port)]
    url = f"udpin:127.0.0.1:{port}"
    if baud:
        tty = workdir / "ttyTHS1"
        argv += ["--onboard-serial-baud", str(baud), "--onboard-serial-link", str(tty)]
        url = f"serial:{tty}:{baud}"
    sim = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True)
    try:
        deadline = time.monotonic() + 20.0
        while not status.exists() or (baud and not (workdir / "ttyTHS1").exists()):
            if time.monotonic() > deadline or sim.poll() is not None:
                raise RuntimeError("the sim vehicle did not start")
            time.sleep(0.05)
        rtts = []
        with MavlinkLink(MavlinkLinkConfig(url=url, command_timeout_s=0.5, command_retries=0)) as link:
            link.wait_connected(10.0)
            t0 = time.monotonic()
            next_ping = t0
            while time.monotonic() - t0 < duration_s:
                link.send_motor_commands([0.0, 0.0, 0.0, 0.0])
                now = time.monotonic()
                if now >= next_ping:
                    next_ping = now + 0.2
                    t_send = time.monotonic()
                    link.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, (mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,))
                    rtts.append((time.monotonic() - t_send) * 1000.0)
                time.sleep(max(0.0, 0.01 - (time.monotonic() - now)))
            stats = link.stats()
        st = json.loads(status.read_text())
    finally:
        sim.terminate()
        sim.wait(10)
    rtts.sort()
    out = {"transport": f"serial {baud} baud" if baud else "udp loopback", "url": url,
           "rtt_ms": {"median": round(statistics.median(rtts), 3), "p99": round(rtts[int(0.99 * (len(rtts) - 1))], 3),
                      "n": len(rtts)},
           "rx_messages": stats.rx_messages, "lost_messages": stats.lost_messages,
           "bad": stats.bad_crc + stats.bad_data, "sim_overruns": st["loop"]["overruns"], "sim_steps": st["loop"]["steps"]}
    if baud:
        out["uart"] = st["links"]["onboard"]["uart"]
    return out


def run(args) -> int:
    with tempfile.TemporaryDirectory(prefix="bench-uart-") as tmp:
        rows = [_run_one(None, args.duration_s, Path(tmp)), _run_one(args.baud, args.duration_s, Path(tmp))]
    udp, ser = rows
    result = {"baud": args.baud, "duration_s": args.duration_s, "runs": rows,
              "added_rtt_ms": round(ser["rtt_ms"]["median"] - udp["rtt_ms"]["median"], 3)}
    path = results_dir() / "bench_uart.json"
    path.write_text(json.dumps(result, indent=1))
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    u = ser["uart"]
    print(f"bench uart ({args.baud} baud 8N1 = {u['bytes_per_s']:.0f} B/s, default streams, 100 Hz motor commands):")
    print(f"  load autopilot->onboard {u['load']['tx_pct']} %, onboard->autopilot {u['load']['rx_pct']} % of the line")
    print(f"  autopilot->onboard queue+serialisation latency p50 {u['tx_latency_ms']['p50']} ms, "
          f"p99 {u['tx_latency_ms']['p99']} ms (sim step 2 ms); dropped (buffer full) {u['tx_dropped_full']}, "
          f"lost at the receiver {u['lost_at_receiver_bytes']} B")
    for r in rows:
        print(f"  {r['transport']:>22}: COMMAND_LONG->ACK round trip median {r['rtt_ms']['median']} ms, "
              f"p99 {r['rtt_ms']['p99']} ms ({r['rtt_ms']['n']} pings); {r['rx_messages']} messages, "
              f"{r['lost_messages']} lost; sim overruns {r['sim_overruns']}/{r['sim_steps']}")
    print(f"  added round trip: {result['added_rtt_ms']} ms  -> {os.path.relpath(path)}")
    return 0
