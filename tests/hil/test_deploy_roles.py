"""Install each role where it runs: the onboard role alone (as on the Jetson), the ground-station
role alone (the operator's laptop), both from the lock file; the Jetson install script; and the
service's refusal of a plaintext network listener (secure by default)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import REPO_ROOT, free_tcp_port, to_toml, wait_until

pytestmark = pytest.mark.hil

UV = shutil.which("uv", path=str(Path(sys.executable).parent)) or shutil.which("uv")
needs_uv = pytest.mark.skipif(UV is None, reason="uv is installed by the test extra")
HEAVY_ONBOARD_MUST_NOT_HAVE = ("matplotlib", "psutil", "rich", "mavsdk", "rotorpy")   # plots, gs, sim
HEAVY_GS_MUST_NOT_HAVE = ("casadi", "scipy", "pymavlink")


def source_copy(tmp_path: Path) -> Path:
    """What a deployment installs from, copied so the build leaves nothing in the checkout."""
    dst = tmp_path / "src"
    if not dst.exists():
        skip = shutil.ignore_patterns(".venv", "build", ".cache", "results", "logs", "__pycache__", "*.egg-info",
                                      ".git", ".pytest_cache", ".hypothesis")
        shutil.copytree(REPO_ROOT, dst, ignore=skip)
    return dst


def uv(*args: str, env: dict | None = None, timeout_s: float = 300.0, cwd: Path = REPO_ROOT) -> subprocess.CompletedProcess:
    proc = subprocess.run([UV, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, **(env or {})})
    assert proc.returncode == 0, f"uv {' '.join(args)}:\n{proc.stdout}\n{proc.stderr}"
    return proc


def role_venv(tmp_path: Path, extra: str) -> Path:  # the gs role; the onboard one comes from the install script
    """A fresh venv holding exactly the lock file's set for one role (and the project, not editable)."""
    venv = tmp_path / f"venv-{extra}"
    uv("sync", "--frozen", "--extra", extra, "--no-editable", "--no-dev", "--no-build",
       "--python", sys.executable, env={"UV_PROJECT_ENVIRONMENT": str(venv)}, cwd=source_copy(tmp_path))
    return venv


def installed(venv: Path) -> set[str]:
    out = subprocess.run([str(venv / "bin" / "python"), "-c",
                          "import importlib.metadata as m; print('\\n'.join(d.metadata['Name'].lower() "
                          "for d in m.distributions()))"], capture_output=True, text=True, timeout=60, check=True)
    return set(out.stdout.split())


def run_in(venv: Path, prog: str, *args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(venv / "bin" / prog), *args], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=timeout_s)


@needs_uv
def test_that_the_onboard_role_resolves_to_binary_wheels_for_a_jetson(tmp_path):
    """linux aarch64, CPython 3.11, manylinux_2_28 or older (JetPack 5 has glibc 2.31), wheels only:
    nothing of the onboard role builds from source on the Jetson."""
    req = tmp_path / "onboard.txt"
    uv("export", "--frozen", "--extra", "onboard", "--no-emit-project", "--no-hashes", "-q", "-o", str(req))
    names = {line.split("==")[0] for line in req.read_text().splitlines() if "==" in line}
    assert {"casadi", "pymavlink", "pyserial", "eclipse-zenoh", "numpy"} <= names
    assert not names & set(HEAVY_ONBOARD_MUST_NOT_HAVE), names

    def resolve(requirements: Path) -> subprocess.CompletedProcess:
        return subprocess.run([UV, "pip", "install", "--dry-run", "--no-deps", "--only-binary", ":all:",
                               "--python-platform", "aarch64-manylinux_2_28", "--python-version", "3.11",
                               "--target", str(tmp_path / "target"), "-r", str(requirements)],
                              capture_output=True, text=True, timeout=300)

    ok = resolve(req)
    assert ok.returncode == 0, ok.stderr
    assert f"Would install {len(names)} packages" in ok.stderr + ok.stdout, ok.stderr
    # the same check refuses a package that has no linux-aarch64 wheel (it can fail)
    bad = tmp_path / "bad.txt"
    bad.write_text("motioncapture==1.1\n")
    refused = resolve(bad)
    assert refused.returncode != 0 and "no usable wheels" in refused.stderr


@needs_uv
def test_that_the_ground_station_role_installs_alone_without_casadi_or_a_compiler(tmp_path):
    venv = role_venv(tmp_path, "gs")            # --no-build: wheels only, no compiler involved
    have = installed(venv)
    assert {"mavsdk", "eclipse-zenoh", "ringrotor"} <= have
    assert not have & set(HEAVY_GS_MUST_NOT_HAVE), sorted(have & set(HEAVY_GS_MUST_NOT_HAVE))
    ok = run_in(venv, "ringrotor-gs", "mission", "check", "missions/gap_horizontal.toml")
    assert ok.returncode == 0, ok.stderr
    assert "OK" in ok.stdout
    wrong = run_in(venv, "ringrotor-onboard", "model")
    assert wrong.returncode == 2 and "'onboard' role" in wrong.stderr and "casadi" in wrong.stderr


