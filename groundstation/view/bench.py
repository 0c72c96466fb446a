"""``ringrotor-gs view --bench``: what the Foxglove view costs.

1. The live relay at N vehicles x R Hz: this process runs the relay exactly as ``ringrotor-gs
   view`` does (a passive GroundStation subscriber, FleetRelay, foxglove-sdk's WebSocket server);
   a child process publishes synthetic telemetry for N vehicles over Zenoh on loopback, another
   child is a Foxglove WebSocket client subscribed to every channel. The relay process's CPU is
   measured over the steady part of the run (psutil), with the end-to-end latency publisher ->
   client (the synthetic ``t_s`` is the publisher's wall clock).
2. With ``--log FILE.mcap``: the share of a flight log taken by the 3D scene: the log is rewritten
   twice with the service's own chunking (a chunk every 0.5 s of log time, zstd), with and
   without the scene's channels, and the sizes compared (MB, MB per minute of flight, %).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

SCENE_TOPICS = ("/tf", "/scene", "/path", "/world", "/log", "/tracking", "/limits", "/mission_status")


# ----------------------------------------------------------------------------- children
def publish(connect: str, vehicles: int, rate_hz: float, duration_s: float) -> None:
    """Synthetic telemetry: each vehicle flies a circle, morphs, with a 6-point path ahead."""
    import zenoh

    from onboard.comms.config import loopback_config, open_session
    from onboard.interface import keys
    from onboard.interface.schemas import MissionStatus, PayloadState, Pose, Telemetry, encode

    port = int(connect.rsplit(":", 1)[1])
    session = open_session(loopback_config(None, (port,), mode="client"))
    try:
        pubs = [session.declare_publisher(keys.telemetry(f"bench{i:02d}"),
                                          congestion_control=zenoh.CongestionControl.DROP) for i in range(vehicles)]
        t0 = time.monotonic()
        n = 0
        while (t := time.monotonic() - t0) < duration_s:
            for i, pub in enumerate(pubs):
                a = 0.5 * t + i
                pos = (2 * math.cos(a) + 3 * i, 2 * math.sin(a), 1.0)
                ahead = [(2 * math.cos(a + k * 0.1) + 3 * i, 2 * math.sin(a + k * 0.1), 1.0) for k in range(6)]
                tel = Telemetry(vehicle_id=f"bench{i:02d}", t_s=time.time(),
                                pose=Pose(pos, (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))),
                                size_m=0.35 + 0.06 * math.sin(t), size_target_m=0.35, thrusts_n=(4.1, 4.0, 4.2, 4.1),
                                payload=PayloadState(), mission=MissionStatus(mission_id="bench", step_name="figure8"),
                                path_ahead_enu_m=ahead)
                pub.put(encode(tel))
            n += 1
            time.sleep(max(0.0, t0 + n / rate_hz - time.monotonic()))
    finally:
        session.close()


def client(url: str, duration_s: float) -> None:
    """Subscribe to everything; print counts, bytes and the publisher -> client latency."""
    import numpy as np

    from groundstation.view.wsclient import FoxgloveClient

    counts: dict[str, int] = {}
    lat: list[float] = []
    deadline = time.monotonic() + 30
    while True:
        try:
            c = FoxgloveClient(url)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)

    def on_message(topic, log_time, payload, rx):
        counts[topic] = counts.get(topic, 0) + 1
        if topic.endswith("/state") and topic.count("/") == 2:
            lat.append(rx - json.loads(payload)["t_s"])

    with c:
        end = time.monotonic() + duration_s
        c.run(on_message, lambda: time.monotonic() > end)
        out = {"messages": c.messages, "bytes": c.bytes_rx, "topics": len(counts),
               "latency_ms_median": float(np.median(lat) * 1e3) if lat else None,
               "latency_ms_p99": float(np.percentile(lat, 99) * 1e3) if lat else None}
    print(json.dumps(out), flush=True)


# ----------------------------------------------------------------------------- relay bench
def relay_bench(vehicles: int, rate_hz: float, duration_s: float, bind: str = "127.0.0.1") -> dict:
    import foxglove
    import psutil

    from groundstation.view.live import FleetRelay, Publisher
    from onboard.comms.config import free_tcp_port, loopback_config
    from onboard.comms.station import GroundStation
    from onboard.model import VehicleModel

    zport, wport = free_tcp_port(), free_tcp_port()
    ctx = foxglove.Context()
    server = foxglove.start_server(name="bench", host=bind, port=wport, context=ctx)
    pub = Publisher(ctx)
    relay = FleetRelay(pub, VehicleModel.default())
    me = psutil.Process()
    children = []
    try:
        with GroundStation(loopback_config(zport), "bench", announce=False) as gs:
            gs.subscribe_telemetry(None, relay.on_telemetry)
            run_s = duration_s + 3.0
            children.append(subprocess.Popen([sys.executable, "-m", "groundstation.view.bench", "client",
                                              f"ws://127.0.0.1:{wport}", str(run_s)], stdout=subprocess.PIPE, text=True))
            time.sleep(1.0)   # the client connects; channels appear as the first telemetry arrives
            children.append(subprocess.Popen([sys.executable, "-m", "groundstation.view.bench", "publish",
                                              f"tcp/127.0.0.1:{zport}", str(vehicles), str(rate_hz), str(run_s)]))
            time.sleep(2.5)   # warm-up: sessions connected, every channel advertised and subscribed
            cpu0, t0, h0, p0 = me.cpu_times(), time.monotonic(), relay.handled, pub.published
            for i in range(int(duration_s)):
                time.sleep(1.0)
                print(f"\r[bench] relay: {i + 1}/{int(duration_s)} s", end="", file=sys.stderr, flush=True)
            print(file=sys.stderr)
            cpu1, t1, h1, p1 = me.cpu_times(), time.monotonic(), relay.handled, pub.published
            children[1].wait(run_s + 10)
            out, _ = children[0].communicate(timeout=run_s + 20)
    finally:
        for c in children:
            if c.poll() is None:
                c.kill()
                c.wait(5)
        relay.close()
        pub.close()
        server.stop()
    busy = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    wall = t1 - t0
    cl = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    return {"vehicles": vehicles, "rate_hz": rate_hz, "window_s": round(wall, 2),
            "telemetry_per_s": round((h1 - h0) / wall, 1), "expected_per_s": vehicles * rate_hz,
            "foxglove_messages_per_s": round((p1 - p0) / wall, 1), "relay_cpu_pct_of_one_core": round(100 * busy / wall, 1),
            "relay_dropped": relay.dropped, "client": cl}


# ----------------------------------------------------------------------------- log size
def _rewrite(messages, schemas, channels, keep, path: Path, chunk_s: float = 0.5) -> int:
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="ringrotor")
        sid = {old: w.register_schema(s.name, s.encoding, s.data) for old, s in schemas.items()}
        cid = {old: w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0))
               for old, c in channels.items() if keep(c.topic)}
        last = None
        for channel_id, t_ns, data in messages:
            if channel_id not in cid:
                continue
            if last is None or t_ns - last >= chunk_s * 1e9:
                w.flush()
                last = t_ns
            w.add_message(cid[channel_id], t_ns, data, t_ns, 0)
        w.finish()
    return path.stat().st_size


def log_size(path: Path) -> dict:
    import tempfile

    from onboard.service.flightlog import read_records

    schemas, channels, messages = read_records(path)
    if not messages:
        return {}
    minutes = (messages[-1][1] - messages[0][1]) / 60e9
    raw = {}
    for cid, _, data in messages:
        raw[channels[cid].topic] = raw.get(channels[cid].topic, 0) + len(data)
    with tempfile.TemporaryDirectory() as tmp:
        with_scene = _rewrite(messages, schemas, channels, lambda t: True, Path(tmp) / "a.mcap")
        without = _rewrite(messages, schemas, channels, lambda t: t not in SCENE_TOPICS, Path(tmp) / "b.mcap")
    added = with_scene - without
    return {"log": str(path), "flight_min": round(minutes, 2), "file_mb": round(path.stat().st_size / 1e6, 3),
            "rewritten_with_scene_mb": round(with_scene / 1e6, 3), "rewritten_without_scene_mb": round(without / 1e6, 3),
            "added_mb": round(added / 1e6, 3), "added_pct": round(100 * added / without, 1),
            "added_mb_per_min": round(added / 1e6 / minutes, 3) if minutes else None,
            "total_mb_per_min": round(with_scene / 1e6 / minutes, 3) if minutes else None,
            "scene_raw_json_mb": round(sum(v for k, v in raw.items() if k in SCENE_TOPICS) / 1e6, 3),
            "all_raw_json_mb": round(sum(raw.values()) / 1e6, 3)}


def run_bench(args) -> int:
    duration = args.duration_s or 20.0
    results = {}
    if args.log is not None:
        results["log_size"] = ls = log_size(args.log)
        print(f"log {ls['log']}: {ls['flight_min']:.2f} min; the 3D scene adds {ls['added_mb']:.3f} MB "
              f"({ls['added_pct']:.1f} % of the log without it), {ls['added_mb_per_min']:.3f} MB/min "
              f"(the whole log: {ls['total_mb_per_min']:.3f} MB/min)", flush=True)
    print(f"[bench] relay: {args.vehicles} synthetic vehicles x {args.rate_hz:g} Hz over Zenoh (loopback) for "
          f"{duration:g} s, one Foxglove client subscribed to everything", flush=True)
    results["relay"] = r = relay_bench(args.vehicles, args.rate_hz, duration)
    c = r["client"]
    print(f"relay: {r['telemetry_per_s']:.0f} telemetry/s in (of {r['expected_per_s']:.0f}), "
          f"{r['foxglove_messages_per_s']:.0f} Foxglove messages/s out, CPU {r['relay_cpu_pct_of_one_core']:.1f} % "
          f"of one core, {r['relay_dropped']} dropped; client got {c.get('messages')} messages, "
          f"{(c.get('bytes') or 0) / 1e6:.1f} MB, latency median {c.get('latency_ms_median') or float('nan'):.1f} ms, "
          f"p99 {c.get('latency_ms_p99') or float('nan'):.1f} ms")
    out = Path("results") / "view_bench.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=1))
    print(f"results: {out}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m groundstation.view.bench", description="bench child processes")
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("publish")
    a.add_argument("connect")
    a.add_argument("vehicles", type=int)
    a.add_argument("rate_hz", type=float)
    a.add_argument("duration_s", type=float)
    b = sub.add_parser("client")
    b.add_argument("url")
    b.add_argument("duration_s", type=float)
    args = p.parse_args(argv)
    if args.what == "publish":
        publish(args.connect, args.vehicles, args.rate_hz, args.duration_s)
    else:
        client(args.url, args.duration_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
