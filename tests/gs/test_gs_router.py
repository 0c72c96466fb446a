"""A fleet behind ``ringrotor-gs router`` (a separate process): mTLS and default-deny access rules
on the router. The configured ground station commands and e-stops a vehicle that reaches the
router only; a peer with another certificate (our CA), one without a certificate and one from
another CA, all behind the same router, can neither command nor e-stop it."""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from onboard.comms import AccessConfig, NotDelivered, TlsConfig, free_tcp_port, loopback_config
from onboard.comms.certs import make_ca, make_cert
from onboard.comms.config import router_access_control
from onboard.comms.router import RouterProcess
from sim.hil import toml_dump

from .conftest import wait_for
from .test_gs_security import GOOD

ACCESS = AccessConfig(ground_stations=["gs1"], observers=["viewer"], vehicles=["v1"])


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("router-pki")
    ca = make_ca(d / "ca")
    out = {"ca": ca, "router": make_cert(ca, d, "router", ["127.0.0.1"])}
    for name in ("v1", "gs1", "viewer", "intruder"):
        out[name] = make_cert(ca, d, name)
    out["rogue"] = make_cert(make_ca(d / "rogue"), d / "rogue", "gs1")
    return out


def client(certs, port: int, name: str | None, ca: Path | None = None, mode: str = "client"):
    """Behind a router nodes are clients (peers would wait for each other, not route through it);
    ``mode="peer"`` for one the router refuses (a client's open would fail at once)."""
    pair = certs.get(name) if name else None
    tls = TlsConfig(root_ca_certificate=str(ca or certs["ca"].certificate), enable_mtls=pair is not None,
                    connect_certificate=str(pair.certificate) if pair else None,
                    connect_private_key=str(pair.private_key) if pair else None)
    return loopback_config(None, (port,), mode=mode, protocol="tls", tls=tls)


@pytest.fixture
def router(certs, tmp_path):
    port = free_tcp_port()
    r = certs["router"]
    cfg = tmp_path / "router.toml"
    cfg.write_text(toml_dump({"schema_version": 1, "zenoh": {
        "tls": {"root_ca_certificate": str(certs["ca"].certificate), "listen_certificate": str(r.certificate),
                "listen_private_key": str(r.private_key), "enable_mtls": True},
        "access": {"ground_stations": ["gs1"], "observers": ["viewer"], "vehicles": ["v1"]}}}))
    with RouterProcess(port, config=str(cfg), scheme="tls") as proc:
        yield port, proc


def test_that_behind_the_router_only_the_configured_ground_station_commands_and_estops(certs, router, vehicles,
                                                                                          stations):
    port, _ = router
    # the vehicle only connects out to the router (mTLS as v1); it listens nowhere itself
    v = vehicles("v1", config=lambda _port: client(certs, port, "v1"))
    gs1 = stations(client(certs, port, "gs1"))
    wait_for(lambda: gs1.vehicles(0.5) == ["v1"], what="v1 visible through the router")
    assert gs1.send_mission("v1", GOOD, timeout_s=2.0).accepted and len(v.missions) == 1
    acked, _ = gs1.estop_confirmed("v1", timeout_s=3.0)
    assert acked == {"v1"} and len(v.estops) == 1
    v.estopped.clear()

    intruders = {
        "CN intruder, our CA": stations(client(certs, port, "intruder"), "intruder"),
        "CN viewer (observer)": stations(client(certs, port, "viewer")),
        "no client certificate": stations(client(certs, port, None, mode="peer"), "anonymous"),
        "CN gs1, another CA": stations(client(certs, port, "rogue", certs["rogue"].certificate.parent / "ca.pem",
                                              mode="peer"), "rogue"),
    }
    time.sleep(0.5)   # refused links have retried several times by now
    linked = {what: bool(gs.session.info.routers_zid()) for what, gs in intruders.items()}
    assert linked == {"CN intruder, our CA": True, "CN viewer (observer)": True, "no client certificate": False,
                      "CN gs1, another CA": False}, linked   # mTLS refuses the last two outright
    for what, gs in intruders.items():
        with pytest.raises(NotDelivered):
            gs.send_mission("v1", GOOD, timeout_s=1.0)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:   # e-stops on both keys, every 0.1 s
        for gs in intruders.values():
            for target in ("v1", None):
                gs.estop(target, reason="intrusion", wait_match_s=0.0)
        time.sleep(0.1)
    time.sleep(0.3)
    assert len(v.missions) == 1 and len(v.estops) == 1 and not v.estopped.is_set()
    assert "intruder" not in v.endpoint.gs_status().stations
    assert intruders["CN viewer (observer)"].vehicles(0.5) == ["v1"]   # observers see the fleet
    assert intruders["CN intruder, our CA"].vehicles(0.5) == []
    # the configured ground station still commands through the same router
    assert gs1.send_mission("v1", GOOD, timeout_s=2.0).accepted and len(v.missions) == 2
    acked, _ = gs1.estop_confirmed(None, timeout_s=3.0)
    assert "v1" in acked


def test_that_a_vehicle_may_serve_only_its_own_keys_on_the_router():
    acl = router_access_control(ACCESS, by_cert=True, by_user=False)
    rules = {r["id"]: r for r in acl["rules"]}
    policy = {p["id"]: p for p in acl["policies"]}["vehicle:v1"]
    served = {m: rules[r]["key_exprs"] for r in policy["rules"] for m in rules[r]["messages"]
              if rules[r]["flows"] == ["ingress"]}
    assert served["declare_queryable"] == ["ringrotor/v1/mission"]
    assert served["put"] == ["ringrotor/v1/telemetry", "ringrotor/v1/events"]
    assert served["liveliness_token"] == ["ringrotor/v1/alive"]
    assert acl["default_permission"] == "deny"
    with pytest.raises(ValueError, match="both a vehicle"):
        AccessConfig(ground_stations=["v1"], vehicles=["v1"])
