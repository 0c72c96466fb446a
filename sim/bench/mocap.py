"""``ringrotor-sim bench mocap [--profile px4-1.15] [--duration-s 20] [--json]``: motion capture →
MAVLink ODOMETRY → the sim autopilot's EV fusion, measured.

A sim vehicle (``--estimate ev``, the profile's vision parameters, no servo board) serves its
truth pose over the Qualisys RT protocol; an onboard-side client (:class:`MavlinkLink` +
:class:`onboard.mocap.forward.MocapForwarder` with qtm-rt, as the service runs them) forwards
it. The autopilot then takes off on its own estimate (NAV_TAKEOFF to 1 m), hovers for
``--duration-s`` and lands. Reported (from the sim's status file, which knows the truth): the
vision latency (capture in the mocap server → fused by the autopilot), the estimate error against
the truth while airborne, the forwarded rate and the TIMESYNC round trip.
Results: ``results/bench_mocap.json``.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sim.bench.common import results_dir, write_json
from sim.hil import REPO_ROOT, free_port, toml_dump, wait_until


def add_arguments(p) -> None:
    p.add_argument("--profile", default="px4-1.15", choices=["px4-1.13", "px4-1.15", "ardupilot-4.5"],
                   help="sim firmware profile (booted with its vision parameters)")
    p.add_argument("--duration-s", type=float, default=20.0, help="hover time")
    p.add_argument("--json", action="store_true", help="print the results as JSON")


def _status(path: Path) -> dict:
    for _ in range(20):
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            time.sleep(0.02)
    raise RuntimeError("no sim status file")


def run(args) -> int:
    from onboard.mavlink.config import MavlinkLinkConfig
    from onboard.mavlink.link import MavlinkLink
    from onboard.mocap.config import MocapSection
    from onboard.mocap.forward import MocapForwarder
    from sim.mocap.ev_params import vision_params

    if not 1.0 <= args.duration_s <= 150.0:
        print("ringrotor-sim bench mocap: --duration-s must be in [1, 150]", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench_mocap_") as tmp:
        tmp = Path(tmp)
        cfg = tmp / "sim.toml"
        cfg.write_text(toml_dump({"schema_version": 1, "params": vision_params(args.profile),
                                  "battery": {"initial_soc": 1.0}}))
        status, port = tmp / "st.json", free_port()
        argv = [sys.executable, "-m", "sim.cli", "vehicle", "--config", str(cfg), "--servo-board", "none",
                "--mixer", "passthrough", "--autopilot", args.profile, "--estimate", "ev",
                "--status-file", str(status), "--onboard-port", str(port), "--gcs-port", str(free_port())]
        sim = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
        try:
            print(f"bench mocap: sim {args.profile} --estimate ev, qtm-rt → ODOMETRY, hover {args.duration_s:g} s",
                  flush=True)
            st = wait_until(lambda: status.exists() and (s := _status(status)).get("mocap") and s, 20.0, "the sim")
            with MavlinkLink(MavlinkLinkConfig(url=f"udpin:127.0.0.1:{port}")) as link:
                link.wait_connected(10.0)
                fwd = MocapForwarder(MocapSection(enabled=True, port=st["mocap"]["port"]), link)
                fwd.start()
                try:
                    wait_until(link.state_estimate, 15.0, "a local position from the EV fusion")
                    link.arm(3.0)
                    link.takeoff(3.0)
                    wait_until(lambda: _status(status)["pos_enu_m"][2] > 0.9, 20.0, "the take-off")
                    print("bench mocap: airborne on the EV estimate", flush=True)
                    t0, n0 = time.monotonic(), fwd.forwarded
                    time.sleep(args.duration_s)
                    rate_hz = (fwd.forwarded - n0) / (time.monotonic() - t0)
                    airborne = _status(status)
                    link.land(3.0)
                    wait_until(lambda: _status(status)["on_ground"], 30.0, "the landing")
                    stats = fwd.stats()
                finally:
                    fwd.close()
        finally:
            sim.terminate()
            try:
                sim.wait(10)
            except subprocess.TimeoutExpired:
                sim.kill()
    est = airborne["estimate"]
    out = {"profile": args.profile, "hover_s": args.duration_s, "forwarded_hz": round(rate_hz, 1),
           "vision_latency_ms": est["vision_latency_ms"], "pos_err_m": est["pos_err_m"],
           "att_err_deg": est["att_err_deg"], "vel_err_m_s": est["vel_err_m_s"],
           "timesync": stats["timesync"], "mocap_dropouts": stats["dropouts"], "ev_delay_s": est["ev_delay_s"],
           "sim_overruns": airborne["loop"]["overruns"], "sim_steps": airborne["loop"]["steps"]}
    path = write_json(results_dir() / "bench_mocap.json", out)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        lat = out["vision_latency_ms"] or {}
        print(f"mocap → autopilot latency (capture → fused): p50 {lat.get('median')} ms, p99 {lat.get('p99')} ms; "
              f"forwarded {out['forwarded_hz']} Hz; TIMESYNC rtt {out['timesync']['rtt_ms']} ms")
        print(f"estimate vs truth in hover: position rms {out['pos_err_m']['rms'] * 1000:.1f} mm "
              f"(max {out['pos_err_m']['max'] * 1000:.1f}), attitude rms {out['att_err_deg']['rms']:.2f}°, "
              f"velocity rms {out['vel_err_m_s']['rms'] * 1000:.1f} mm/s; sim overruns "
              f"{out['sim_overruns']}/{out['sim_steps']}")
        print(f"results: {path}")
    return 0
