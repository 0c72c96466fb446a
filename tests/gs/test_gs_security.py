"""Zenoh security: mTLS + access control by certificate common name, user/password over TLS.

Certificates are made at test time with the openssl command (onboard.comms.certs). Denials are
silent in zenoh, so each test shows the vehicle never got the command: zero mission replies,
no e-stop callback within a window of repeated e-stops, no ground-station token seen, while
the link itself is up (an ACL denial) or refused (an authentication failure).
"""
from __future__ import annotations

import logging
import os
import secrets
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import pytest

from onboard.comms import (
    AccessConfig, NotDelivered, TlsConfig, ZenohConfig, free_tcp_port, loopback_config, open_session,
)
from onboard.comms.certs import CertPair, make_ca, make_cert
from onboard.comms.config import access_control
from onboard.errors import LinkError
from onboard.interface import Goto, Land, Mission, Takeoff, Telemetry

from .conftest import wait_for

GOOD = Mission("good", [Takeoff(1.0), Goto((1.0, 0.0, 1.0)), Land()])
ACCESS = AccessConfig(ground_stations=["gs1"], observers=["viewer"])
ROOT = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Pki:
    ca: CertPair
    certs: dict[str, CertPair]  # v1 (listener), gs1, viewer, intruder
    rogue_gs1: CertPair  # CN gs1, signed by another CA
    users: Path  # "user:password" dictionary of the vehicle
    password_files: dict[str, Path]
    passwords: dict[str, str]


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> Pki:
    d = tmp_path_factory.mktemp("pki")
    ca = make_ca(d / "ca")
    certs = {"v1": make_cert(ca, d, "v1", ["127.0.0.1"])}
    for name in ("gs1", "viewer", "intruder"):
        certs[name] = make_cert(ca, d, name)
    rogue = make_cert(make_ca(d / "rogue"), d / "rogue", "gs1")
    passwords = {"gs1": secrets.token_urlsafe(16), "viewer": secrets.token_urlsafe(16),
                 "wrong": secrets.token_urlsafe(16)}
    users = d / "users.txt"
    users.write_text(f"gs1:{passwords['gs1']}\nviewer:{passwords['viewer']}\n")
    files = {}
    for name, pw in passwords.items():
        files[name] = d / f"{name}.password"
        files[name].write_text(pw + "\n")
    return Pki(ca, certs, rogue, users, files, passwords)


def _listen_tls(pki: Pki, mtls: bool) -> TlsConfig:
    v1 = pki.certs["v1"]
    return TlsConfig(root_ca_certificate=str(pki.ca.certificate), enable_mtls=mtls,
                     listen_certificate=str(v1.certificate), listen_private_key=str(v1.private_key))


def mtls_vehicle(pki: Pki):
    return lambda port: loopback_config(port, protocol="tls", tls=_listen_tls(pki, True),
                                        access=ACCESS)


def usrpwd_vehicle(pki: Pki):
    return lambda port: loopback_config(port, protocol="tls", tls=_listen_tls(pki, False),
                                        usrpwd_dictionary_file=str(pki.users), access=ACCESS)


def mtls_client(pki: Pki, port: int, pair: CertPair | None, ca: Path | None = None) -> ZenohConfig:
    tls = TlsConfig(root_ca_certificate=str(ca or pki.ca.certificate), enable_mtls=pair is not None,
                    connect_certificate=str(pair.certificate) if pair else None,
                    connect_private_key=str(pair.private_key) if pair else None)
    return loopback_config(None, (port,), protocol="tls", tls=tls)


def usrpwd_client(pki: Pki, port: int, user: str | None, password: str | None) -> ZenohConfig:
    return loopback_config(None, (port,), protocol="tls",
                           tls=TlsConfig(root_ca_certificate=str(pki.ca.certificate)), user=user,
                           password_file=str(pki.password_files[password]) if password else None)


