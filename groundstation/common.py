"""Options and helpers shared by the ``ringrotor-gs`` subcommands.

``--config FILE`` is a TOML file with ``schema_version = 1`` and optional sections ``[zenoh]``
(onboard.comms.config.ZenohConfig), ``[limits]`` (VehicleLimits overrides) and ``[geofence]``;
other sections are ignored, so the vehicle's own config file works too.
"""
from __future__ import annotations

import argparse
import signal
from dataclasses import dataclass
from pathlib import Path

import msgspec

from onboard.comms.config import ZenohConfig, zenoh_config_from_table
from onboard.comms.station import GroundStation
from onboard.errors import ConfigError
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.missionfile import load_limits, read_toml

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number: {text!r}")
    return value


def add_config_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="TOML config with [zenoh], [limits], [geofence] sections")


def add_common(p: argparse.ArgumentParser, timeout_s: float = 2.0) -> None:
    """--zenoh-connect, --config, --timeout-s."""
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help=f"zenoh endpoint to connect to (repeatable; default {DEFAULT_CONNECT})")
    add_config_option(p)
    p.add_argument("--timeout-s", type=positive_float, default=timeout_s,
                   help=f"timeout of each network operation (default {timeout_s:g} s)")


@dataclass(frozen=True)
class Settings:
    zenoh: ZenohConfig
    limits: VehicleLimits
    geofence: Geofence


def settings(args: argparse.Namespace) -> Settings:
    """The effective settings: the config file, then command-line overrides."""
    path = getattr(args, "config", None)
    doc = read_toml(path) if path else {}
    if path and doc.get("schema_version") != 1:
        raise ConfigError(f"{path}: schema_version must be 1")
    where = str(path or "defaults")
    limits, geofence = load_limits(doc, where)
    table = doc.get("zenoh")
    zcfg = zenoh_config_from_table(
        table if table is not None else {"mode": "client", "connect": [DEFAULT_CONNECT]},
        f"{where}: zenoh")
    connect = getattr(args, "zenoh_connect", None)
    if connect:
        zcfg = msgspec.structs.replace(zcfg, connect=list(connect),
                                       mode="client" if table is None else zcfg.mode)
    return Settings(zcfg, limits, geofence)


def open_station(args: argparse.Namespace) -> GroundStation:
    """A GroundStation per the options; SIGTERM then unwinds like Ctrl-C (sessions close)."""
    install_sigterm()
    return GroundStation(settings(args).zenoh)


def _raise_interrupt(*_):
    raise KeyboardInterrupt


def install_sigterm() -> None:
    signal.signal(signal.SIGTERM, _raise_interrupt)
