"""``ringrotor-onboard check``: the preflight against a running sim vehicle with its servo board
(the real firmware under simavr), and its failures (nothing on the MAVLink port, wrong firmware,
missing solver, bad config)."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from .conftest import REPO_ROOT, free_tcp_port, free_udp_port, to_toml

pytestmark = pytest.mark.hil


def run_check(cfg: dict | None, tmp_path, *extra: str, timeout_s: float = 60.0, text: str | None = None):
    path = tmp_path / "onboard.toml"
    path.write_text(text if text is not None else to_toml(cfg))
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "onboard.cli", "check", "--config", str(path), "--json", *extra],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=timeout_s)
    elapsed = time.monotonic() - t0
    report = json.loads(proc.stdout) if proc.stdout.strip().startswith("{") else None
    assert report is not None, proc.stdout + proc.stderr
    assert report["exit_code"] == proc.returncode
    return proc.returncode, {c["name"]: c for c in report["checks"]}, elapsed


@pytest.fixture(scope="module")
def solver_cache():
    """The service's NMPC library in the default cache (built once per machine; the HIL flight
    tests need the same file)."""
    subprocess.run([sys.executable, "-m", "onboard.cli", "build-solver"], cwd=REPO_ROOT, check=True,
                   capture_output=True, timeout=900)


@pytest.fixture
def vehicle(sim_vehicle):
    sim = sim_vehicle({"sim": {"servo_board": "simavr"}})
    st = sim.wait_status(lambda s: s.get("servo_pty"), 20.0, "the servo board pty")
    assert st["servo_board"] == "simavr"
    return sim, st["servo_pty"]


def service_config(tmp_path, mavlink_url: str, servo_url: str, **servo) -> dict:
    return {"schema_version": 1, "vehicle_id": "rr-check",
            "mavlink": {"url": mavlink_url, "px4_mixer": "passthrough"}, "servo": {"url": servo_url, **servo},
            "log": {"dir": str(tmp_path / "logs")},
            "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_tcp_port()}"], "connect": []}}


@pytest.mark.simavr
def test_that_every_check_passes_against_the_sim_vehicle_with_its_servo_board(vehicle, solver_cache, tmp_path):
    sim, pty = vehicle
    rc, checks, _ = run_check(service_config(tmp_path, sim.onboard_url, pty), tmp_path)
    assert rc == 0, checks
    assert {c["result"] for c in checks.values()} == {"PASS"}, checks
    version = (REPO_ROOT / "firmware_servo" / "VERSION").read_text().strip()
    assert f"firmware {version}" in checks["servo"]["reason"]
    assert "cached" in checks["solver"]["reason"]
    assert (tmp_path / "logs").is_dir()


@pytest.mark.simavr
def test_that_a_wrong_expected_firmware_fails_the_servo_check(vehicle, tmp_path):
    sim, pty = vehicle
    cfg = service_config(tmp_path, sim.onboard_url, pty, expected_firmware="9.9.9")
    cfg["control"] = {"controller": "lqr"}
    rc, checks, _ = run_check(cfg, tmp_path)
    assert rc == 1
    assert checks["servo"]["result"] == "FAIL" and "expected 9.9.9" in checks["servo"]["reason"]
    assert checks["mavlink"]["result"] == "PASS"
    assert checks["solver"]["result"] == "PASS"   # the LQR needs no solver


@pytest.mark.parametrize("scheme", ["udpin", "udpout"])
def test_that_nothing_on_the_mavlink_port_fails_within_the_timeout(scheme, tmp_path):
    cfg = service_config(tmp_path, f"{scheme}:127.0.0.1:{free_udp_port()}", str(tmp_path / "no-such-pty"))
    cfg["control"] = {"solver_cache_dir": str(tmp_path / "empty-cache")}
    rc, checks, elapsed = run_check(cfg, tmp_path, "--timeout-s", "1.0")
    assert rc == 1
    assert checks["mavlink"]["result"] == "FAIL" and "no autopilot heartbeat" in checks["mavlink"]["reason"]
    assert 1.0 <= checks["mavlink"]["elapsed_s"] < 2.0
    assert checks["servo"]["result"] == "FAIL" and "no such device" in checks["servo"]["reason"]
    assert checks["solver"]["result"] == "FAIL"
    assert "missing" in checks["solver"]["reason"] and "ringrotor-onboard build-solver" in checks["solver"]["reason"]
    assert checks["log_dir"]["result"] == "PASS" and checks["zenoh"]["result"] == "PASS"
    assert elapsed < 15.0


@pytest.mark.parametrize("text, field", [
    ('schema_version = 1\n[control]\ncontroler = "nmpc"\n', "controler"),
    ('schema_version = 1\n[servo]\nbaud = "fast"\n', "servo.baud"),
    ('schema_version = 7\n', "schema_version"),
    ('schema_version = 1\n[mavlink\n', "TOML"),
])
def test_that_a_bad_config_exits_2_naming_the_field(text, field, tmp_path):
    rc, checks, _ = run_check(None, tmp_path, text=text)
    assert rc == 2
    assert list(checks) == ["config"] and checks["config"]["result"] == "FAIL"
    assert field in checks["config"]["reason"]


def test_that_unparsable_zenoh_endpoints_fail_the_zenoh_check(tmp_path):
    cfg = service_config(tmp_path, f"udpin:127.0.0.1:{free_udp_port()}", "loop://")
    cfg["servo"]["enabled"] = False
    cfg["control"] = {"controller": "pid"}
    cfg["zenoh"]["connect"] = ["tcp/127.0.0.1", "tcp/127.0.0.1:70000"]
    rc, checks, _ = run_check(cfg, tmp_path, "--timeout-s", "0.5")
    assert rc == 1
    assert checks["zenoh"]["result"] == "FAIL"
    assert "'tcp/127.0.0.1'" in checks["zenoh"]["reason"] and "70000" in checks["zenoh"]["reason"]
    assert checks["servo"]["result"] == "WARN"