INSTALL = REPO_ROOT / "deploy" / "install-onboard.sh"


def test_that_the_jetson_install_dry_run_prints_every_step_and_changes_nothing(tmp_path):
    proc = subprocess.run(["bash", str(INSTALL), "--dry-run", "--prefix", str(tmp_path / "opt")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    expected_in_order = [
        "pip install -q uv==",                                   # uv, pinned
        "uv python install 3.11",                                # a Python >= 3.11 beside the system one
        "sync --project", "--frozen --extra onboard",            # the onboard role from the lock file
        "useradd --system", "/etc/ringrotor/onboard.toml",       # user, config under /etc
        "/etc/systemd/system/ringrotor-onboard.service",         # the unit
        "/etc/udev/rules.d/99-ringservo.rules",                  # the udev rule
        "systemctl enable ringrotor-onboard.service",
        "RINGROTOR_CACHE_DIR=/var/lib/ringrotor/cache", "build-solver",   # NMPC built at install
    ]
    pos = 0
    for needle in expected_in_order:
        found = out.find(needle, pos)
        assert found >= 0, f"step {needle!r} missing or out of order in:\n{out}"
        pos = found
    assert not (tmp_path / "opt").exists()   # a dry run changes nothing
    bad = subprocess.run(["bash", str(INSTALL), "--prefix", "relative"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "absolute" in bad.stderr


@pytest.fixture(scope="module")
def staged_install(tmp_path_factory):
    """deploy/install-onboard.sh run for real into a staging root (no user, no systemctl): the
    onboard role alone, from the lock file, in a fresh venv, as on the Jetson."""
    if UV is None:
        pytest.skip("uv is installed by the test extra")
    tmp = tmp_path_factory.mktemp("install")
    root = tmp / "root"
    cache = root / "var/lib/ringrotor/cache/nmpc"
    default_cache = Path(os.environ.get("RINGROTOR_CACHE_DIR", Path.home() / ".cache/ringrotor")) / "nmpc"
    if default_cache.is_dir():      # the machine's solver cache (same problem, same casadi): no rebuild here
        shutil.copytree(default_cache, cache)
    env = {**os.environ, "PATH": f"{Path(UV).parent}:{os.environ['PATH']}"}
    script = source_copy(tmp) / "deploy" / "install-onboard.sh"
    argv = ["bash", str(script), "--root", str(root), "--python", sys.executable]
    first = subprocess.run(argv, capture_output=True, text=True, timeout=900, env=env)
    assert first.returncode == 0, first.stdout + first.stderr
    return root, argv, env, first


def test_that_the_jetson_install_is_idempotent(staged_install):
    root, argv, env, first = staged_install
    venv = root / "opt/ringrotor/.venv"
    assert (root / "etc/ringrotor/onboard.toml").read_text() == (REPO_ROOT / "deploy/onboard.toml").read_text()
    version = run_in(venv, "python", "-c", "from onboard.service.check import expected_firmware as e; "
                     "import types; print(e(types.SimpleNamespace(servo=types.SimpleNamespace(expected_firmware=None)))[0])")
    assert version.stdout.strip() == (REPO_ROOT / "firmware_servo/VERSION").read_text().strip(), version.stderr
    assert (root / "etc/systemd/system/ringrotor-onboard.service").is_file()
    cache = root / "var/lib/ringrotor/cache/nmpc"
    assert list(cache.glob("ringrotor_nmpc_*.so")), "the NMPC solver is not in the installed cache"
    (root / "etc/ringrotor/onboard.toml").write_text((REPO_ROOT / "deploy/onboard.toml").read_text() + "# edited\n")

    second = subprocess.run(argv, capture_output=True, text=True, timeout=600, env=env)
    assert second.returncode == 0, second.stdout + second.stderr
    assert "kept the existing" in second.stdout                     # an edited config survives
    assert (root / "etc/ringrotor/onboard.toml").read_text().endswith("# edited\n")
    assert second.stdout.count("= unchanged:") >= 5, second.stdout
    assert "install -D" not in second.stdout and "already in the cache" in second.stdout + second.stderr


def test_that_the_onboard_role_installs_alone_and_passes_its_preflight_against_the_hil_sim(
        staged_install, tmp_path, sim_vehicle):
    venv = staged_install[0] / "opt/ringrotor/.venv"
    have = installed(venv)
    assert {"casadi", "pymavlink", "ringrotor"} <= have
    assert not have & set(HEAVY_ONBOARD_MUST_NOT_HAVE), sorted(have & set(HEAVY_ONBOARD_MUST_NOT_HAVE))

    model = run_in(venv, "ringrotor-onboard", "model", "--size", "0.349", "--json")
    assert model.returncode == 0, model.stderr
    assert abs(json.loads(model.stdout)["mass_kg"] - 1.665) < 0.05

    wrong = run_in(venv, "ringrotor-sim", "vehicle")
    assert wrong.returncode == 2
    assert wrong.stderr.count("\n") == 1 and "'sim' role" in wrong.stderr and "pip install '.[sim]'" in wrong.stderr

    sim = sim_vehicle({"sim": {"servo_board": "auto"}})
    pty = sim.wait_status(lambda s: s.get("servo_pty"), 20.0, "the servo board pty")["servo_pty"]
    cfg = tmp_path / "onboard.toml"
    cfg.write_text(to_toml({
        "schema_version": 1, "vehicle_id": "rr-role",
        "mavlink": {"url": sim.onboard_url, "px4_mixer": "passthrough"},   # the sim runs --mixer passthrough
        "servo": {"url": pty}, "log": {"dir": str(tmp_path / "logs")},
        "control": {"controller": "lqr"},   # the NMPC cache is the solver test's business
        "zenoh": {"mode": "peer", "listen": [f"tcp/127.0.0.1:{free_tcp_port()}"], "connect": []}}))
    check = run_in(venv, "ringrotor-onboard", "check", "--config", str(cfg), "--json")
    report = json.loads(check.stdout)
    results = {c["name"]: c["result"] for c in report["checks"]}
    assert check.returncode == 0, report
    assert results["mavlink"] == "PASS" and results["servo"] == "PASS" and results["exposure"] == "PASS", report


def test_that_the_service_refuses_a_plaintext_lan_listener_unless_allowed(tmp_path, sim_vehicle):
    cfg = {"schema_version": 1, "vehicle_id": "rr-expose", "servo": {"enabled": False},
           "mavlink": {"px4_mixer": "passthrough"},   # the sim runs --mixer passthrough
           "log": {"dir": str(tmp_path / "logs")}, "control": {"controller": "lqr"},
           "zenoh": {"mode": "peer", "listen": [f"tcp/0.0.0.0:{free_tcp_port()}"], "connect": []}}
    path = tmp_path / "onboard.toml"
    path.write_text(to_toml(cfg))
    base = [sys.executable, "-m", "onboard.cli", "run", "--config", str(path)]
    refused = subprocess.run(base + ["--mavlink-url", "udpin:127.0.0.1:1"], cwd=REPO_ROOT,
                             capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2
    lines = refused.stderr.strip().splitlines()
    assert len(lines) == 1 and "tcp/0.0.0.0" in lines[0] and "plaintext" in lines[0] \
        and "allow_insecure" in lines[0], refused.stderr
    check = subprocess.run([sys.executable, "-m", "onboard.cli", "check", "--config", str(path), "--json",
                            "--timeout-s", "0.5"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    exposure = {c["name"]: c for c in json.loads(check.stdout)["checks"]}["exposure"]
    assert exposure["result"] == "FAIL" and "plaintext" in exposure["reason"]

    cfg["zenoh"]["allow_insecure"] = True
    path.write_text(to_toml(cfg))
    sim = sim_vehicle()
    log_path = tmp_path / "service.log"
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen(base + ["--mavlink-url", sim.onboard_url, "--duration-s", "30"], cwd=REPO_ROOT,
                                stdout=log_file, stderr=subprocess.STDOUT, text=True)
        try:
            wait_until(lambda: "running" in log_path.read_text() or proc.poll() is not None, 60.0,
                       "the service to start")
            assert proc.poll() is None, log_path.read_text()
            assert "rr-expose running" in log_path.read_text()
        finally:
            proc.terminate()
            proc.wait(timeout=15)


def test_that_flashing_a_released_hex_needs_avrdude_only(tmp_path):
    """`make -C firmware_servo upload HEX_FILE=...` on the Jetson: no AVR compiler in the recipe."""
    hex_file = tmp_path / "servo_fw-1.0.0.hex"
    hex_file.write_text(":00000001FF\n")
    plan = subprocess.run(["make", "-n", "-C", str(REPO_ROOT / "firmware_servo"), "upload",
                           f"HEX_FILE={hex_file}", "PORT=/dev/ttyUSB9"], capture_output=True, text=True, timeout=30)
    assert plan.returncode == 0, plan.stderr
    assert "avr-gcc" not in plan.stdout and "avr-objcopy" not in plan.stdout
    assert f"avrdude -p atmega328p -c arduino -P /dev/ttyUSB9 -b 115200 -D -U flash:w:{hex_file}:i" in plan.stdout
