"""Secure by default: what a node exposes beyond this machine, and whether it may.

A Zenoh endpoint whose host is not a loopback address (a LAN address, a host name, or the
wildcard ``0.0.0.0`` / ``::``) gives whoever reaches it the mission and e-stop interface unless
the link is encrypted and authenticated (``tls/`` or ``quic/`` with mTLS or user/password) AND
access rules say who may do what (``[zenoh.access]``). A MAVLink UDP endpoint off loopback
lets anyone on that network send motor commands unless MAVLink 2 signing is on. Serial links
(a wire inside the airframe) are not network exposure.

The service (``ringrotor-onboard run``), its preflight (``check``) and the Zenoh router
(``ringrotor-gs router``) refuse such an exposure unless the config says so explicitly with
``[zenoh] allow_insecure = true`` / ``[mavlink] allow_insecure = true``.
"""
from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

from onboard.errors import ConfigError

_ZENOH_ENDPOINT = re.compile(r"^(?P<proto>[a-z0-9]+)/(?P<host>\[[0-9a-fA-F:.]+\]|[^:/#?]+):(?P<port>\d+)")
_ENCRYPTED = ("tls", "quic")


class InsecureExposure(ConfigError):
    """A network endpoint off loopback without encryption, authentication or access rules."""


def is_loopback_host(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``; False for the wildcard, a LAN address or any
    other name (which may resolve anywhere)."""
    host = host.strip("[]")
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class Exposure:
    """The verdict for one node: ``problems`` refuse a start; ``waived`` are the same problems
    under ``allow_insecure = true`` (reported, not refused)."""

    problems: tuple[str, ...] = ()
    waived: tuple[str, ...] = ()

    def describe(self) -> str:
        if self.problems:
            return "; ".join(self.problems)
        if self.waived:
            return "allow_insecure: " + "; ".join(self.waived)
        return "every network endpoint is loopback or encrypted with access rules"


def zenoh_problems(cfg) -> list[str]:
    """Problems of a :class:`onboard.comms.config.ZenohConfig`, ignoring ``allow_insecure``."""
    tls = cfg.tls
    authenticated = bool((tls is not None and tls.enable_mtls) or cfg.usrpwd_dictionary_file or cfg.user)
    out = []
    for role, endpoints in (("listen", cfg.listen), ("connect", cfg.connect)):
        for ep in endpoints:
            m = _ZENOH_ENDPOINT.match(ep)
            if m is None:
                out.append(f"zenoh.{role} {ep!r}: not PROTO/HOST:PORT")
                continue
            if is_loopback_host(m["host"]):
                continue
            missing = []
            if m["proto"] not in _ENCRYPTED:
                missing.append(f"{m['proto']}/ is plaintext (use tls/ with [zenoh.tls])")
            elif not authenticated:
                missing.append("no authentication (tls.enable_mtls or user/password)")
            if cfg.access is None:
                missing.append("no [zenoh.access] rules (anyone connected could command and e-stop)")
            if missing:
                out.append(f"zenoh.{role} {ep} is off loopback: " + ", ".join(missing))
    return out


def mavlink_problems(url: str, signed: bool) -> list[str]:
    """Problems of a MAVLink URL: a UDP endpoint off loopback without signing."""
    if not url.startswith(("udpin:", "udpout:", "udp:")):
        return []  # serial: a wire, not a network
    host = url.split(":", 1)[1].rsplit(":", 1)[0]
    if is_loopback_host(host) or signed:
        return []
    return [f"mavlink.url {url} is a UDP endpoint off loopback without MAVLink signing "
            "(set mavlink.signing_key_file)"]


def assess(zenoh_cfg=None, mavlink_url: str | None = None, mavlink_signed: bool = False,
           mavlink_allow_insecure: bool = False) -> Exposure:
    problems, waived = [], []
    if zenoh_cfg is not None:
        (waived if zenoh_cfg.allow_insecure else problems).extend(zenoh_problems(zenoh_cfg))
    if mavlink_url is not None:
        (waived if mavlink_allow_insecure else problems).extend(mavlink_problems(mavlink_url, mavlink_signed))
    return Exposure(tuple(problems), tuple(waived))


def enforce(exposure: Exposure, what: str) -> None:
    """Raise :class:`InsecureExposure` (one line naming the endpoint and the fix) on a problem."""
    if exposure.problems:
        raise InsecureExposure(f"{what}: refusing to start: {exposure.problems[0]}"
                               + (f" (and {len(exposure.problems) - 1} more)" if len(exposure.problems) > 1 else "")
                               + "; or set allow_insecure = true in that section")


def assess_service(cfg, mavlink_section, link_cfg) -> Exposure:
    """The onboard service's exposure: its ``[zenoh]`` and its effective MAVLink URL
    (after any ``--mavlink-url`` override)."""
    zenoh_cfg = None
    if getattr(cfg, "zenoh", None) is not None:
        from onboard.comms.config import zenoh_config_from_table

        zenoh_cfg = zenoh_config_from_table(cfg.zenoh, "zenoh")
    return assess(zenoh_cfg, link_cfg.url, link_cfg.signing_key() is not None,
                  bool(getattr(mavlink_section, "allow_insecure", False)))
