"""``ringrotor-onboard check --config FILE [--json]``: preflight of the onboard service.

Checks, each with its own timeout (they run in parallel, so the whole check takes about the
longest one): the config is valid; the autopilot answers (MAVLink heartbeat and a state
estimate) and would honour ``[mavlink] offboard_mode`` (its AUTOPILOT_VERSION and parameters,
:mod:`onboard.mavlink.firmware`; a refusal names the parameter or firmware to change); the servo board answers and runs the expected firmware (``[servo]
expected_firmware``, else ``firmware_servo/VERSION``); the NMPC solver for this exact problem
is in the cache (never compiled here); the log directory is writable; the Zenoh endpoints
parse; ``[service]`` CPU affinity and scheduling are granted (WARN with the reason when not). Exit code 0 when nothing FAILs (WARNs allowed), 1 when a check FAILs, 2 for bad input
(an unreadable or invalid config: the other checks are not run).
"""
from __future__ import annotations

import argparse
import enum
import json
import logging
import math
import os
import re
import shutil
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import msgspec

from onboard.errors import ConfigError, RingRotorError

log = logging.getLogger(__name__)

def _firmware_version_file() -> Path:
    """firmware_servo/VERSION of the checkout, else the copy an installed package carries
    (pyproject's data-files: <prefix>/share/ringrotor/firmware_servo/VERSION)."""
    here = Path(__file__).resolve().parents[2] / "firmware_servo" / "VERSION"
    installed = Path(sys.prefix) / "share" / "ringrotor" / "firmware_servo" / "VERSION"
    return here if here.is_file() or not installed.is_file() else installed


FIRMWARE_VERSION_FILE = _firmware_version_file()
GRACE_S = 1.0              # a check that overruns its own timeout by this much is reported FAIL
MIN_FREE_DISK_MB = 200.0   # a flight log takes a few MB per minute of flight


class Verdict(str, enum.Enum):
    PASS = "PASS"
    WARN = "WARN"
    FAIL = "FAIL"


@dataclass(frozen=True)
class CheckResult:
    name: str
    verdict: Verdict
    reason: str
    elapsed_s: float


@dataclass(frozen=True)
class Target:
    """What the checks look at: the validated config plus the command-line overrides."""

    cfg: object                 # ServiceConfig
    mavlink_section: object     # MavlinkSection
    link_cfg: object            # MavlinkLinkConfig
    servo_url: str
    log_dir: str
    timeout_s: float


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="service TOML (see config/onboard.example.toml)")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.add_argument("--timeout-s", type=float, default=3.0,
                   help="timeout of each check that waits for a device (default 3 s; heartbeats are 1 Hz)")
    p.add_argument("--mavlink-url", default=None, help="override [mavlink] url")
    p.add_argument("--servo-url", default=None, help="override [servo] url")
    p.add_argument("--log-dir", default=None, help="override [log] dir")


# ------------------------------------------------------------------------------------- checks
def check_mavlink(t: Target) -> tuple[Verdict, str]:
    from onboard.errors import LinkError, LinkTimeout
    from onboard.mavlink.link import MavlinkLink

    url = t.link_cfg.url
    link = MavlinkLink(t.link_cfg)
    t0 = time.monotonic()
    try:
        try:
            link.open()
        except LinkError as exc:
            return Verdict.FAIL, f"{exc} (is the service already running on it?)"
        try:
            link.wait_connected(t.timeout_s)
        except LinkTimeout:
            stats = link.stats()
            hint = f"; {stats.signing_rejected} unsigned/badly signed messages dropped (signing key?)" \
                if stats.signing_rejected or stats.signing_bad_signature else ""
            return Verdict.FAIL, f"no autopilot heartbeat on {url} within {t.timeout_s:g} s{hint}"
        hb_s = time.monotonic() - t0
        from onboard.mavlink.firmware import offboard_verdict, probe

        info = probe(link, t.timeout_s)
        refusals, notes = offboard_verdict(info, t.mavlink_section.offboard_mode, t.mavlink_section.px4_mixer)
        while link.state_estimate() is None and time.monotonic() - t0 < t.timeout_s:
            time.sleep(0.02)
        status = link.autopilot_status()
        text = (f"heartbeat after {hb_s:.2f} s on {url}, {info.name}, mode {status.mode.name}, "
                f"{'ARMED' if status.armed else 'disarmed'}")
        if refusals:
            return Verdict.FAIL, text + f"; offboard_mode {t.mavlink_section.offboard_mode} refused: " + \
                "; ".join(refusals)
        if notes:
            text += " (" + "; ".join(notes) + ")"
        battery = status.battery_remaining
        if math.isfinite(battery):
            text += f", battery {battery:.0%}"
        if link.state_estimate() is None:
            return Verdict.WARN, text + f"; no state estimate within {t.timeout_s:g} s"
        if math.isfinite(battery) and battery < t.cfg.mission.low_battery_frac:
            return Verdict.FAIL, text + f"; below mission.low_battery_frac {t.cfg.mission.low_battery_frac:.0%}"
        if status.armed:
            return Verdict.WARN, text + "; already armed"
        return Verdict.PASS, text
    finally:
        link.close()


