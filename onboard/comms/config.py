"""Zenoh session configuration: a typed ``[zenoh]`` TOML section turned into a zenoh.Config.

Multicast scouting is OFF and nothing listens unless configured, so a session never reaches
the LAN by accident (zenoh's own defaults do).
"""
from __future__ import annotations

import json
import logging
import os
import socket
from pathlib import Path
from typing import Any, Literal

import msgspec

from onboard.errors import ConfigError, LinkError
from onboard.interface import keys

log = logging.getLogger(__name__)


class TlsConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Paths of PEM files. mTLS: set ``enable_mtls`` on BOTH sides."""

    root_ca_certificate: str | None = None
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    enable_mtls: bool = False


class AccessConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Who may do what on this node (zenoh access control, default deny). A name is a
    certificate common name (with mTLS) or a user name (with user/password auth)."""

    ground_stations: list[str] = []  # may query the mission key and e-stop; read like observers
    observers: list[str] = []  # may only read telemetry, events and vehicle liveliness
    # On a router (``ringrotor-gs router``): the vehicles that connect to it, by vehicle id (= their
    # certificate common name or user name); each may serve only its own keys.
    vehicles: list[str] = []

    def __post_init__(self):
        for name in (*self.ground_stations, *self.observers):
            keys.check_gs_name(name)
        for vid in self.vehicles:
            keys.check_vehicle_id(vid)
        clash = set(self.vehicles) & (set(self.ground_stations) | set(self.observers))
        if clash:
            raise ValueError(f"both a vehicle and a ground station/observer: {', '.join(sorted(clash))}")
        both = set(self.ground_stations) & set(self.observers)
        if both:
            raise ValueError(f"both a ground station and an observer: {', '.join(sorted(both))}")


_SECRETS = ("password",)


class ZenohConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = []  # e.g. ["tcp/127.0.0.1:7447"] or ["tls/127.0.0.1:7447"]; empty = nowhere
    connect: list[str] = []
    multicast_scouting: bool = False
    lease_ms: int = 1000  # a frozen peer is declared gone after about this long (set on BOTH sides)
    keep_alive: int = 5  # keep-alive messages per lease
    connect_timeout_ms: int | None = None  # client: None = fail at once when nothing answers
    retry_period_init_ms: int = 100
    retry_period_max_ms: int = 1000
    shared_memory: bool = True
    tls: TlsConfig | None = None
    user: str | None = None  # user/password authentication (client side)
    password: str | None = None  # prefer password_file: a config file is often world-readable
    password_file: str | None = None  # first line is the password
    usrpwd_dictionary_file: str | None = None  # listener side: "user:password" lines
    access: AccessConfig | None = None  # None: no access control (anyone who connects may do all)
    # A non-loopback endpoint needs tls/ + authentication + [zenoh.access]; true waives that
    # (reported by `check`). See onboard/comms/exposure.py.
    allow_insecure: bool = False

    def __post_init__(self):
        if self.lease_ms <= 0 or self.keep_alive <= 0:
            raise ValueError("lease_ms and keep_alive must be positive")
        if self.user is not None and (self.password is None) == (self.password_file is None):
            raise ValueError("give user with exactly one of password or password_file")
        if self.user is None and (self.password is not None or self.password_file is not None):
            raise ValueError("a password needs a user")
        if self.mode == "client" and not self.connect:
            raise ValueError("a client needs at least one connect endpoint")
        tls = self.tls or TlsConfig()
        if any(e.startswith("tls/") for e in self.listen) and not (
                tls.listen_certificate and tls.listen_private_key):
            raise ValueError("a tls/ listen endpoint needs tls.listen_certificate and "
                             "tls.listen_private_key")
        if any(e.startswith("tls/") for e in self.connect):
            if not tls.root_ca_certificate:
                raise ValueError("a tls/ connect endpoint needs tls.root_ca_certificate")
            if tls.enable_mtls and not (tls.connect_certificate and tls.connect_private_key):
                raise ValueError("mTLS needs tls.connect_certificate and tls.connect_private_key")
        if self.access is not None and not (tls.enable_mtls or self.usrpwd_dictionary_file):
            raise ValueError("access control needs tls.enable_mtls or usrpwd_dictionary_file: "
                             "without them no ground station can be told apart")

    def __repr__(self) -> str:  # never show a password, in logs or tracebacks
        fields = ", ".join(f"{f}={'<redacted>' if f in _SECRETS and v is not None else repr(v)}"
                           for f, v in msgspec.structs.asdict(self).items())
        return f"ZenohConfig({fields})"

    __str__ = __repr__


