"""The onboard service flies the simulated vehicle: separate processes, real UDP, a real pty.

The built-in flight runs the real servo firmware under simavr (a ``simavr`` test: required under
``make test``); the onboard service runs unchanged, with the NMPC, from its config file.
"""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from .conftest import to_toml, wait_until

pytestmark = pytest.mark.hil

# Tracking bounds against the sim's truth: 2x the worst of 5 runs (2026-12-18, sim and service
# pinned and SCHED_RR as the HIL rig runs them, the machine loaded by two other jobs): built-in
# 11.2 / 11.4 / 11.2 / 16.4 / 11.8 mm mean, 74 / 76 / 76 / 175 / 88 mm max (the 175 mm: one run);
# the offboard modes' hover-morph 70-90 mm max in both modes.
BUILTIN_MEAN_M, BUILTIN_MAX_M = 0.033, 0.35
MODES_MAX_M = 0.18
CHANNELS = ("/state", "/reference", "/commands", "/thrusts", "/size", "/solver", "/links", "/events",
            "/payload", "/mission")


def truth_error(sim, log) -> np.ndarray:
    """|sim truth - the service's reference| at each /reference instant (NaN where the truth log
    has a hole: at most 1 %; use nanmean/nanmax)."""
    from sim.truth_log import tracking_error_m

    err = tracking_error_m(sim.truth(), log["/reference"].t_s, log["/reference"].array("pos_enu_m"))
    assert np.isfinite(err).mean() > 0.99, "the truth log does not cover the flight"
    return err


def fly(sim_vehicle, processes, tmp_path, *, mission: str | None = None, offboard_mode: str = "motors",
        board: str = "simavr", extra_sim: dict | None = None, timeout_s: float = 120.0,
        sim_tables: dict | None = None, mavlink: dict | None = None):
    """Start the sim and the onboard service; fly ``mission`` (default: the built-in sequence).
    ``sim_tables``: more tables of the sim config (e.g. autopilot profile, params); ``mavlink``:
    more keys of the service's [mavlink]."""
    from sim.mocap.ev_params import vision_params

    tables = dict(sim_tables or {})   # the estimator configured for vision (docs/mocap.md), unless the test says
    tables["params"] = {**vision_params(tables.get("autopilot", {}).get("profile", "px4-1.13")),
                        **tables.get("params", {})}
    sim = sim_vehicle({"sim": {"servo_board": board, **(extra_sim or {})}, **tables}, estimate="ev")
    st = sim.wait_status(lambda s: s.get("servo_pty"), 20.0, "the servo board pty")
    assert st["servo_board"] == board, st["servo_board"]   # the board that runs, as the sim names it
    sim.settle()
    cfg = {
        "schema_version": 1, "vehicle_id": "rr-test",
        "service": sim.placement.service_table(),   # its own core and SCHED_RR, as the HIL rig runs it
        "mavlink": {"url": sim.onboard_url, "offboard_mode": offboard_mode, "connect_timeout_s": 10.0,
                    "px4_mixer": "passthrough", **(mavlink or {})},
        "servo": {"url": st["servo_pty"]},
        "log": {"dir": str(tmp_path / "logs")},
        # the state comes only through mocap → ODOMETRY → the sim autopilot's EV fusion
        "mocap": {"enabled": True, "port": st["mocap"]["port"], "body": st["mocap"]["body"],
                  "capture_latency_s": st["mocap"]["latency_s"]},
    }
    cfg_path = tmp_path / "onboard.toml"
    cfg_path.write_text(to_toml(cfg))
    status = tmp_path / "service_status.json"
    argv = [sys.executable, "-m", "onboard.cli", "-v", "run", "--config", str(cfg_path), "--exit-when-done",
            "--status-file", str(status), "--duration-s", str(timeout_s)]
    argv += ["--mission", mission] if mission else ["--autostart", "builtin"]
    svc = processes("onboard", argv)
    wait_until(lambda: not svc.alive(), timeout_s + 30, "the onboard service to finish its mission", period_s=0.2)
    assert svc.proc.returncode == 0, svc.output()[-3000:]
    result = json.loads(status.read_text())
    if sim.placement.realtime:   # the service ran as asked: its own core, SCHED_RR
        assert result["process"]["sched_policy"] == "rr" and not result["process"]["refused"], result["process"]
    return sim, result, sorted((tmp_path / "logs").glob("*.mcap"))[-1]