def expected_firmware(cfg) -> tuple[str | None, str]:
    """(version, where it came from): the config's, else firmware_servo/VERSION."""
    if cfg.servo.expected_firmware:
        return cfg.servo.expected_firmware.strip(), "servo.expected_firmware"
    try:
        return FIRMWARE_VERSION_FILE.read_text().strip(), str(FIRMWARE_VERSION_FILE.name)
    except OSError:
        return None, ""


def check_servo(t: Target) -> tuple[Verdict, str]:
    from onboard.errors import LinkError
    from onboard.servo import protocol as p
    from onboard.servo.link import ServoLink, ServoLinkConfig, ServoLinkState

    cfg = t.cfg.servo
    if not cfg.enabled:
        return Verdict.WARN, "disabled in [servo]: the vehicle cannot morph"
    link = ServoLink(ServoLinkConfig(port_url=t.servo_url, baudrate=cfg.baud,
                                     call_timeout_s=min(cfg.timeout_s, t.timeout_s)))
    t0 = time.monotonic()
    try:
        link.start()
        try:
            link.wait_for_state(ServoLinkState.CONNECTED, t.timeout_s)
            version = link.get_version(timeout_s=max(0.2, t.timeout_s - (time.monotonic() - t0)))
        except LinkError as exc:
            missing = t.servo_url.startswith("/") and not os.path.exists(t.servo_url)
            return Verdict.FAIL, (f"no answer from the board on {t.servo_url} within {t.timeout_s:g} s"
                                  + (" (no such device)" if missing else f": {exc}"))
        sample = link.latest_state()
        text = f"firmware {version.firmware_version} (protocol {version.protocol_version})"
        if sample is not None:
            text += f", size {sample.state.size_m:.3f} m"
        if version.protocol_version != p.PROTOCOL_VERSION:
            return Verdict.FAIL, text + f"; this onboard speaks protocol {p.PROTOCOL_VERSION}"
        want, source = expected_firmware(t.cfg)
        if want is None:
            return Verdict.WARN, text + "; no expected version (set servo.expected_firmware)"
        if version.firmware_version.strip() != want:
            return Verdict.FAIL, text + f"; expected {want} ({source}): flash the board"
        if sample is not None and sample.state.flags & p.StateFlag.SENSOR_FAULT:
            return Verdict.FAIL, text + "; the board reports SENSOR_FAULT"
        return Verdict.PASS, text + f", matches {source}"
    finally:
        link.close()


def solver_library(cfg) -> Path | None:
    """The cache file the service would load for its NMPC (None when it uses none): the
    config's own ``cfg.nmpc`` (period, horizon and cache directory resolved by the config)."""
    if cfg.control.controller != "nmpc":
        return None
    from onboard.control.nmpc.codegen import cache_key, library_path
    from onboard.control.nmpc.problem import NmpcProblem
    from onboard.control.nmpc.solver import LIB_NAME
    from onboard.model import VehicleModel

    model = VehicleModel.from_toml(cfg.vehicle_model) if cfg.vehicle_model else VehicleModel.default()
    nmpc = cfg.nmpc
    problem = NmpcProblem(nmpc, model.spin_ccw)
    return library_path(nmpc.cache_path, LIB_NAME, cache_key(problem.key_material(), nmpc.opt_flags))


def check_solver(t: Target) -> tuple[Verdict, str]:
    import casadi as ca

    lib = solver_library(t.cfg)
    if lib is None:
        return Verdict.PASS, f"not needed (controller {t.cfg.control.controller})"
    if not lib.exists():
        option = f" --cache-dir {lib.parent}" if t.cfg.control.solver_cache_dir else ""
        return Verdict.FAIL, f"missing {lib.name} in {lib.parent} — run ringrotor-onboard build-solver{option}"
    try:
        ca.external("rti_prep", str(lib))
    except RuntimeError as exc:
        return Verdict.FAIL, f"{lib} does not load ({str(exc).splitlines()[0]}): delete it, run build-solver"
    return Verdict.PASS, f"cached {lib} ({lib.stat().st_size / 1e6:.1f} MB)"