def zenoh_config_from_table(table: dict[str, Any] | None, where: str = "zenoh") -> ZenohConfig:
    """Typed config from a parsed ``[zenoh]`` table; :class:`ConfigError` naming the field."""
    try:
        return msgspec.convert(dict(table or {}), ZenohConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{where}: {exc}") from None


# ----------------------------------------------------------------------------- access control
def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": key_exprs}


def access_control(access: AccessConfig, by_cert: bool, by_user: bool,
                   vehicle_id: str | None = None) -> dict:
    """The zenoh ``access_control`` section (default deny) for a node serving ``vehicle_id``
    (every vehicle when None, e.g. a router).

    Ground stations may query the mission key, put on both e-stop keys and hold their own
    liveliness token ``ringrotor/gs/<name>``; they and observers may subscribe to telemetry and
    events and see vehicle liveliness. A wildcard subscription is only allowed when a rule's key
    includes it, hence the ``*`` in the reading rules.
    """
    vid = vehicle_id or "*"
    mission, estops = [keys.mission(vid)], [keys.GLOBAL_ESTOP, keys.estop(vid)]
    streams, alive = [keys.telemetry("*"), keys.events("*")], [keys.ALL_ALIVE]
    rules = [
        _rule("read-in", "ingress", ["declare_subscriber"], streams),
        _rule("read-out", "egress", ["put"], streams),
        _rule("fleet-in", "ingress", ["liveliness_query", "declare_liveliness_subscriber"], alive),
        _rule("fleet-out", "egress", ["liveliness_token", "reply"], alive),
        _rule("command-in", "ingress", ["query"], mission),
        _rule("command-in-estop", "ingress", ["put"], estops),
        _rule("command-out", "egress", ["declare_queryable", "reply"], mission),
        _rule("command-out-estop", "egress", ["declare_subscriber"], estops),
        _rule("gs-watch", "egress", ["declare_liveliness_subscriber", "liveliness_query"],
              [keys.ALL_GS]),
    ]
    subjects, policies = [], []

    def subject(name: str) -> list[str]:
        ids = []
        for kind, on in (("cert_common_names", by_cert), ("usernames", by_user)):
            if on:
                ids.append(f"{kind}:{name}")
                subjects.append({"id": ids[-1], kind: [name]})
        return ids

    reading = ["read-in", "read-out", "fleet-in", "fleet-out"]
    for name in access.ground_stations:
        rules.append(_rule(f"token:{name}", "ingress", ["liveliness_token"], [keys.gs_alive(name)]))
        policies.append({"id": f"ground-station:{name}", "subjects": subject(name),
                         "rules": [*reading, "command-in", "command-in-estop", "command-out",
                                   "command-out-estop", "gs-watch", f"token:{name}"]})
    for name in access.observers:
        policies.append({"id": f"observer:{name}", "subjects": subject(name), "rules": reading})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_access_control(access: AccessConfig, by_cert: bool, by_user: bool) -> dict:
    """The ``access_control`` section (default deny) of a router between ground stations and
    vehicles: ground stations and observers get the rules of :func:`access_control` for every
    vehicle; each listed vehicle may declare and answer only its own mission queryable, publish
    only its own telemetry and events, hold only its own liveliness token, receive the e-stops
    and mission queries meant for it and see the ground stations' tokens. Anyone else: nothing."""
    acl = access_control(access, by_cert, by_user, vehicle_id=None)
    rules, subjects, policies = acl["rules"], acl["subjects"], acl["policies"]
    for vid in access.vehicles:
        own = [keys.mission(vid)]
        mine = [f"v:{vid}:{n}" for n in ("serve", "answer", "publish", "token", "estops", "watch", "queries",
                                        "estops-out", "tokens-out", "subs-out")]
        rules += [
            _rule(mine[0], "ingress", ["declare_queryable"], own),
            _rule(mine[1], "ingress", ["reply"], own),
            _rule(mine[2], "ingress", ["put"], [keys.telemetry(vid), keys.events(vid)]),
            _rule(mine[3], "ingress", ["liveliness_token"], [keys.alive(vid)]),
            _rule(mine[4], "ingress", ["declare_subscriber"], [keys.GLOBAL_ESTOP, keys.estop(vid)]),
            _rule(mine[5], "ingress", ["declare_liveliness_subscriber", "liveliness_query"], [keys.ALL_GS]),
            _rule(mine[6], "egress", ["query"], own),
            _rule(mine[7], "egress", ["put"], [keys.GLOBAL_ESTOP, keys.estop(vid)]),
            _rule(mine[8], "egress", ["liveliness_token", "reply"], [keys.ALL_GS]),
            _rule(mine[9], "egress", ["declare_subscriber"], [keys.telemetry(vid), keys.events(vid)]),
        ]
        ids = []
        for kind, on in (("cert_common_names", by_cert), ("usernames", by_user)):
            if on:
                ids.append(f"{kind}:vehicle:{vid}")
                subjects.append({"id": ids[-1], kind: [vid]})
        policies.append({"id": f"vehicle:{vid}", "subjects": ids, "rules": mine})
    return acl


# ----------------------------------------------------------------------------- zenoh.Config
def _read_password(path: str) -> str:
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise ConfigError(f"zenoh.password_file {path}: cannot read: {exc.strerror or exc}") from None
    if not lines or not lines[0]:
        raise ConfigError(f"zenoh.password_file {path}: empty")
    return lines[0]


def _check_files(cfg: ZenohConfig) -> None:
    """Missing PEM or dictionary files fail here with the field named (zenoh would only say
    "Unable to connect")."""
    named = dict(msgspec.structs.asdict(cfg.tls)) if cfg.tls else {}
    named["usrpwd_dictionary_file"] = cfg.usrpwd_dictionary_file
    for field, path in named.items():
        if isinstance(path, str) and not Path(path).is_file():
            raise ConfigError(f"zenoh.{'tls.' if field != 'usrpwd_dictionary_file' else ''}"
                              f"{field}: no such file {path}")


def to_zenoh(cfg: ZenohConfig, vehicle_id: str | None = None):
    """Build a ``zenoh.Config`` with insert_json5 (an unknown key fails loudly here).
    ``vehicle_id`` scopes the access-control rules to that vehicle's keys."""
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
    password = cfg.password if cfg.password_file is None else _read_password(cfg.password_file)
    for name, value in (("user", cfg.user), ("password", password),
                        ("dictionary_file", cfg.usrpwd_dictionary_file)):
        if value is not None:
            items[f"transport/auth/usrpwd/{name}"] = value
    if cfg.access is not None:
        build = router_access_control if cfg.mode == "router" else \
            lambda a, **kw: access_control(a, vehicle_id=vehicle_id, **kw)
        items["access_control"] = build(cfg.access, by_cert=bool(cfg.tls and cfg.tls.enable_mtls),
                                        by_user=cfg.usrpwd_dictionary_file is not None)
    for key, value in items.items():
        try:
            z.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh.ZError; its text may echo the value: never a password's
            shown = "<redacted>" if key.endswith("/password") else repr(value)
            text = "<redacted>" if key.endswith("/password") else str(exc)
            raise ConfigError(f"zenoh config {key}={shown}: {text}") from None
    return z


# zenoh's own DEBUG log dumps the whole session config, a user/password included: never that.
_ZENOH_LOG_MUTE = ("zenoh::api::session=info",)


def _init_zenoh_log() -> None:
    """zenoh's log (stdout) as ``RUST_LOG`` asks, minus the targets that print secrets."""
    import zenoh

    spec = os.environ.get("RUST_LOG")
    if not spec:
        return
    os.environ["RUST_LOG"] = ",".join([spec, *_ZENOH_LOG_MUTE])
    try:
        zenoh.try_init_log_from_env()  # only the first call in a process has an effect
    finally:
        os.environ["RUST_LOG"] = spec


def open_session(cfg: ZenohConfig, vehicle_id: str | None = None):
    """``zenoh.open`` with a one-line :class:`LinkError` when it fails (e.g. nothing to connect)."""
    import zenoh

    _init_zenoh_log()
    _check_files(cfg)
    try:
        return zenoh.open(to_zenoh(cfg, vehicle_id))
    except zenoh.ZError as exc:
        ends = ", ".join(cfg.connect or cfg.listen) or "no endpoint"
        auth = " (check the certificates / user and password)" if cfg.tls or cfg.user else ""
        text = str(exc).split(" at /")[0].strip()  # drop zenoh's Rust source location
        raise LinkError(f"zenoh: cannot open a {cfg.mode} session ({ends}): {text}{auth}") from None


def free_tcp_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_config(listen_port: int | None = None, connect_ports: tuple[int, ...] = (),
                    mode: str = "peer", protocol: str = "tcp", **overrides) -> ZenohConfig:
    """A loopback-only test config: 127.0.0.1 endpoints (``tcp``, or ``protocol="tls"``),
    scouting off, 1 s lease."""
    listen = [] if listen_port is None else [f"{protocol}/127.0.0.1:{listen_port}"]
    return ZenohConfig(mode=mode, listen=listen,
                       connect=[f"{protocol}/127.0.0.1:{p}" for p in connect_ports], **overrides)
