"""Zenoh session configuration: a typed ``[zenoh]`` TOML section turned into a zenoh.Config.

Multicast scouting is OFF and nothing listens unless configured, so a session never reaches
the LAN by accident (zenoh's own defaults do).
"""
from __future__ import annotations

import json
import logging
import socket
from typing import Any, Literal

import msgspec

from onboard.errors import ConfigError, LinkError

log = logging.getLogger(__name__)


class TlsConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Paths of PEM files. mTLS: set ``enable_mtls`` on BOTH sides."""

    root_ca_certificate: str | None = None
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    enable_mtls: bool = False


class ZenohConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = []  # e.g. ["tcp/127.0.0.1:7447"]; empty = listen nowhere
    connect: list[str] = []
    multicast_scouting: bool = False
    lease_ms: int = 2000  # a frozen peer is declared gone after about this long
    keep_alive: int = 4  # keep-alive messages per lease
    connect_timeout_ms: int | None = None  # client: None = fail at once when nothing answers
    retry_period_init_ms: int = 100
    retry_period_max_ms: int = 1000
    shared_memory: bool = True
    tls: TlsConfig | None = None
    user: str | None = None  # user/password authentication (client side)
    password: str | None = None
    usrpwd_dictionary_file: str | None = None  # listener side: "user:password" lines

    def __post_init__(self):
        if self.lease_ms <= 0 or self.keep_alive <= 0:
            raise ValueError("lease_ms and keep_alive must be positive")
        if (self.user is None) != (self.password is None):
            raise ValueError("give user and password together")
        if self.mode == "client" and not self.connect:
            raise ValueError("a client needs at least one connect endpoint")


def zenoh_config_from_table(table: dict[str, Any] | None, where: str = "zenoh") -> ZenohConfig:
    """Typed config from a parsed ``[zenoh]`` table; :class:`ConfigError` naming the field."""
    try:
        return msgspec.convert(dict(table or {}), ZenohConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def to_zenoh(cfg: ZenohConfig):
    """Build a ``zenoh.Config`` with insert_json5 (an unknown key fails loudly here)."""
    import zenoh

    z = zenoh.Config()
    items: dict[str, Any] = {
        "mode": cfg.mode,
        "scouting/multicast/enabled": cfg.multicast_scouting,
        "listen/endpoints": list(cfg.listen),
        "connect/endpoints": list(cfg.connect),
        "connect/retry": {"period_init_ms": cfg.retry_period_init_ms,
                          "period_max_ms": cfg.retry_period_max_ms},
        "listen/retry": {"period_init_ms": cfg.retry_period_init_ms,
                         "period_max_ms": cfg.retry_period_max_ms},
        "transport/link/tx/lease": cfg.lease_ms,
        "transport/link/tx/keep_alive": cfg.keep_alive,
        "transport/shared_memory/enabled": cfg.shared_memory,
    }
    if cfg.connect_timeout_ms is not None:
        items["connect/timeout_ms"] = cfg.connect_timeout_ms
    if cfg.tls is not None:
        for name, value in msgspec.structs.asdict(cfg.tls).items():
            if value is not None and value is not False:
                items[f"transport/link/tls/{name}"] = value
    for name, value in (("user", cfg.user), ("password", cfg.password),
                        ("dictionary_file", cfg.usrpwd_dictionary_file)):
        if value is not None:
            items[f"transport/auth/usrpwd/{name}"] = value
    for key, value in items.items():
        try:
            z.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh.ZError
            raise ConfigError(f"zenoh config {key}={value!r}: {exc}") from None
    return z


def open_session(cfg: ZenohConfig):
    """``zenoh.open`` with a one-line :class:`LinkError` when it fails (e.g. nothing to connect)."""
    import zenoh

    zenoh.try_init_log_from_env()
    try:
        return zenoh.open(to_zenoh(cfg))
    except zenoh.ZError as exc:
        ends = ", ".join(cfg.connect or cfg.listen) or "no endpoint"
        raise LinkError(f"zenoh: cannot open a {cfg.mode} session ({ends}): {exc}") from None


def free_tcp_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_config(listen_port: int | None = None, connect_ports: tuple[int, ...] = (),
                    mode: str = "peer", **overrides) -> ZenohConfig:
    """A loopback-only test config: tcp/127.0.0.1 endpoints, scouting off, short lease."""
    listen = [] if listen_port is None else [f"tcp/127.0.0.1:{listen_port}"]
    return ZenohConfig(mode=mode, listen=listen,
                       connect=[f"tcp/127.0.0.1:{p}" for p in connect_ports],
                       lease_ms=overrides.pop("lease_ms", 1000), **overrides)