def check_log_dir(t: Target) -> tuple[Verdict, str]:
    if not t.cfg.log.enabled:
        return Verdict.WARN, "flight log disabled in [log]"
    path = Path(t.log_dir).expanduser().absolute()
    existed = path.is_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)   # the service would create it as well
        with tempfile.NamedTemporaryFile(dir=path, prefix=".preflight-"):
            pass
    except OSError as exc:
        return Verdict.FAIL, f"{path} is not writable: {exc.strerror or exc}"
    text = f"{path} {'writable' if existed else 'created, writable'}"
    free_mb = shutil.disk_usage(path).free / 1e6
    if free_mb < MIN_FREE_DISK_MB:
        return Verdict.WARN, text + f"; only {free_mb:.0f} MB free"
    return Verdict.PASS, text + f", {free_mb / 1e3:.1f} GB free"


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d+)$")


def check_zenoh(t: Target) -> tuple[Verdict, str]:
    from onboard.comms.config import to_zenoh, zenoh_config_from_table

    if t.cfg.zenoh is None:
        return Verdict.WARN, "no [zenoh] section: no ground station can reach the vehicle"
    zcfg = zenoh_config_from_table(t.cfg.zenoh, "zenoh")
    problems, warnings = [], []
    for role, endpoints in (("listen", zcfg.listen), ("connect", zcfg.connect)):
        for ep in endpoints:
            m = _ENDPOINT.match(ep)
            if m is None or not 0 < int(m.group(3)) < 65536:
                problems.append(f"zenoh.{role} {ep!r} is not PROTO/HOST:PORT (tcp, udp, tls, quic, ws)")
                continue
            host = m.group(2).strip("[]")
            if role == "listen" and host in ("0.0.0.0", "::") and m.group(1) != "tls":
                warnings.append(f"{ep} listens on every interface without TLS")
            if role == "listen" and m.group(1) in ("tcp", "tls") and _tcp_in_use(host, int(m.group(3))):
                warnings.append(f"{ep} is in use (the service already running?)")
    tls = msgspec.structs.asdict(zcfg.tls) if zcfg.tls else {}
    for name, value in {**tls, "usrpwd_dictionary_file": zcfg.usrpwd_dictionary_file,
                        "password_file": zcfg.password_file}.items():
        if isinstance(value, str) and not Path(value).is_file():
            problems.append(f"zenoh.{'tls.' if name in tls else ''}{name}: no such file {value}")
    if not problems:
        try:
            to_zenoh(zcfg, t.cfg.vehicle_id)   # zenoh's own parser; no session is opened
        except ConfigError as exc:
            problems.append(str(exc))
    if problems:
        return Verdict.FAIL, "; ".join(problems)
    text = f"{zcfg.mode}, listen {', '.join(zcfg.listen) or '-'}, connect {', '.join(zcfg.connect) or '-'}"
    if zcfg.multicast_scouting:
        warnings.append("multicast scouting on: reaches the LAN")
    return (Verdict.WARN, text + "; " + "; ".join(warnings)) if warnings else (Verdict.PASS, text)


def _tcp_in_use(host: str, port: int) -> bool:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def check_exposure(t: Target) -> tuple[Verdict, str]:
    """Secure by default (onboard/comms/exposure.py): a network endpoint off loopback needs
    encryption, authentication and access rules (Zenoh) or signing (MAVLink UDP)."""
    from onboard.comms.exposure import assess_service

    e = assess_service(t.cfg, t.mavlink_section, t.link_cfg)
    if e.problems:
        return Verdict.FAIL, e.describe() + "; or set allow_insecure = true in that section"
    return (Verdict.WARN if e.waived else Verdict.PASS), e.describe()


def check_mocap_lazy(t: Target) -> tuple[Verdict, str]:
    from onboard.mocap.check import check_mocap   # lazy: qtm-rt only when [mocap] is on

    return check_mocap(t)


def check_process(t: Target) -> tuple[Verdict, str]:
    """``[service]`` CPU affinity and scheduling, tried on this process (the service gets the
    same under the same unit): PASS when granted, WARN with the reason when refused."""
    from onboard.service.realtime import apply_process_settings

    svc = t.cfg.service
    got = apply_process_settings(svc.cpu_affinity, svc.sched_policy, svc.sched_priority)
    return (Verdict.PASS if got.granted else Verdict.WARN), got.summary()


