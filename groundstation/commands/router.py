"""``router``: the Zenoh router of a fleet (ground stations and vehicles connect to it), wrapping
onboard/comms/router.py (there is no zenohd on the reachable registries).

``ringrotor-gs router --config FILE [--listen ENDPOINT ...]``: the file's ``[zenoh]`` table
(onboard.comms.config.ZenohConfig; the mode is always ``router``). With ``[zenoh.access]`` the
router enforces default-deny rules (:func:`onboard.comms.config.router_access_control`):
``ground_stations`` command and e-stop, ``observers`` read, each of ``vehicles`` serves only its
own keys; everyone else is refused, and with ``tls.enable_mtls`` only certificates of the CA get a
link at all. A non-loopback endpoint without tls/ + authentication + access rules is refused
(onboard/comms/exposure.py) unless ``allow_insecure = true``. Runs until SIGINT/SIGTERM.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

import msgspec

from groundstation import common
from onboard.comms.config import zenoh_config_from_table
from onboard.comms.exposure import assess, enforce
from onboard.comms.router import run_router
from onboard.errors import ConfigError
from onboard.interface.missionfile import read_toml

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    common.add_config_option(p)
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on (repeatable; replaces [zenoh] listen), e.g. tcp/127.0.0.1:7447")


def router_config(args):
    doc = read_toml(args.config) if args.config else {}
    if args.config and doc.get("schema_version") != 1:
        raise ConfigError(f"{args.config}: schema_version must be 1")
    table = dict(doc.get("zenoh") or {})
    if table.get("mode", "router") != "router":
        raise ConfigError(f"{args.config}: zenoh.mode {table['mode']!r}: a router's mode is \"router\"")
    table["mode"] = "router"
    cfg = zenoh_config_from_table(table, f"{args.config or 'defaults'}: zenoh")
    if args.listen:
        cfg = msgspec.structs.replace(cfg, listen=list(args.listen))
    if not cfg.listen:
        raise ConfigError("a router needs a listen endpoint ([zenoh] listen or --listen)")
    return cfg


def describe(cfg) -> str:
    a = cfg.access
    if a is None:
        rules = "no access rules (anyone connected may command)"
    else:
        rules = (f"default deny: ground stations {', '.join(a.ground_stations) or '-'}; observers "
                 f"{', '.join(a.observers) or '-'}; vehicles {', '.join(a.vehicles) or '-'}")
    auth = "mTLS" if cfg.tls is not None and cfg.tls.enable_mtls else (
        "user/password" if cfg.usrpwd_dictionary_file else "no authentication")
    return f"listening on {', '.join(cfg.listen)}; {auth}; {rules}"


def run(args: argparse.Namespace) -> int:
    cfg = router_config(args)
    exposure = assess(cfg)
    enforce(exposure, "ringrotor-gs router")   # InsecureExposure: one line, exit 2
    if exposure.waived:
        log.warning("insecure by config (allow_insecure): %s", "; ".join(exposure.waived))
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"ringrotor-gs router: {describe(cfg)}", flush=True)
        run_router(cfg, stop)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    print("ringrotor-gs router: stopped", file=sys.stderr, flush=True)
    return 0
