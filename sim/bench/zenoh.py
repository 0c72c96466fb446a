"""``ringrotor-sim bench zenoh``: mission-accept round trip and fleet telemetry throughput.

Vehicles run in separate processes (multiprocessing ``spawn``: zenoh must not be forked),
loopback TCP, scouting and shared memory off. Results go to ``results/bench_zenoh.json``:
``mission_rtt_ms {median, p99, max, queries}`` and ``telemetry {vehicles, rate_hz, duration_s,
sent, received, received_per_s, loss_frac}``. ``--quick`` runs small counts in a few seconds.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
import threading
import time
from pathlib import Path

from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from onboard.clitools import positive_float, positive_int
from onboard.comms import GroundStation, VehicleEndpoint, free_tcp_port, loopback_config
from onboard.errors import LinkError
from onboard.interface import Goto, Land, Mission, MissionReply, Takeoff, Telemetry
from sim.bench.common import results_dir

MISSION = Mission("bench", [Takeoff(1.0), Goto((1.0, 0.0, 1.0)), Land()])


FULL = {"queries": 500, "vehicles": 10, "rate_hz": 50.0, "duration_s": 5.0, "warmup": 20}
QUICK = {"queries": 30, "vehicles": 2, "rate_hz": 20.0, "duration_s": 1.0, "warmup": 5}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.add_argument("--out", type=Path, default=None,
                   help="results file (default results/bench_zenoh.json, or $RINGROTOR_RESULTS_DIR)")
    p.add_argument("--quick", action="store_true",
                   help=f"small counts, a few seconds: {', '.join(f'{k}={v}' for k, v in QUICK.items())}")
    p.add_argument("--queries", type=positive_int, help=f"mission round trips to time (default {FULL['queries']})")
    p.add_argument("--vehicles", type=positive_int, help=f"default {FULL['vehicles']}")
    p.add_argument("--rate-hz", type=positive_float, help=f"telemetry rate of each vehicle (default {FULL['rate_hz']:g})")
    p.add_argument("--duration-s", type=positive_float, help=f"telemetry phase length (default {FULL['duration_s']:g})")


def _config(port: int | None, connect_ports=()):
    return loopback_config(port, tuple(connect_ports), shared_memory=False)


def _serve_vehicles(ports, rate_hz, duration_s, ready, start, stop, results) -> None:
    """Child process: one VehicleEndpoint (own session) per port; publish on ``start``."""
    import logging

    logging.basicConfig(level=logging.ERROR)  # e.g. "ground station lost" between phases
    eps = []
    try:
        for i, port in enumerate(ports):
            vid = f"bench{i:02d}"
            eps.append(VehicleEndpoint(vid, _config(port),
                                       lambda m, vid=vid: MissionReply(True, m.mission_id, [], vid),
                                       lambda e: None))
        ready.set()
        if start.wait(60.0) and rate_hz > 0:
            sent = [0] * len(eps)
            period = 1.0 / rate_hz
            t0 = time.monotonic()
            k = 0
            while time.monotonic() - t0 < duration_s and not stop.is_set():
                k += 1
                for i, ep in enumerate(eps):
                    ep.publish_telemetry(Telemetry(ep.vehicle_id, time.monotonic()))
                    sent[i] += 1
                time.sleep(max(0.0, t0 + k * period - time.monotonic()))
            results.put(sent)
        stop.wait(60.0)
    finally:
        for ep in eps:
            ep.close()


class _Children:
    """Spawned vehicle processes, always stopped and joined."""

    def __init__(self):
        self.ctx = mp.get_context("spawn")
        self.procs, self.stops = [], []

    def start(self, ports, rate_hz=0.0, duration_s=0.0):
        ready, start, stop = self.ctx.Event(), self.ctx.Event(), self.ctx.Event()
        results = self.ctx.Queue()
        proc = self.ctx.Process(target=_serve_vehicles,
                                args=(ports, rate_hz, duration_s, ready, start, stop, results))
        proc.start()
        self.procs.append(proc)
        self.stops += [start, stop]  # close() sets both: a child may still wait for start
        if not ready.wait(30.0):
            raise LinkError("bench vehicles did not start within 30 s")
        return start, results

    def close(self):
        """Stop and join every child started so far (the next phase gets the CPU to itself)."""
        for event in self.stops:
            event.set()
        for p in self.procs:
            p.join(10.0)
            if p.is_alive():
                p.terminate()
                p.join(5.0)
        self.procs, self.stops = [], []


def _wait_fleet(gs: GroundStation, n: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len(gs.vehicles(0.5)) < n:
        if time.monotonic() > deadline:
            raise LinkError(f"only {len(gs.vehicles(0.5))} of {n} bench vehicles reachable")
        time.sleep(0.05)


def _percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


def bench_round_trip(children: _Children, n: int, progress: Progress, warmup: int = 20) -> dict:
    port = free_tcp_port()
    children.start([port])
    with GroundStation(_config(None, [port])) as gs:
        _wait_fleet(gs, 1)
        for _ in range(warmup):
            gs.send_mission("bench00", MISSION, timeout_s=2.0)
        task = progress.add_task("mission round trips", total=n)
        rtt_ms = []
        for _ in range(n):
            t0 = time.perf_counter()
            reply = gs.send_mission("bench00", MISSION, timeout_s=2.0)
            rtt_ms.append((time.perf_counter() - t0) * 1e3)
            assert reply.accepted
            progress.advance(task)
            time.sleep(0.002)
    return {"queries": n, "median": statistics.median(rtt_ms),
            "p99": _percentile(rtt_ms, 0.99), "max": max(rtt_ms)}


def bench_telemetry(children: _Children, vehicles: int, rate_hz: float, duration_s: float,
                    progress: Progress) -> dict:
    ports = [free_tcp_port() for _ in range(vehicles)]
    start, results = children.start(ports, rate_hz, duration_s)
    counts: dict[str, int] = {}
    lock = threading.Lock()

    def count(t: Telemetry) -> None:
        with lock:
            counts[t.vehicle_id] = counts.get(t.vehicle_id, 0) + 1

    with GroundStation(_config(None, ports)) as gs:
        _wait_fleet(gs, vehicles)
        gs.subscribe_telemetry(None, count)
        time.sleep(1.0)  # let the subscription reach every vehicle (declaration race)
        task = progress.add_task(f"telemetry {vehicles} x {rate_hz:g} Hz", total=duration_s)
        t0 = time.monotonic()
        start.set()
        while (elapsed := time.monotonic() - t0) < duration_s:
            progress.update(task, completed=elapsed)
            time.sleep(0.1)
        sent = results.get(timeout=30.0)
        time.sleep(0.5)  # drain
        progress.update(task, completed=duration_s)
        with lock:
            received = sum(counts.values())
    total = sum(sent)
    return {"vehicles": vehicles, "rate_hz": rate_hz, "duration_s": duration_s,
            "sent": total, "received": received, "received_per_s": received / duration_s,
            "loss_frac": max(0.0, 1.0 - received / total) if total else 0.0}


def run(args: argparse.Namespace) -> int:
    base = QUICK if args.quick else FULL
    cfg = {k: getattr(args, k, None) or v for k, v in base.items()}
    out = args.out or results_dir() / "bench_zenoh.json"
    console = Console(stderr=True)
    children = _Children()
    try:
        with Progress(console=console, transient=True) as progress:
            rtt = bench_round_trip(children, cfg["queries"], progress, cfg["warmup"])
            children.close()
            tel = bench_telemetry(children, cfg["vehicles"], cfg["rate_hz"], cfg["duration_s"],
                                  progress)
    finally:
        children.close()
    result = {"bench": "zenoh", "quick": args.quick, "python": sys.version.split()[0],
              "mission_rtt_ms": rtt, "telemetry": tel, "unix_time": time.time()}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    table = Table(title="Zenoh loopback (separate processes, shared memory off)")
    table.add_column("measure")
    table.add_column("value", justify="right")
    table.add_row("mission accept round trip, median", f"{rtt['median']:.3f} ms")
    table.add_row("mission accept round trip, p99", f"{rtt['p99']:.3f} ms")
    table.add_row(f"telemetry received ({tel['vehicles']} vehicles x {tel['rate_hz']:g} Hz)",
                  f"{tel['received_per_s']:.0f} msg/s")
    table.add_row("telemetry loss", f"{100 * tel['loss_frac']:.2f} %")
    Console().print(table)
    print(f"written {out}")
    return 0