CHECKS: tuple[tuple[str, Callable[[Target], tuple[Verdict, str]]], ...] = (
    ("mavlink", check_mavlink), ("servo", check_servo), ("solver", check_solver),
    ("log_dir", check_log_dir), ("zenoh", check_zenoh), ("exposure", check_exposure),
    ("mocap", check_mocap_lazy),
    ("process", check_process),
)


# ------------------------------------------------------------------------------------- runner
def load_target(args) -> Target:
    """The validated config with the overrides applied; ConfigError on bad input."""
    from onboard.mavlink.config import link_config_from_table
    from onboard.service.config import load_service_config, mavlink_service

    if not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
        raise ConfigError(f"--timeout-s must be a positive number of seconds, got {args.timeout_s!r}")
    cfg = load_service_config(args.config)
    section, link_cfg = mavlink_service(cfg, args.config)
    if args.mavlink_url:
        link_cfg = link_config_from_table({**msgspec.to_builtins(link_cfg), "url": args.mavlink_url}, "--mavlink-url")
    if cfg.vehicle_model:
        from onboard.model import VehicleModel

        VehicleModel.from_toml(cfg.vehicle_model)   # an invalid model file is bad input too
    return Target(cfg, section, link_cfg, args.servo_url or cfg.servo.url, args.log_dir or cfg.log.dir,
                  args.timeout_s)


def run_checks(target: Target) -> list[CheckResult]:
    """Every check in its own daemon thread; one that overruns its timeout is a FAIL."""
    slots: dict[str, CheckResult] = {}

    def work(name: str, fn) -> None:
        t0 = time.monotonic()
        try:
            verdict, reason = fn(target)
        except RingRotorError as exc:
            verdict, reason = Verdict.FAIL, str(exc)
        except Exception as exc:  # noqa: BLE001 - a preflight reports, it does not crash
            log.exception("check %s raised", name)
            verdict, reason = Verdict.FAIL, f"{type(exc).__name__}: {exc}"
        slots[name] = CheckResult(name, verdict, reason, time.monotonic() - t0)

    threads = [threading.Thread(target=work, args=c, name=f"check-{c[0]}", daemon=True) for c in CHECKS]
    t0 = time.monotonic()
    for th in threads:
        th.start()
    budget = target.timeout_s * 2 + GRACE_S   # connect + request, for the slowest check
    for th in threads:
        th.join(max(0.0, budget - (time.monotonic() - t0)))
    return [slots.get(name) or CheckResult(name, Verdict.FAIL, f"did not finish within {budget:g} s",
                                           time.monotonic() - t0) for name, _ in CHECKS]


def exit_code(results: list[CheckResult]) -> int:
    return 1 if any(r.verdict is Verdict.FAIL for r in results) else 0


def render_table(results: list[CheckResult], file=None) -> None:
    file = file or sys.stdout
    width = max(len(r.name) for r in results)
    print(f"{'CHECK'.ljust(width)}  RESULT  {'TIME':>6}  REASON", file=file)
    for r in results:
        print(f"{r.name.ljust(width)}  {r.verdict.value:<6}  {r.elapsed_s:5.2f}s  {r.reason}", file=file)


def run(args) -> int:
    t0 = time.monotonic()
    try:
        target = load_target(args)
    except RingRotorError as exc:
        results = [CheckResult("config", Verdict.FAIL, str(exc), time.monotonic() - t0)]
        code = 2
    else:
        c = target.cfg.control
        results = [CheckResult("config", Verdict.PASS,
                               f"{args.config}: vehicle {target.cfg.vehicle_id}, {c.controller} (fallback "
                               f"{c.fallback}), offboard {target.mavlink_section.offboard_mode}",
                               time.monotonic() - t0)]
        results += run_checks(target)
        code = exit_code(results)
    if args.json:
        print(json.dumps({"config": str(args.config), "exit_code": code, "ok": code == 0,
                          "checks": [{"name": r.name, "result": r.verdict.value, "reason": r.reason,
                                      "elapsed_s": round(r.elapsed_s, 3)} for r in results]}, indent=1))
    else:
        render_table(results)
        print({0: "preflight: all checks passed", 1: "preflight: FAILED",
               2: "preflight: bad input"}[code] + f" ({time.monotonic() - t0:.1f} s)")
    return code
