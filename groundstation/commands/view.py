"""``view``: the flight in Foxglove over its WebSocket protocol (docs/flightlog.md).

- live (default): relays what the ground station receives over Zenoh for every vehicle;
- ``--log FILE.mcap``: serves a recorded flight the same way (``--snapshot PNG``: draw its scene
  to a PNG instead, no server);
- ``--bench``: the relay's CPU cost with synthetic Zenoh publishers (``--vehicles``, ``--rate-hz``),
  and with ``--log FILE`` the share of that log taken by the 3D scene.
Binds 127.0.0.1 by default; another address needs ``--allow-insecure`` (the protocol has no
authentication: anyone who can reach the port sees the fleet).
"""
from __future__ import annotations

import argparse
import ipaddress
import logging
import threading
from pathlib import Path

from groundstation import common
from onboard.clitools import port_number, positive_int
from onboard.errors import ConfigError

log = logging.getLogger(__name__)
LAYOUT_FILE = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_common(p)
    p.add_argument("--port", type=port_number, default=8765, help="WebSocket port (default 8765; 0: any free)")
    p.add_argument("--bind", default="127.0.0.1", metavar="HOST", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--allow-insecure", action="store_true",
                   help="allow --bind to a non-loopback address (unauthenticated, unencrypted)")
    p.add_argument("--world", metavar="FILE", help="a sim world TOML to draw (walls, openings, objects, areas)")
    p.add_argument("--vehicle", type=common.vehicle_id, metavar="ID",
                   help="vehicle on the unprefixed plot topics (default: the first seen)")
    p.add_argument("--log", type=Path, metavar="FILE.mcap", help="serve a recorded flight instead of the live fleet")
    p.add_argument("--speed", type=common.positive_float, default=1.0, help="replay speed with --log (default 1)")
    p.add_argument("--loop", action="store_true", help="with --log: replay again and again")
    p.add_argument("--snapshot", type=Path, metavar="PNG", help="with --log: draw the scene to a PNG and exit")
    p.add_argument("--duration-s", type=common.positive_float, help="stop after this long")
    p.add_argument("--bench", action="store_true", help="measure the live relay's CPU cost and exit")
    p.add_argument("--vehicles", type=positive_int, default=10, help="--bench: synthetic vehicles (default 10)")
    p.add_argument("--rate-hz", type=common.positive_float, default=50.0,
                   help="--bench: telemetry rate per vehicle (default 50)")


def check_bind(host: str, allow_insecure: bool) -> str:
    if host == "localhost":
        return "127.0.0.1"
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        raise ConfigError(f"--bind {host!r}: give an IP address") from None
    if not addr.is_loopback and not allow_insecure:
        raise ConfigError(f"--bind {host}: not a loopback address; the Foxglove WebSocket protocol has no "
                          "authentication, add --allow-insecure to serve the fleet on the network anyway")
    return host


def start_server(args, name: str, **kw):
    import foxglove

    from onboard.errors import LinkError

    ctx = foxglove.Context()
    try:
        server = foxglove.start_server(name=name, host=args.bind, port=args.port, context=ctx, **kw)
    except RuntimeError as exc:   # e.g. the port is taken
        raise LinkError(f"cannot serve on {args.bind}:{args.port}: {str(exc).removeprefix('FoxgloveError: ')}") from None
    if not ipaddress.ip_address(args.bind).is_loopback:
        log.warning("serving the fleet unauthenticated on %s:%d (--allow-insecure)", args.bind, server.port)
    return ctx, server


def _announce(server, host: str, what: str) -> None:
    print(f"ringrotor-gs view: {what} on ws://{host}:{server.port} "
          f"(Foxglove: Open connection -> Foxglove WebSocket; layout {LAYOUT_FILE})", flush=True)


def run(args: argparse.Namespace) -> int:
    if args.snapshot is not None:
        if args.log is None:
            raise ConfigError("--snapshot needs --log FILE.mcap")
        return _snapshot(args)
    args.bind = check_bind(args.bind, args.allow_insecure)
    if args.log is not None and not args.log.is_file():
        raise ConfigError(f"--log {args.log}: no such file")
    world = _world(args.world)
    if args.bench:
        from groundstation.view.bench import run_bench

        return run_bench(args)
    stop = threading.Event()
    common.install_sigterm()
    try:
        if args.log is not None:
            return _serve_log(args, world, stop)
        return _serve_live(args, world, stop)
    except KeyboardInterrupt:
        return 0


def _world(path):
    if path is None:
        return []
    import time

    from sim.world_scene import load_world_entities

    return load_world_entities(path, time.time_ns())


def _snapshot(args) -> int:
    from groundstation.view.render import snapshot
    from onboard.service.flightlog import read_flight_log

    if not args.log.is_file():
        raise ConfigError(f"--log {args.log}: no such file")
    out = snapshot(read_flight_log(args.log), args.snapshot)
    print(f"scene drawn to {out}")
    return 0


def _wait(args, stop: threading.Event) -> None:
    import time

    deadline = None if args.duration_s is None else time.monotonic() + args.duration_s
    while not stop.wait(0.2):
        if deadline is not None and time.monotonic() > deadline:
            break


def _serve_live(args, world, stop) -> int:
    from groundstation.view.live import FleetRelay, Publisher
    from onboard.comms.station import GroundStation
    from onboard.model import VehicleModel

    model = VehicleModel.default()
    ctx, server = start_server(args, "ringrotor-gs view")
    pub = Publisher(ctx)
    relay = FleetRelay(pub, model, focus=args.vehicle, world_entities=world)
    try:
        with GroundStation(common.settings(args).zenoh, getattr(args, "gs_name", None), announce=False) as gs:
            gs.subscribe_telemetry(None, relay.on_telemetry)
            gs.subscribe_events(None, relay.on_event)
            gs.fleet(relay.on_presence)
            _announce(server, args.bind, "relaying the fleet")
            _wait(args, stop)
    finally:
        relay.close()
        pub.close()
        server.stop()
    return 0


def _serve_log(args, world, stop) -> int:
    from groundstation.view.replay import replay

    import foxglove

    subscribed = threading.Event()

    class Listener(foxglove.websocket.ServerListener):
        def on_subscribe(self, client, channel) -> None:
            subscribed.set()

    ctx, server = start_server(args, "ringrotor-gs view --log", capabilities=[foxglove.Capability.Time],
                               server_listener=Listener())
    try:
        _announce(server, args.bind, f"serving {args.log} (the replay starts when a client subscribes)")
        replay(args.log, ctx, server, world=world, speed=args.speed, loop=args.loop, stop=stop,
               duration_s=args.duration_s, subscribed=subscribed, hold=args.duration_s is None,
               on_done=lambda: print("ringrotor-gs view: replay finished; Ctrl-C to stop", flush=True))
    finally:
        server.stop()
    return 0
