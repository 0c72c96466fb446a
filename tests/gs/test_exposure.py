"""Secure by default: which endpoints count as exposed, and what makes them acceptable."""
from __future__ import annotations

import pytest

from onboard.comms.config import ZenohConfig, zenoh_config_from_table
from onboard.comms.exposure import InsecureExposure, assess, enforce, is_loopback_host, mavlink_problems

TLS = {"root_ca_certificate": "ca.pem", "listen_certificate": "v.pem", "listen_private_key": "v.key",
       "enable_mtls": True}


@pytest.mark.parametrize("host,loop", [("127.0.0.1", True), ("127.4.5.6", True), ("[::1]", True),
                                       ("localhost", True), ("0.0.0.0", False), ("::", False),
                                       ("192.168.1.20", False), ("vehicle.local", False)])
def test_that_only_loopback_addresses_count_as_loopback(host, loop):
    assert is_loopback_host(host) is loop


def test_that_a_plaintext_lan_listener_is_refused_with_the_endpoint_and_the_fix_named():
    cfg = ZenohConfig(listen=["tcp/192.168.1.20:7447"])
    with pytest.raises(InsecureExposure) as err:
        enforce(assess(cfg), "ringrotor-onboard")
    text = str(err.value)
    assert "tcp/192.168.1.20:7447" in text and "plaintext" in text and "allow_insecure" in text
    assert "\n" not in text


def test_that_tls_without_access_rules_is_still_refused_and_tls_with_them_is_accepted():
    no_rules = zenoh_config_from_table({"listen": ["tls/0.0.0.0:7447"], "tls": TLS})
    assert "no [zenoh.access]" in assess(no_rules).problems[0]
    secure = zenoh_config_from_table({"listen": ["tls/0.0.0.0:7447"], "tls": TLS,
                                      "access": {"ground_stations": ["gs1"]}})
    assert assess(secure).problems == ()


def test_that_allow_insecure_waives_the_refusal_but_keeps_it_reported():
    cfg = ZenohConfig(listen=["tcp/0.0.0.0:7447"], allow_insecure=True)
    e = assess(cfg)
    assert e.problems == () and "plaintext" in e.waived[0]
    enforce(e, "x")   # does not raise


def test_that_a_mavlink_udp_endpoint_off_loopback_needs_signing_and_serial_does_not():
    assert mavlink_problems("udpin:0.0.0.0:14540", signed=False)
    assert mavlink_problems("udpin:0.0.0.0:14540", signed=True) == []
    assert mavlink_problems("udpin:127.0.0.1:14540", signed=False) == []
    assert mavlink_problems("/dev/ttyTHS0", signed=False) == []
    assert assess(None, "udpout:10.0.0.2:14550", False, mavlink_allow_insecure=True).waived


def test_that_the_example_config_the_jetson_install_puts_under_etc_is_the_secure_one():
    """deploy/onboard.toml listens on every interface, so it passes only with TLS, mTLS and access
    rules, and with nothing waived by allow_insecure."""
    from onboard.comms.exposure import assess_service
    from onboard.service.config import load_service_config, mavlink_service
    from sim.hil import REPO_ROOT

    path = REPO_ROOT / "deploy" / "onboard.toml"
    cfg = load_service_config(path)
    section, link_cfg = mavlink_service(cfg, path)
    assert any(not is_loopback_host(ep.split("/", 1)[1].rsplit(":", 1)[0]) for ep in cfg.zenoh["listen"])
    exposure = assess_service(cfg, section, link_cfg)
    assert exposure.problems == () and exposure.waived == (), exposure


def test_that_the_router_refuses_a_plaintext_lan_listener_in_one_line():
    import socket
    import subprocess
    import sys

    from sim.hil import REPO_ROOT, free_port

    endpoint = f"tcp/0.0.0.0:{free_port(socket.SOCK_STREAM)}"
    res = subprocess.run([sys.executable, "-m", "groundstation.cli", "router", "--listen", endpoint], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=30)   # a router that starts runs until killed
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.count("\n") == 1 and endpoint in res.stderr and "plaintext" in res.stderr \
        and "allow_insecure" in res.stderr, res.stderr
