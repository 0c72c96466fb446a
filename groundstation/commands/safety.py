"""``kill`` / ``land`` over the MAVSDK safety link (MAVSDK 4.x, asyncio).

Never a control stream: one command, every call under a timeout. Nothing answering within
``--timeout-s`` is a one-line error (exit 2).
"""
from __future__ import annotations

import argparse
import asyncio
import logging

from groundstation.common import install_sigterm, positive_float
from onboard.errors import LinkError, LinkTimeout

DEFAULT_URL = "udpin://0.0.0.0:14550"
_mavsdk_log = logging.getLogger("mavsdk")


def _to_logging(level, message: str, file, line) -> bool:
    """MAVSDK's own log lines go to Python logging (shown with -v), not to the terminal."""
    _mavsdk_log.log((logging.DEBUG, logging.INFO, logging.WARNING, logging.ERROR)[min(int(level), 3)],
                    "%s", message)
    return True


def _add_link_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mavlink", default=DEFAULT_URL, metavar="URL",
                   help=f"MAVSDK connection URL (default {DEFAULT_URL})")
    p.add_argument("--timeout-s", type=positive_float, default=5.0,
                   help="timeout of each step: connect, find the autopilot, the command")


async def _command(url: str, action: str, timeout_s: float) -> None:
    from mavsdk.asyncio import Configuration, ComponentType, Mavsdk, MavsdkConnectionError
    from mavsdk.asyncio.plugins.action import ActionAsync, ActionError

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as mavsdk:
        try:
            await asyncio.wait_for(mavsdk.add_any_connection(url), timeout_s)
            system = await asyncio.wait_for(mavsdk.first_autopilot(timeout_s=timeout_s),
                                            timeout_s + 1.0)
        except MavsdkConnectionError as exc:
            raise LinkError(f"MAVSDK cannot open {url}: {exc}") from None
        except asyncio.TimeoutError:
            system = None
        if system is None:
            raise LinkTimeout(f"no autopilot heard on {url} within {timeout_s:g} s")
        act = ActionAsync(system)
        try:
            await asyncio.wait_for(getattr(act, action)(), timeout_s)
        except asyncio.TimeoutError:
            raise LinkTimeout(f"{action}: no acknowledgement within {timeout_s:g} s") from None
        except ActionError as exc:
            raise LinkError(f"{action} refused by the autopilot: {exc}") from None


add_kill_arguments = add_land_arguments = _add_link_arguments


def kill(args: argparse.Namespace) -> int:
    """``ringrotor-gs kill``: stop the motors at once."""
    return _run(args, "kill")


def land(args: argparse.Namespace) -> int:
    """``ringrotor-gs land``: the autopilot lands where it is."""
    return _run(args, "land")


def _run(args: argparse.Namespace, action: str) -> int:
    from mavsdk.logging import log_subscribe, log_unsubscribe

    install_sigterm()
    log_subscribe(_to_logging)
    try:
        asyncio.run(_command(args.mavlink, action, args.timeout_s))
    finally:
        log_unsubscribe()
    print(f"{action}: acknowledged by the autopilot on {args.mavlink}")
    return 0