def assert_can_command(v, gs) -> None:
    wait_for(lambda: gs.vehicles(0.5) == ["v1"], what="v1 visible")
    n = len(v.missions)
    assert gs.send_mission("v1", GOOD, timeout_s=2.0).accepted
    assert len(v.missions) == n + 1
    acked, _ = gs.estop_confirmed("v1", timeout_s=3.0)
    assert acked == {"v1"}
    wait_for(lambda: gs.name in v.endpoint.gs_status().stations, what="the GS token")


@dataclass
class Intruder:
    what: str
    gs: object
    link_up: bool  # True: authenticated but not authorised (the access rules deny)
    observer: bool = False  # may read telemetry and see the fleet


def assert_none_can_command(v, intruders: list[Intruder], window_s: float = 0.6) -> None:
    """No mission reply, no e-stop callback within a window of e-stops sent every 0.1 s on both
    e-stop keys, no token seen by the vehicle; only observers see the fleet and telemetry."""
    time.sleep(0.3)  # refused links have had several tries by now (retry every 0.1 s)
    for i in intruders:
        if i.link_up:  # the denial comes from the access rules, not from a missing connection
            wait_for(lambda: i.gs.session.info.peers_zid(), what=f"{i.what}: link to v1")
        else:
            assert not i.gs.session.info.peers_zid(), f"{i.what}: authentication let it in"
    missions, estops, queries = len(v.missions), len(v.estops), v.endpoint.counters["missions"]
    telemetry = {i.what: [] for i in intruders}
    for i in intruders:
        assert i.gs.vehicles(0.3) == (["v1"] if i.observer else []), i.what
        with pytest.raises(NotDelivered):
            i.gs.send_mission("v1", GOOD, timeout_s=1.0)
        i.gs.subscribe_telemetry("v1", telemetry[i.what].append)
    deadline = time.monotonic() + window_s
    while time.monotonic() < deadline:
        for i in intruders:
            for target in ("v1", None):
                i.gs.estop(target, reason="intrusion", wait_match_s=0.0)
        v.endpoint.publish_telemetry(Telemetry("v1", time.monotonic()))
        time.sleep(0.1)
    time.sleep(0.2)  # anything in flight has arrived
    assert (len(v.missions), len(v.estops), v.endpoint.counters["missions"]) == (missions, estops, queries)
    assert not v.estopped.is_set()
    present = v.endpoint.gs_status().stations
    for i in intruders:
        assert i.gs.name not in present, i.what
        assert bool(telemetry[i.what]) is i.observer, f"{i.what}: telemetry {len(telemetry[i.what])}"


def test_that_with_mtls_only_the_configured_ground_station_commands(pki, vehicles, stations):
    v = vehicles("v1", config=mtls_vehicle(pki))
    gs1 = stations(mtls_client(pki, v.port, pki.certs["gs1"]))
    assert gs1.name == "gs1"  # taken from the certificate's common name
    assert_can_command(v, gs1)
    v.estopped.clear()
    rogue_ca = pki.rogue_gs1.certificate.parent / "ca.pem"
    assert_none_can_command(v, [
        Intruder("CN intruder, our CA", stations(mtls_client(pki, v.port, pki.certs["intruder"]),
                                                 "intruder"), link_up=True),
        Intruder("CN viewer (observer)", stations(mtls_client(pki, v.port, pki.certs["viewer"])),
                 link_up=True, observer=True),
        Intruder("CN gs1, another CA", stations(mtls_client(pki, v.port, pki.rogue_gs1, rogue_ca),
                                                "rogue"), link_up=False),
        Intruder("no client certificate", stations(mtls_client(pki, v.port, None), "anonymous"),
                 link_up=False),
    ])
    assert_can_command(v, gs1)  # the vehicle kept running


def test_that_with_user_password_only_the_configured_ground_station_commands(
        pki, vehicles, stations, caplog):
    caplog.set_level(logging.DEBUG)
    v = vehicles("v1", config=usrpwd_vehicle(pki))
    gs1 = stations(usrpwd_client(pki, v.port, "gs1", "gs1"))
    assert_can_command(v, gs1)
    v.estopped.clear()
    assert_none_can_command(v, [
        Intruder("a wrong password", stations(usrpwd_client(pki, v.port, "gs1", "wrong"), "bad-pw"),
                 link_up=False),
        Intruder("no credentials", stations(usrpwd_client(pki, v.port, None, None), "anonymous"),
                 link_up=False),
        Intruder("an observer's account", stations(usrpwd_client(pki, v.port, "viewer", "viewer")),
                 link_up=True, observer=True),
    ])
    assert_can_command(v, gs1)
    _assert_no_secret(pki, caplog.text)