@pytest.mark.simavr
def test_that_the_onboard_service_flies_the_builtin_sequence_in_hil(sim_vehicle, processes, tmp_path):
    from onboard.service.flightlog import read_flight_log

    sim, status, log_path = fly(sim_vehicle, processes, tmp_path)
    assert status["mission"] == "completed"
    final = sim.status()
    assert final["servo_board"] == "simavr" and not final["crashed"]
    assert final["on_ground"] and not final["armed"]
    # the autopilot's estimate came only from the forwarded mocap (its own IMU + vision fusion)
    est, mocap = final["estimate"], status["mocap"]
    print(f"\nmocap → autopilot: latency {est['vision_latency_ms']} ms; estimate error vs truth in flight: "
          f"pos {est['pos_err_m']} m, att {est['att_err_deg']} deg, vel {est['vel_err_m_s']} m/s; "
          f"forwarded {mocap['forwarded']}, dropouts {mocap['dropouts']}, timesync {mocap['timesync']}")
    assert est["source"] == "ev" and est["vision_samples"] > 500 and est["resets"] == 0
    assert est["pos_err_m"]["rms"] < 0.03 and est["att_err_deg"]["rms"] < 2.0, est
    assert mocap["forwarded"] > 1000 and mocap["jumps"] == 0 and mocap["timesync"]["synced"]
    log = read_flight_log(log_path)
    for channel in CHANNELS:
        assert len(log[channel]) > 0, channel
    # tracking while flying (phase "flying" in /commands), incl. the 8-figure at 1.5 m/s
    flying = np.array([m.get("phase") == "flying" for m in log["/commands"].messages])
    state, ref = log["/state"].array("pos_enu_m"), log["/reference"].array("pos_enu_m")
    assert len(state) == len(ref) == len(flying)
    t_fly = log["/commands"].t_s[flying]
    # > 20 s of flight; one step per state (100 Hz), fewer when a loaded machine delays the sim's
    assert t_fly[-1] - t_fly[0] > 20.0 and flying.sum() > 50 * (t_fly[-1] - t_fly[0])
    # judged against the sim's TRUE position (its truth log), not the service's estimate
    err = truth_error(sim, log)[flying]
    print(f"\n[builtin] truth tracking error mean {np.nanmean(err) * 1e3:.1f} mm, max {np.nanmax(err) * 1e3:.1f} mm; "
          f"estimate vs reference max {np.max(np.linalg.norm(state - ref, axis=1)[flying]) * 1e3:.1f} mm")
    assert np.nanmean(err) < BUILTIN_MEAN_M and np.nanmax(err) < BUILTIN_MAX_M, (np.nanmean(err), np.nanmax(err))
    # it really morphed L -> S -> L and flew the figure
    size = log["/size"].array("size_m")
    assert size.min() < 0.29 and size.max() > 0.41
    assert np.ptp(state[:, 0]) > 2.5
    assert status["fallback_steps"] == 0


@pytest.mark.parametrize("offboard_mode", ["motors", "rates"])
def test_that_both_offboard_modes_fly_hover_and_morph(offboard_mode, sim_vehicle, processes, tmp_path):
    """motors: SET_ACTUATOR_CONTROL_TARGET; rates: SET_ATTITUDE_TARGET (body rates + thrust), which the
    sim autopilot turns into motor thrusts with its own rate controller, as stock PX4 would."""
    from onboard.service.flightlog import read_flight_log

    mission = tmp_path / "hover_morph.toml"
    mission.write_text('schema_version = 1\nmission_id = "hover-morph"\n'
                       '[[steps]]\ntype = "takeoff"\naltitude_m = 1.0\n[[steps]]\ntype = "morph"\nsize_m = 0.284\n'
                       '[[steps]]\ntype = "morph"\nsize_m = 0.414\n[[steps]]\ntype = "land"\n')
    sim, status, log_path = fly(sim_vehicle, processes, tmp_path, mission=str(mission), offboard_mode=offboard_mode,
                                board="shared-lib")
    assert status["mission"] == "completed" and not sim.status()["crashed"]
    log = read_flight_log(log_path)
    modes = {m.get("mode") for m in log["/commands"].messages}
    assert modes == {offboard_mode}
    flying = np.array([m.get("phase") == "flying" for m in log["/commands"].messages])
    err = truth_error(sim, log)[flying]
    print(f"\n[{offboard_mode}] truth tracking error mean {np.nanmean(err) * 1e3:.1f} mm, max {np.nanmax(err) * 1e3:.1f} mm")
    assert np.nanmax(err) < MODES_MAX_M, np.nanmax(err)
    size = log["/size"].array("size_m")
    assert size.min() < 0.29 and size[-1] > 0.41
