"""Options and helpers shared by the ``ringrotor-gs`` subcommands.

``--config FILE`` is a TOML file with ``schema_version = 1`` and optional sections ``[zenoh]``
(onboard.comms.config.ZenohConfig), ``[limits]`` (VehicleLimits overrides) and ``[geofence]``.
The vehicle's own config file (recognised by its service sections, e.g. ``[mavlink]``,
``[mission]``, ``vehicle_id``) works too: it is loaded by the vehicle's own loader
(onboard.service.config, fully validated: a bad vehicle file is refused) and the limits and
geofence are the ones the vehicle validates against (``mission_limits``: its ``[limits]`` with
the facts of its vehicle model, its ``[geofence]``). Other sections are ignored.
"""
from __future__ import annotations

import argparse
import signal
from dataclasses import dataclass
from pathlib import Path

import msgspec

from onboard.comms.config import ZenohConfig, zenoh_config_from_table
from onboard.comms.station import GroundStation
from onboard.clitools import finite_float, fraction, positive_float  # noqa: F401 - the commands use common.*
from onboard.errors import ConfigError
from onboard.interface import keys
from onboard.interface.limits import Geofence, VehicleLimits
from onboard.interface.missionfile import load_limits, read_toml

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
# Keys only the vehicle's config has (onboard.service.config.ServiceConfig): such a file is the
# vehicle's, read with the vehicle's loader.
VEHICLE_KEYS = frozenset({"vehicle_id", "vehicle_model", "mavlink", "servo", "control", "mission", "log",
                          "faults", "nmpc", "executor"})


def vehicle_id(text: str) -> str:
    """argparse type: a vehicle id (one key chunk)."""
    try:
        return keys.check_vehicle_id(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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
    p.add_argument("--gs-name", metavar="NAME", help="this ground station's name (its liveliness "
                   "token; default: the zenoh user, else the mTLS certificate's common name)")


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
    if VEHICLE_KEYS & set(doc):
        from onboard.service.config import mission_limits, service_config_from_dict

        limits, geofence = mission_limits(service_config_from_dict(doc, where))
    else:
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
    return GroundStation(settings(args).zenoh, getattr(args, "gs_name", None))


def _raise_interrupt(*_):
    raise KeyboardInterrupt


def install_sigterm() -> None:
    signal.signal(signal.SIGTERM, _raise_interrupt)