def _assert_no_secret(pki: Pki, text: str) -> None:
    for name, pw in pki.passwords.items():
        assert pw not in text, f"the {name} password appears in the log"
    for pair in pki.certs.values():
        body = [ln for ln in pair.private_key.read_text().splitlines() if not ln.startswith("-")]
        assert not any(ln in text for ln in body), f"{pair.private_key.name} appears in the log"


def test_that_no_password_or_key_reaches_the_logs_even_at_debug(pki, vehicles, tmp_path, caplog):
    """The CLI at -vv with zenoh's own log at DEBUG (zenoh dumps its config, password included,
    unless muted), a config repr and a config error."""
    caplog.set_level(logging.DEBUG)
    v = vehicles("v1", config=usrpwd_vehicle(pki))
    outputs = []
    for password in ("gs1", "wrong"):
        cfg = tmp_path / f"gs-{password}.toml"
        cfg.write_text(
            "schema_version = 1\n[zenoh]\nmode = \"peer\"\n"
            f"connect = [\"tls/127.0.0.1:{v.port}\"]\nuser = \"gs1\"\n"
            f"password_file = \"{pki.password_files[password]}\"\n"
            f"[zenoh.tls]\nroot_ca_certificate = \"{pki.ca.certificate}\"\n")
        res = subprocess.run([sys.executable, "-m", "groundstation.cli", "-vv", "fleet", "--config",
                              str(cfg), "--timeout-s", "1"], capture_output=True, text=True,
                             timeout=30, cwd=ROOT, env={**os.environ, "RUST_LOG": "debug"})
        assert res.returncode == 0, res.stderr
        outputs.append(res.stdout + res.stderr)
    assert "v1" in outputs[0] and "no vehicle found" in outputs[1]
    assert "DEBUG" in outputs[0] and "usrpwd" in outputs[0].lower()  # zenoh's log was on
    inline = msgspec.structs.replace(usrpwd_client(pki, free_tcp_port(), "gs1", "gs1"),
                                     mode="client", password_file=None,
                                     password=pki.passwords["gs1"])
    logging.getLogger("test").debug("config %r / %s", inline, inline)
    with pytest.raises(LinkError) as err:  # nothing listens there
        open_session(inline).close()
    logging.getLogger("test").debug("error: %s", err.value)
    _assert_no_secret(pki, "\n".join([*outputs, caplog.text]))


def test_that_the_access_rules_follow_the_simple_config():
    acl = access_control(ACCESS, by_cert=True, by_user=True, vehicle_id="v1")
    assert acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    policies = {p["id"]: p for p in acl["policies"]}
    gs_rules = {m: rules[r]["key_exprs"] for r in policies["ground-station:gs1"]["rules"]
                for m in rules[r]["messages"] if rules[r]["flows"] == ["ingress"]}
    assert gs_rules["query"] == ["ringrotor/v1/mission"]
    assert gs_rules["put"] == ["ringrotor/estop", "ringrotor/v1/estop"]
    assert gs_rules["liveliness_token"] == ["ringrotor/gs/gs1"]
    observer_in = {m for r in policies["observer:viewer"]["rules"] for m in rules[r]["messages"]
                   if rules[r]["flows"] == ["ingress"]}
    assert observer_in == {"declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"}
    assert policies["ground-station:gs1"]["subjects"] == ["cert_common_names:gs1", "usernames:gs1"]
    with pytest.raises(ValueError, match="needs tls.enable_mtls or usrpwd"):
        ZenohConfig(access=ACCESS)
    with pytest.raises(ValueError, match="tls/ listen endpoint needs"):
        ZenohConfig(listen=["tls/127.0.0.1:7447"])
